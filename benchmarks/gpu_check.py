"""One short check of a CUDA machine (about 8 minutes), printed as one table.

    python benchmarks/gpu_check.py                       # on a CUDA machine
    python benchmarks/gpu_check.py --device cpu --quick  # every section at tiny sizes (a dry run)

Sections (medians after a warm-up; the GPU is synchronised around every timed stage):
  solve      T -> vertices forward+backward, batch 32, every backend (sparse, cholmod,
             dense) on the device, and which backend ``DeformationModel(backend="auto")``
             picks there against the fastest measured one (the entry for
             ``cariface.geometry.deformation.AUTO_BACKEND``, recorded in docs/benchmarks.md)
  step       one training step at batch 32, 224 px, ResNet-34, split by stage
             (encoder, decoder, solve+silhouette+projection, loss+backward, optimiser),
             float32 and with bfloat16 autocast (the solve stays float32 either way)
  inference  ms per image at batch 1 and 32 (encoder, decoder, solve, landmarks)
  run        ``python -m cariface.train +experiment=paper trainer.max_steps=200`` on a
             small synthetic set (--samples): train/loss at the first and last logged step
Without CUDA (and ``--device cuda``, the default) it says so and exits with status 0
having measured nothing. ``--quick`` shrinks every size (batch 2, 64 px, ResNet-18,
4 steps) so that the script's plumbing can be checked on any machine.
"""

from __future__ import annotations

import argparse
import csv
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))

FULL = {"batch": 32, "image": 224, "arch": "resnet34", "repeats": 10, "steps": 200, "samples": 256}
QUICK = {"batch": 2, "image": 64, "arch": "resnet18", "repeats": 1, "steps": 4, "samples": 16}


def _sync(dev: torch.device) -> None:
    if dev.type == "cuda":
        torch.cuda.synchronize(dev)


def _timed(fn, dev: torch.device, repeats: int) -> float:
    """Median seconds of ``fn()`` over ``repeats`` calls after one warm-up call."""
    fn()
    times = []
    for _ in range(repeats):
        _sync(dev)
        t0 = time.perf_counter()
        fn()
        _sync(dev)
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def solve_section(rows: list, dev: torch.device, size: dict, tpl) -> None:
    from bench_solve import BACKENDS

    from cariface.geometry import DeformationModel

    B, V = size["batch"], tpl.num_vertices
    torch.manual_seed(0)
    ref = DeformationModel(tpl, backend="sparse")
    dr = ref.identity_dr(B, torch.float32, dev) + 0.02 * torch.randn(B, V, 9, device=dev)
    T0 = ref.dr_to_transform(dr).detach().contiguous()
    measured = {}
    for backend in BACKENDS:
        try:
            dm = DeformationModel(tpl, backend=backend)
            dm.solver(dev)

            def step(dm=dm):
                x = T0.clone().requires_grad_(True)
                dm.solve(x).square().sum().backward()

            measured[backend] = _timed(step, dev, size["repeats"])
            rows.append(("solve", f"{backend} fwd+bwd, batch {B}, V={V}", f"{1e3 * measured[backend]:.1f} ms"))
        except Exception as exc:  # noqa: BLE001 - a backend missing on this device is a finding, not a crash
            rows.append(("solve", f"{backend} fwd+bwd, batch {B}", f"failed: {type(exc).__name__}: {exc}"[:100]))
    auto = DeformationModel(tpl).resolved_backend(dev)
    best = min(measured, key=measured.get) if measured else "none"
    rows.append(("solve", f'backend="auto" on {dev.type} picks', auto))
    note = "agrees" if auto == best else f'differs: set AUTO_BACKEND["{dev.type}"] = "{best}" and record it'
    rows.append(("solve", "fastest measured", f"{best} ({note})"))


def _model(tpl, size: dict, dev: torch.device):
    from cariface.model.module import CariFaceModule

    model = CariFaceModule(template="bfm", template_obj=tpl, image_size=size["image"],
                           encoder={"arch": size["arch"], "weights": None}, pca_init=False)
    return model.to(dev)


def _batch(tpl, size: dict, dev: torch.device, batch: int | None = None) -> dict:
    B, S, V = batch or size["batch"], size["image"], tpl.num_vertices
    g = torch.Generator().manual_seed(0)
    return {"image": torch.randn(B, 3, S, S, generator=g).to(dev),
            "landmarks": (torch.rand(B, 68, 2, generator=g) * S).to(dev),
            "vertices": torch.as_tensor(tpl.vertices, dtype=torch.float32).expand(B, V, 3).clone().to(dev),
            "has_vertices": torch.ones(B, dtype=torch.bool, device=dev)}


