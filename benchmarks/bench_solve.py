"""Mesh solve benchmark: sparse Cholesky vs a dense precomputed inverse (what the official code does).

Prints, per template (built-in and, when ../shared is present, the paper's
6144-vertex mean face), for a batch of 32 in float32:
the one-off set-up time, `solve` (T -> vertices, right-hand-side assembly
included) forward+backward for each backend (`sparse`: the block Cholesky,
the CPU default; `cholmod`: CHOLMOD through cholespy; `dense`: a precomputed
inverse, what the official code does), the dense/sparse ratio, and `decode`
(DR -> vertices) forward+backward. Medians over alternating rounds; ratios
are medians of the per-round ratios.

    python benchmarks/bench_solve.py [--batch 32] [--repeats 30] [--device cpu]
"""

from __future__ import annotations

import argparse
import statistics
import time
from pathlib import Path

import torch

from cariface.assets import load_template
from cariface.geometry import DeformationModel


def _sync() -> None:
    if torch.cuda.is_available():
        torch.cuda.synchronize()


def _round_robin(fns: dict, repeats: int) -> dict:
    """Per-round times of each function, run one after another, round after round.

    Alternating rounds mean a noisy neighbour on a shared machine slows all of
    them rather than one. Returns name -> list of seconds.
    """
    for f in fns.values():
        f()  # warm-up
    times = {k: [] for k in fns}
    for _ in range(repeats):
        for k, f in fns.items():
            _sync()
            t0 = time.perf_counter()
            f()
            _sync()
            times[k].append(time.perf_counter() - t0)
    return times


def _ratio(times: dict, num: str, den: str) -> float:
    """Median over rounds of times[num] / times[den]."""
    return statistics.median(a / b for a, b in zip(times[num], times[den]))


BACKENDS = ("sparse", "cholmod", "dense")


def bench(name: str, tpl, batch: int, repeats: int, device: str) -> None:
    dev = torch.device(device)
    models, setup = {}, {}
    for backend in BACKENDS:
        t0 = time.perf_counter()
        models[backend] = DeformationModel(tpl, backend=backend)
        models[backend].solver(dev)
        setup[backend] = time.perf_counter() - t0

    torch.manual_seed(0)
    V = tpl.num_vertices
    dm = models["sparse"]
    dr = dm.identity_dr(batch, torch.float32, dev) + 0.02 * torch.randn(batch, V, 9, device=dev)
    T0 = dm.dr_to_transform(dr).detach().contiguous()

    def step(dm, x, fn):
        x = x.clone().requires_grad_(True)
        out = fn(dm, x)
        out.square().sum().backward()

    solve = {k: (lambda m=m: step(m, T0, lambda d, x: d.solve(x))) for k, m in models.items()}
    decode = {k: (lambda m=m: step(m, dr, lambda d, x: d.decode(x))) for k, m in models.items()}
    ts = _round_robin(solve, repeats)
    tdec = _round_robin(decode, repeats)
    med = {k: statistics.median(v) * 1e3 for k, v in ts.items()}
    med_dec = {k: statistics.median(v) * 1e3 for k, v in tdec.items()}
    solver = dm.solver(dev)
    print(f"{name}: V={V}, batch={batch}, float32, device={device}, threads={torch.get_num_threads()}")
    print(f"  sparse = block Cholesky ({solver.num_patches} patches of <= {solver.width}, separator {solver.separator_size}); "
          "cholmod = CHOLMOD via cholespy; dense = precomputed inverse")
    print("  setup (one-off, incl. system assembly)  " + "   ".join(f"{k} {setup[k] * 1e3:7.1f} ms" for k in BACKENDS))
    print("  solve  fwd+bwd                          " + "   ".join(f"{k} {med[k]:7.1f} ms" for k in BACKENDS))
    print(f"  dense/sparse = {_ratio(ts, 'dense', 'sparse'):5.2f}x   dense/cholmod = {_ratio(ts, 'dense', 'cholmod'):5.2f}x"
          "   (median of per-round ratios)")
    print("  decode fwd+bwd                          " + "   ".join(f"{k} {med_dec[k]:7.1f} ms" for k in BACKENDS))


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--batch", type=int, default=32)
    p.add_argument("--repeats", type=int, default=30)
    p.add_argument("--device", default="cpu")
    args = p.parse_args()
    bench("built-in (bfm)", load_template("bfm"), args.batch, args.repeats, args.device)
    ref = Path(__file__).resolve().parents[1].parent / "shared" / "reference" / "caricatureface"
    if (ref / "mean_face.obj").exists():
        bench("paper mean_face", load_template(ref), args.batch, args.repeats, args.device)
    else:
        print(f"(paper template not found at {ref}; skipped)")


if __name__ == "__main__":
    main()
