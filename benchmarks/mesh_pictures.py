"""Pictures of the mesh a prediction writes, before and after the mesh consistency step.

    python benchmarks/mesh_pictures.py CKPT [FOLDER] [--names 1 5 9 ...] [--out docs/img]

For a few pictures of FOLDER (default: the dev set, ``../shared/reference/caricature_data_dev``),
cropped from the box of their ground-truth landmarks (1.2 x, only the box reaches the model)
and predicted the way ``predict`` runs the checkpoint:

* ``mesh_overlay_before_after.jpg``: the written landmarks and the projected wireframe on the
  picture, with the raw network mesh (top row) and with the consistency step (bottom row);
* ``mesh_vs_alive.png``: our canonical mesh (after the step) beside the Alive reference mesh
  of ``FOLDER/alive`` (aligned to ours by the similarity of the 3D score, docs/metrics.md),
  from the front and the side, flat-shaded.

These are for people to look at (docs/predict.md); the figures are in score_mesh3d.py.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np


def _shade(ax, vertices: np.ndarray, faces: np.ndarray, view: str, colour) -> None:
    """Flat Lambert shading of a mesh (y up, z to the viewer) from the front or the side, painter's order."""
    from matplotlib.collections import PolyCollection

    v = vertices - vertices.mean(0)
    if view == "side":  # turned 90 degrees about y: the subject's left profile
        v = np.c_[-v[:, 2], v[:, 1], v[:, 0]]
    tri = v[faces]
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    n /= np.linalg.norm(n, axis=1, keepdims=True) + 1e-12
    front = n[:, 2] > 0
    light = np.array([0.3, 0.4, 1.0]) / np.linalg.norm([0.3, 0.4, 1.0])
    shade = np.clip(n[front] @ light, 0.15, 1.0)
    tri = tri[front]
    order = np.argsort(tri[:, :, 2].mean(1))
    cols = np.asarray(colour)[None] * shade[order, None]
    ax.add_collection(PolyCollection(tri[order][:, :, :2], facecolors=np.clip(cols, 0, 1), edgecolors="none"))
    lo, hi = v[:, :2].min(0), v[:, :2].max(0)
    pad = 0.05 * (hi - lo).max()
    ax.set_xlim(lo[0] - pad, hi[0] + pad)
    ax.set_ylim(lo[1] - pad, hi[1] + pad)
    ax.set_aspect("equal")
    ax.axis("off")


def main(argv: list[str] | None = None) -> int:
    import cv2
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from cariface import Predictor
    from cariface.data.formats import read_caricature_data, read_image
    from cariface.eval.mesh3d import align_to_reference
    from cariface.eval.plots import draw_prediction
    from cariface.eval.real_mesh import MeshScorer, reference_folder, reference_key, resolve_folder

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("ckpt", type=Path)
    ap.add_argument("folder", nargs="?", default="../shared/reference/caricature_data_dev")
    ap.add_argument("--names", nargs="*", default=None, help="pictures (file stems; default: the first six)")
    ap.add_argument("--out", type=Path, default=Path("docs/img"))
    args = ap.parse_args(argv)
    folder = resolve_folder(args.folder)
    if folder is None or not folder.is_dir():
        raise SystemExit(f"real folder not found: {args.folder}")
    where = reference_folder(folder, "auto")
    if where is None:
        raise SystemExit(f"no reference meshes in {folder / 'alive'}")
    scorer = MeshScorer(where)
    records, _ = read_caricature_data(folder, "all", on_bad_sample="skip")
    def stem(r) -> str:
        return Path(r.name).stem

    records = sorted((r for r in records if scorer.has(r.name)), key=lambda r: (len(stem(r)), stem(r)))
    if args.names:
        records = [r for r in records if stem(r) in set(args.names)]
    records = records[:6]
    raw = Predictor.from_checkpoint(args.ckpt, crop_scale=1.2, mesh_fit=None)
    fitted = Predictor.from_checkpoint(args.ckpt, crop_scale=1.2, mesh_fit="fit")
    tiles, meshes = [[], []], []
    for r in records:
        rgb = read_image(r.image_path)
        box = [*r.landmarks.min(0), *r.landmarks.max(0)]
        x0, y0 = np.maximum(r.landmarks.min(0) - 0.35 * np.ptp(r.landmarks, 0), 0).astype(int)
        x1, y1 = (r.landmarks.max(0) + 0.35 * np.ptp(r.landmarks, 0)).astype(int)
        for row, pred in enumerate((raw.predict(rgb, box=box), fitted.predict(rgb, box=box))):
            pic = draw_prediction(rgb, pred.landmarks, pred.vertices_image[:, :2], pred.faces)[y0:y1, x0:x1]
            tiles[row].append(cv2.resize(pic, (256, int(256 * pic.shape[0] / max(pic.shape[1], 1)))))
            if row == 1:
                meshes.append((r.name, pred))
    h = max(t.shape[0] for row in tiles for t in row)
    grid = np.concatenate([np.concatenate([np.pad(t, ((0, h - t.shape[0]), (0, 0), (0, 0)), constant_values=255)
                                           for t in row], 1) for row in tiles], 0)
    args.out.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(args.out / "mesh_overlay_before_after.jpg"), cv2.cvtColor(grid, cv2.COLOR_RGB2BGR),
                [cv2.IMWRITE_JPEG_QUALITY, 85])
    fig, axes = plt.subplots(len(meshes), 4, figsize=(8, 2.1 * len(meshes)))
    axes = np.atleast_2d(axes)
    for i, (name, pred) in enumerate(meshes):
        ref = scorer.references[reference_key(name)]
        ours, _ = align_to_reference(pred.vertices, pred.landmark_ids, ref)
        for j, (verts, faces, colour, view) in enumerate(
                ((ours, pred.faces, (0.55, 0.75, 1.0), "front"), (ref.vertices, ref.faces, (1.0, 0.8, 0.6), "front"),
                 (ours, pred.faces, (0.55, 0.75, 1.0), "side"), (ref.vertices, ref.faces, (1.0, 0.8, 0.6), "side"))):
            _shade(axes[i, j], verts, faces, view, colour)
        axes[i, 0].set_title(f"{Path(name).stem}: ours", fontsize=8)
        axes[i, 1].set_title("Alive", fontsize=8)
    fig.tight_layout()
    fig.savefig(args.out / "mesh_vs_alive.png", dpi=90)
    print(f"wrote {args.out / 'mesh_overlay_before_after.jpg'} and {args.out / 'mesh_vs_alive.png'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
