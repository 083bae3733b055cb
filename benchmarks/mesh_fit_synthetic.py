"""The mesh consistency step on a synthetic validation or test split, where the true meshes are known.

    python benchmarks/mesh_fit_synthetic.py RUN_DIR [CKPT] [--regularisers 0.1 100 1000] [--split val|test]
        [--fit directions=P jacobian=template|start iterations=N]

RUN_DIR is a ``cariface.train`` run folder (its ``.hydra/config.yaml`` names the data; CKPT
defaults to its best or last checkpoint). For the network's own mesh and for the step at
each ``lambda``, prints the landmark NME (inter-ocular, percent) of the written landmarks
and of the mesh's projected ones against the labels, the vertex RMSE against the
true mesh after a similarity (template units), and the real 3D score's twin: the 3D error of
the inner landmarks after a similarity on them, in units of the true mesh's outer-eye-corner
distance (percent; docs/metrics.md), with the template's mean shape scored the same way as the
baseline of the ratio. This is how the step's settings are chosen without looking at real
caricatures: the labels here only score.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import torch
from hydra.utils import instantiate
from omegaconf import OmegaConf

from cariface.eval.mesh3d import (
    INNER,
    MeshReference,
    align_to_reference,
    fit_similarity,
)
from cariface.eval.metrics import landmark_errors
from cariface.geometry.camera import project
from cariface.inference.consistency import MeshConsistency
from cariface.model.checkpoint import load_network
from cariface.model.input_spec import parse_fit_settings


def _similarity_rmse(a: np.ndarray, b: np.ndarray) -> float:
    """RMSE between (V, 3) meshes after the best similarity of ``a`` onto ``b`` (the 3D score's fit)."""
    return float(np.sqrt(((fit_similarity(a, b).apply(a) - b) ** 2).sum(1).mean()))


def _inner_landmark_error(a: np.ndarray, b: np.ndarray, ids: np.ndarray) -> float:
    """The real score's lm3d of (V, 3) mesh ``a`` against (V, 3) mesh ``b`` as the reference (same
    topology and landmark ids): the alignment and unit of :mod:`cariface.eval.mesh3d`, without its
    surface term."""
    ref = MeshReference("truth", b, np.zeros((0, 3), dtype=np.int64), ids, np.zeros(len(b), dtype=bool))
    aligned, _ = align_to_reference(a, ids, ref)
    return float(np.linalg.norm(aligned[ids[INNER]] - ref.landmarks[INNER], axis=1).mean() / ref.unit)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run", type=Path)
    ap.add_argument("ckpt", type=Path, nargs="?", default=None)
    ap.add_argument("--regularisers", type=float, nargs="*", default=[0.1, 100.0, 1000.0])
    ap.add_argument("--limit", type=int, default=None, help="at most this many images")
    ap.add_argument("--split", choices=("val", "test"), default="val",
                    help="val (where a setting is chosen) or test (where it is reported)")
    ap.add_argument("--fit", nargs="*", default=[], metavar="KEY=VALUE",
                    help="other mesh fit settings for every fit row (directions, iterations, jacobian)")
    args = ap.parse_args(argv)
    other = parse_fit_settings(args.fit)
    ckpt = args.ckpt
    if ckpt is None:
        found = sorted((args.run / "checkpoints").glob("best*.ckpt")) or [args.run / "checkpoints" / "last.ckpt"]
        ckpt = found[0]
    net = load_network(ckpt).eval()
    dm = instantiate(OmegaConf.load(args.run / ".hydra" / "config.yaml").data)
    if callable(getattr(dm, "use_template", None)):
        dm.use_template(net.template)
    dm.prepare_data()
    dm.setup("fit" if args.split == "val" else "test")
    loader = dm.val_dataloader() if args.split == "val" else dm.test_dataloader()
    steps = {"network": None, **{f"fit, lambda {r:g}": MeshConsistency(regulariser=r, **other) for r in args.regularisers}}
    rows = {k: {"written": [], "projected": [], "rmse": [], "lm3d": []} for k in steps}
    mean_shape = np.asarray(net.template.vertices, dtype=np.float64)
    ids = np.asarray(net.template.landmarks, dtype=np.int64)
    baseline: list[float] = []
    gts, seen = [], 0
    with torch.no_grad():
        for batch in loader:
            if "image" not in batch or (args.limit is not None and seen >= args.limit):
                continue
            x, gt, gv = batch["image"], batch["landmarks"].double().numpy(), batch["vertices"].double().numpy()
            seen += len(x)
            gts.append(gt)
            baseline += [_inner_landmark_error(mean_shape, g, ids) for g in gv]
            out0 = net.infer(x)
            for key, step in steps.items():
                out = out0 if step is None else step(net, x, out0)
                proj = project(torch.gather(out.vertices, 1, out.landmark_ids[..., None].expand(-1, -1, 3)), out.pose)
                rows[key]["written"].append(out.landmarks.double().numpy())
                rows[key]["projected"].append(proj.double().numpy())
                pred = out.vertices.double().numpy()
                rows[key]["rmse"] += [_similarity_rmse(v, g) for v, g in zip(pred, gv)]
                rows[key]["lm3d"] += [_inner_landmark_error(v, g, ids) for v, g in zip(pred, gv)]
    gt = np.concatenate(gts)
    print(f"{ckpt}: {len(gt)} {args.split} images scored, 0 skipped")
    base = float(np.mean(baseline))
    print(f"mean shape: inner 3D landmark error {base * 100:.2f} % of the outer-eye-corner distance")
    print("| mesh | written NME iod | projected NME iod | vertex RMSE after a similarity "
          "| inner 3D landmark error (ratio to the mean shape) |")
    print("| --- | ---: | ---: | ---: | ---: |")
    for key, r in rows.items():
        w = landmark_errors(np.concatenate(r["written"]), gt)["nme_iod"].mean() * 100
        p = landmark_errors(np.concatenate(r["projected"]), gt)["nme_iod"].mean() * 100
        lm = float(np.mean(r["lm3d"]))
        print(f"| {key} | {w:.2f} | {p:.2f} | {np.mean(r['rmse']):.4f} | {lm * 100:.2f} ({lm / base:.3f}) |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
