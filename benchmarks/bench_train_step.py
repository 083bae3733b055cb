"""Time one training step of the paper's network on the CPU, split by stage.

    python benchmarks/bench_train_step.py [--batch 32] [--image-size 224] [--arch resnet34] [--steps 3]
                                          [--template bfm] [--no-data]

Stages (median over --steps after one warm-up step):
  data        next batch from CariDataModule on a small synthetic set (skipped with --no-data)
  encoder     ResNet forward
  decoder     FC decoder forward
  solve+sil   DR -> vertices (sparse solve), silhouette update, landmark projection
  loss+bwd    losses and the full backward pass
  optimiser   Adam step
and, measured separately, the geometry part with its own backward
(decoder + solve + silhouette + projection, forward and backward from the
shape code). Prints the geometry share of the whole step: the design goal is <= 10%.
"""

from __future__ import annotations

import argparse
import statistics
import time

import torch


def _t():
    return time.perf_counter()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--batch", type=int, default=32)
    ap.add_argument("--image-size", type=int, default=224)
    ap.add_argument("--arch", default="resnet34")
    ap.add_argument("--steps", type=int, default=3)
    ap.add_argument("--template", default="bfm")
    ap.add_argument("--no-data", action="store_true", help="random tensors instead of the data module")
    args = ap.parse_args()

    from cariface.assets import load_template
    from cariface.model.module import CariFaceModule

    tpl = load_template(args.template)
    B, S = args.batch, args.image_size
    model = CariFaceModule(template=args.template, template_obj=tpl, image_size=S,
                           encoder={"arch": args.arch, "weights": None}, pca_init=False)
    model.train()
    opt = model.configure_optimizers()

    loader = None
    if not args.no_data:
        from cariface.data import CariDataModule

        dm = CariDataModule(source="synthetic", synthetic={"num_samples": B + 8, "seed": 0, "image_size": S},
                            template=tpl, batch_size=B, num_workers=0, image_size=S, val_fraction=0.0)
        dm.prepare_data()
        dm.setup("fit")
        loader = dm.train_dataloader()

    def random_batch():
        V = tpl.num_vertices
        return {"image": torch.randn(B, 3, S, S), "landmarks": torch.rand(B, 68, 2) * S,
                "vertices": torch.as_tensor(tpl.vertices, dtype=torch.float32).expand(B, V, 3).clone(),
                "has_vertices": torch.ones(B, dtype=torch.bool)}

    rows: dict[str, list[float]] = {k: [] for k in ("data", "encoder", "decoder", "solve+sil", "loss+bwd", "optimiser")}
    geo: list[float] = []
    it = iter(loader) if loader is not None else None
    for step in range(args.steps + 1):
        t0 = _t()
        if it is not None:
            try:
                batch = next(it)
            except StopIteration:
                it = iter(loader)
                batch = next(it)
        else:
            batch = random_batch()
        t1 = _t()
        out = model.net.encoder(batch["image"])
        t2 = _t()
        code, raw = out[:, : model.hparams.shape_dim], out[:, model.hparams.shape_dim:]
        dr = model.net.decoder(code)
        t3 = _t()
        verts = model.net.deformation.decode(dr.float())
        pose = model.net.pose_head(raw)
        lm = model.net.label_landmarks(verts, pose, batch["landmarks"])
        t4 = _t()
        l_ver, l_lan = model._losses(batch, {"vertices": verts}, lm)
        loss = l_ver + 1e-3 * l_lan
        opt.zero_grad()
        loss.backward()
        t5 = _t()
        opt.step()
        t6 = _t()

        # the geometry part alone, forward and backward, from a leaf shape code
        c = code.detach().requires_grad_(True)
        p = pose.detach()
        g0 = _t()
        v2 = model.net.deformation.decode(model.net.decoder(c).float())
        lm2 = model.net.label_landmarks(v2, p, batch["landmarks"])
        (v2.square().sum() + lm2.square().sum()).backward()
        g1 = _t()
        if step == 0:
            continue  # warm-up (factorisation, allocator)
        for key, val in zip(rows, (t1 - t0, t2 - t1, t3 - t2, t4 - t3, t5 - t4, t6 - t5)):
            rows[key].append(val)
        geo.append(g1 - g0)

    med = {k: statistics.median(v) for k, v in rows.items() if v}
    total = sum(v for k, v in med.items())
    step_no_data = total - med.get("data", 0.0)
    g = statistics.median(geo)
    print(f"training step, batch {B}, {S}x{S}, {args.arch}, V={tpl.num_vertices}, threads={torch.get_num_threads()}")
    for k, v in med.items():
        print(f"  {k:<10} {1000 * v:9.1f} ms  {100 * v / total:5.1f} %")
    print(f"  {'total':<10} {1000 * total:9.1f} ms")
    print(f"geometry (decoder + solve + silhouette + projection, fwd+bwd): {1000 * g:.1f} ms = "
          f"{100 * g / step_no_data:.1f} % of the step without data loading (goal <= 10 %)")


if __name__ == "__main__":
    main()