def step_section(rows: list, dev: torch.device, size: dict, tpl, amp: bool) -> None:
    """One training step split by stage, float32 or bfloat16 autocast (network only)."""
    model = _model(tpl, size, dev).train()
    opt = model.configure_optimizers()
    batch = _batch(tpl, size, dev)
    stages = ("encoder", "decoder", "solve+sil+proj", "loss+backward", "optimiser")
    times: dict[str, list[float]] = {k: [] for k in stages}

    def mark(t: list, dev=dev):
        _sync(dev)
        t.append(time.perf_counter())

    for it in range(size["repeats"] + 1):
        t: list[float] = []
        mark(t)
        with torch.autocast(dev.type, dtype=torch.bfloat16, enabled=amp):
            out = model.net.encoder(batch["image"])
            mark(t)
            code, raw = out[:, : model.hparams.shape_dim], out[:, model.hparams.shape_dim:]
            dr = model.net.decoder(code)
            mark(t)
        verts = model.net.deformation.decode(dr.float())  # outside autocast, as in CariFaceNet.decode_code
        pose = model.net.pose_head(raw.float())
        lm = model.net.label_landmarks(verts, pose, batch["landmarks"])
        mark(t)
        l_ver, l_lan = model._losses(batch, {"vertices": verts}, lm)
        opt.zero_grad()
        (l_ver + 1e-3 * l_lan).backward()
        mark(t)
        opt.step()
        mark(t)
        if it:  # the first step warms up (factorisation, cuDNN autotune, allocator)
            for k, a, b in zip(stages, t, t[1:]):
                times[k].append(b - a)
    med = {k: statistics.median(v) for k, v in times.items()}
    label = "bf16 autocast" if amp else "float32"
    desc = f"batch {size['batch']}, {size['image']} px, {size['arch']}, {label}"
    for k in stages:
        rows.append((f"step {label}", k, f"{1e3 * med[k]:.1f} ms"))
    rows.append((f"step {label}", f"total ({desc})", f"{1e3 * sum(med.values()):.1f} ms"))


@torch.no_grad()
def inference_section(rows: list, dev: torch.device, size: dict, tpl) -> None:
    model = _model(tpl, size, dev).eval()
    for B in (1, size["batch"]):
        images = _batch(tpl, size, dev, B)["image"]

        def run(images=images):
            model.net.infer(images)

        sec = _timed(run, dev, max(3, size["repeats"]))
        rows.append(("inference", f"batch {B}, {size['image']} px, {size['arch']}", f"{1e3 * sec / B:.2f} ms/image"))


def run_section(rows: list, dev: torch.device, size: dict, quick: bool, timeout: float) -> None:
    """A paper-configured run of ``size['steps']`` steps; train/loss at its first and last logged step."""
    out = Path(tempfile.mkdtemp(prefix="cariface-gpu-check-"))
    over = ["+experiment=paper", f"trainer.max_steps={size['steps']}", "test=false", "logger=csv",
            f"trainer.accelerator={'gpu' if dev.type == 'cuda' else 'cpu'}", "trainer.log_every_n_steps=1",
            f"trainer.val_check_interval={size['steps']}", "trainer.enable_progress_bar=false",
            f"data.synthetic.num_samples={size['samples']}", f"hydra.run.dir={out}"]
    if quick:
        over += [f"++data.synthetic.image_size={size['image']}", f"data.image_size={size['image']}",
                 f"data.batch_size={size['batch']}", "data.num_workers=0", f"model.pca.max_meshes={size['samples']}",
                 f"model.encoder.arch={size['arch']}"]
    t0 = time.perf_counter()
    res = subprocess.run([sys.executable, "-m", "cariface.train", *over], capture_output=True, text=True,
                         timeout=timeout, env={**os.environ, "WANDB_MODE": "disabled"})
    wall = time.perf_counter() - t0
    if res.returncode != 0:
        rows.append(("run", f"paper config, {size['steps']} steps", f"failed (exit {res.returncode}); see {out}"))
        (out / "gpu_check_stderr.txt").write_text(res.stderr)
        return
    losses = []
    with open(out / "csv" / "metrics.csv") as f:
        for row in csv.DictReader(f):
            if row.get("train/loss"):
                losses.append((int(row["step"]), float(row["train/loss"])))
    (s0, l0), (s1, l1) = losses[0], losses[-1]
    rows.append(("run", f"paper config, {size['samples']} synthetic samples, batch "
                        f"{size['batch'] if quick else 32}: train/loss step {s0} -> step {s1}", f"{l0:.4g} -> {l1:.4g}"))
    rows.append(("run", "wall time (data generation, PCA and training)", f"{wall:.0f} s"))


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--device", default="cuda", help="cuda (default), cuda:N or cpu")
    p.add_argument("--quick", action="store_true", help="tiny sizes: checks the script, measures nothing useful")
    p.add_argument("--samples", type=int, default=None, help="synthetic samples for the 200-step run")
    p.add_argument("--run-timeout", type=float, default=360.0, help="seconds allowed for the 200-step run")
    args = p.parse_args(argv)
    dev = torch.device(args.device)
    if dev.type == "cuda" and not torch.cuda.is_available():
        print("gpu_check: no CUDA device on this machine (torch.cuda.is_available() is False): nothing measured.\n"
              "Run it on a CUDA machine, or check the script here with: python benchmarks/gpu_check.py --device cpu --quick")
        return 0
    size = dict(QUICK if args.quick else FULL)
    if args.samples:
        size["samples"] = int(args.samples)
    from cariface.geometry import load_template

    tpl = load_template("bfm")
    name = torch.cuda.get_device_name(dev) if dev.type == "cuda" else f"CPU, {torch.get_num_threads()} threads"
    rows: list[tuple[str, str, str]] = [("machine", "device", name), ("machine", "torch", torch.__version__)]
    t0 = time.perf_counter()
    solve_section(rows, dev, size, tpl)
    step_section(rows, dev, size, tpl, amp=False)
    step_section(rows, dev, size, tpl, amp=True)
    inference_section(rows, dev, size, tpl)
    run_section(rows, dev, size, args.quick, args.run_timeout)
    rows.append(("machine", "gpu_check wall time", f"{time.perf_counter() - t0:.0f} s"))
    print("| section | what | figure |\n| --- | --- | ---: |")
    for sec, what, fig in rows:
        print(f"| {sec} | {what} | {fig} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
