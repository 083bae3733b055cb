"""How a synthetic-trained model carries over to real, landmark-only caricatures.

A *real set* is a folder in the Caricature-Data layout (``N.jpg`` + ``N.txt`` of
68 ``x y`` lines; ``cariface.data.formats.read_caricature_data``), e.g. the 25
development caricatures in ``../shared/reference/caricature_data_dev``. Every image is cropped the way
:class:`cariface.api.Predictor` crops a detector box: the square of
``crop_scale`` x the larger side of the ground-truth landmarks' bounding box
(the only thing the ground truth gives the model), and the contour landmarks
follow the model's label-free ``eval_contour`` rule (the network's one inference call,
:meth:`cariface.model.network.CariFaceNet.infer`, as in validation and ``Predictor``).
The labels only score.
``benchmarks/score_real.py`` scores one crop scale image by image through
``Predictor`` itself; this module adds the crop-scale sweep, regions, bias and
plots, and the batched path the training callback uses.

    python -m cariface.eval.transfer CKPT [--folder DIR] [--scales 1.0 1.2 1.4] [--out DIR]

prints NME per crop scale and per region and writes ``transfer.json``,
``transfer_per_image.csv``, ``transfer_bias.png``, ``transfer_ced.png`` and
``transfer_grid.png`` (crops with ground truth green, prediction red) into ``--out``.
It keeps argparse rather than Hydra on purpose: it is a measurement script over one checkpoint
with positional arguments, like the scripts in ``benchmarks/``, composes no config group, and
``--help`` lists its options.
"""

from __future__ import annotations

import argparse
import csv
import json
import logging
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from cariface.data.crop import crop_landmarks, uncrop_landmarks
from cariface.data.formats import read_caricature_data, read_image
from cariface.eval.baselines import mean_shape_baseline
from cariface.eval.metrics import landmark_errors, summarize
from cariface.eval.plots import draw_landmarks_grid, plot_bias, plot_ced, to_uint8_images
from cariface.eval.regions import REGIONS, landmark_bias, region_errors, region_summary
from cariface.eval.report import write_per_image_csv
from cariface.inference.faces import crop_tensor, find_face
from cariface.inference.refinement import refine
from cariface.model.checkpoint import load_checkpoint, network_from_checkpoint
from cariface.model.input_spec import InputSpec
from cariface.model.landmark_head import HEAD_POINTS
from cariface.model.net_output import concat_outputs
from cariface.utils.files import atomic_write_text

log = logging.getLogger(__name__)

DEV_FOLDER = "../shared/reference/caricature_data_dev"
"""The development caricatures, relative to a checkout's root (absent outside the project's machines);
found from any working directory (:func:`cariface.eval.real_mesh.resolve_folder`)."""


@dataclass
class RealSet:
    """Prepared crops of one real folder at one crop scale.

    images: (N, 3, S, S) float32, ImageNet-normalised network input.
    crops: (N, 4) float64 ``[x0, y0, side, scale]`` (cariface.data.crop).
    gt: (N, 68, 2) float64 ground truth, original-image pixels.
    names: N sample names.
    crop_scale: the crop rule's scale.
    """

    images: torch.Tensor
    crops: np.ndarray
    gt: np.ndarray
    names: list[str]
    crop_scale: float


def landmark_box(landmarks: np.ndarray) -> np.ndarray:
    """(4,) ``[x_min, y_min, x_max, y_max]`` of (68, 2) landmarks: the 'oracle detector' box."""
    lm = np.asarray(landmarks, dtype=np.float64)
    return np.concatenate([lm.min(axis=0), lm.max(axis=0)])


def load_real_set(folder: str | Path, image_size: int, crop_scale: float = 1.2,
                  max_images: int | None = None) -> RealSet:
    """Read a Caricature-Data folder and crop each image from its landmark box.

    Args:
        folder: the folder (searched recursively).
        image_size: network input side S, pixels.
        crop_scale: crop side / larger side of the box (Predictor's rule).
        max_images: keep only the first this many (sorted by name); None: all.
    Raises:
        FileNotFoundError: no folder or no images in it; ValueError: a bad landmark file (named).
    """
    records, _ = read_caricature_data(folder, "all", on_bad_sample="error")
    records = sorted(records, key=lambda r: r.name)[:max_images]
    images, crops = [], []
    for rec in records:
        rgb = read_image(rec.image_path)
        face = find_face(rgb, int(image_size), float(crop_scale), box=landmark_box(rec.landmarks),
                         name=str(rec.image_path))
        images.append(crop_tensor(rgb, face.crop, int(image_size)))
        crops.append(face.crop)
    return RealSet(torch.stack(images), np.stack(crops), np.stack([r.landmarks for r in records]),
                   [r.name for r in records], float(crop_scale))


def _network(model):
    """A network, or the one a module wraps (``CariFaceModule.net``)."""
    return getattr(model, "net", model)


@torch.no_grad()
def predict_real(model, real: RealSet, batch_size: int = 16) -> np.ndarray:
    """(N, 68, 2) predictions in original-image pixels for a prepared real set (``model``: a network in
    eval mode, or a module wrapping one as ``net``)."""
    net = _network(model)
    device = next(net.parameters()).device
    out = []
    for i in range(0, len(real.names), batch_size):
        x = real.images[i:i + batch_size].to(device)
        # the label-free path of validation and Predictor
        out.append(net.infer(x, mesh=False).landmarks.double().cpu().numpy())
    pred = np.concatenate(out) if out else np.zeros((0, 68, 2))
    return uncrop_landmarks(pred, real.crops)


def box_ratio(pred: np.ndarray, gt: np.ndarray) -> float:
    """Median over images of (larger side of the predicted landmark box) / (that of the true one).

    (N, 68, 2) each. 1 when the predicted face has the true size; a model that does not
    read the face's scale follows the crop instead (about ``crop_scale / 1.2`` for one
    trained on 1.2 x boxes).
    """
    def side(p):
        return (p.max(1) - p.min(1)).max(-1)

    return float(np.median(side(pred) / np.maximum(side(gt), 1e-9)))


def real_figures(pred: np.ndarray, gt: np.ndarray, prefix: str = "real/") -> dict[str, float]:
    """Flat figures of a real set: NME means, AUC / failure rates, per-region errors and biases, box ratio."""
    errs = landmark_errors(pred, gt)
    out = summarize(errs, prefix)
    out.update(region_summary(pred, gt, prefix))
    out[f"{prefix}box_ratio"] = box_ratio(pred, gt)
    return out


def read_originals(folder: str | Path, names: list[str]) -> list[np.ndarray]:
    """(H, W, 3) uint8 RGB pictures of a Caricature-Data folder, in the order of ``names``
    (a :class:`RealSet`'s), for the refinement passes that re-crop them."""
    recs = {r.name: r for r in read_caricature_data(folder, "all", on_bad_sample="error")[0]}
    return [read_image(recs[n].image_path) for n in names]


def refined_predictions(model, spec, real: RealSet, images: list[np.ndarray], refine_passes: int,
                        refine_context: float | None, batch_size: int = 16, refine_tol: float | None = None
                        ) -> np.ndarray:
    """(N, 68, 2) image-px landmarks after refinement passes, as :class:`cariface.api.Predictor` runs them.

    The first pass sees ``real``'s crops (``crop_scale`` x the ground-truth box, the sweep's
    variable); each refinement re-crops with the checkpoint's own rule (``spec.crop_scale``)
    around the predicted landmarks (:func:`cariface.inference.refinement.refine`, the Predictor's
    loop, with its ``refine_tol`` stop), as for a detector's box. ``images``: (H, W, 3) uint8
    RGB originals, in ``real``'s order; ``model`` as for :func:`predict_real`.
    """
    net = _network(model)
    device = next(net.parameters()).device

    @torch.no_grad()
    def run(x):
        parts = [net.infer(x[i:i + batch_size].to(device), mesh=False) for i in range(0, len(x), batch_size)]
        return concat_outputs(parts)

    n = len(real.names)
    if n == 0:
        return np.zeros((0, 68, 2))
    crops, out, _ = refine(images, [c.copy() for c in real.crops], run(real.images), [1 + int(refine_passes)] * n,
                           run, int(spec.image_size), float(spec.crop_scale), spec.border, refine_context, refine_tol)
    return uncrop_landmarks(out.landmarks.double().cpu().numpy(), np.stack(crops))


def score_checkpoint(ckpt: str | Path, folder: str | Path, scales=(1.0, 1.2, 1.4), device: str = "cpu",
                     max_images: int | None = None, head_points: str | None = None,
                     flip: bool | None = None, refine_passes: int = 0,
                     refine_context: float | None = None, refine_tol: float | None = None) -> dict[str, Any]:
    """Score a checkpoint on a real folder at several crop scales (the Predictor's path).

    ``head_points`` ("inner" | "all") overrides which points a model with the landmark
    head takes from it (``model.landmark_head.points``); ``flip`` overrides the test-time
    flip (``model.eval_flip``). None keeps the checkpoint's setting. ``refine_passes`` and
    ``refine_context`` (and ``refine_tol``): the Predictor's refinement after the first crop
    (:func:`refined_predictions`); the crop scales are then those of the first pass.

    Returns:
        {"scales": {scale: {figures}}, "pred": {scale: (N,68,2)}, "gt": (N,68,2), "names": [...],
        "baseline_nme_iod": mean-shape baseline in the ground-truth box}.
    """
    loaded = load_checkpoint(ckpt)
    model = network_from_checkpoint(loaded, f"checkpoint {ckpt}", device)
    spec = originals = None  # read once, and only for refinement
    if head_points is not None:
        if model.landmark_head is None or head_points not in HEAD_POINTS:
            raise ValueError(f"head_points={head_points!r} needs a checkpoint with the landmark head and one of {HEAD_POINTS}")
        model.head_points = head_points
    if flip is not None:
        model.eval_flip = bool(flip)
    res: dict[str, Any] = {"scales": {}, "pred": {}}
    for s in scales:
        real = load_real_set(folder, model.image_size, float(s), max_images)
        if refine_passes > 0:
            if originals is None:
                spec = InputSpec.from_checkpoint(loaded)
                originals = read_originals(folder, real.names)
            pred = refined_predictions(model, spec, real, originals, int(refine_passes), refine_context,
                                       refine_tol=refine_tol)
        else:
            pred = predict_real(model, real)
        res["scales"][float(s)] = real_figures(pred, real.gt, "")
        res["pred"][float(s)] = pred
        res["gt"], res["names"] = real.gt, real.names
        if abs(float(s) - 1.2) < 1e-9 or "crops" not in res:  # kept for the overlay grid
            res["crops"], res["crop_boxes"] = real.images, real.crops
    tpl = model.template
    lm3d = np.asarray(tpl.vertices)[np.asarray(tpl.landmarks)]
    res["baseline_nme_iod"] = float(landmark_errors(mean_shape_baseline(lm3d, res["gt"]), res["gt"])["nme_iod"].mean())
    return res


def _write_outputs(out: Path, res: dict[str, Any], main_scale: float, synthetic_csv: Path | None) -> None:
    out.mkdir(parents=True, exist_ok=True)
    summary = {f"{s:g}": figs for s, figs in res["scales"].items()}
    summary["baseline_mean_shape_nme_iod"] = res.get("baseline_nme_iod")
    atomic_write_text(out / "transfer.json", json.dumps(summary, indent=1, sort_keys=True))
    cols: dict[str, np.ndarray] = {}
    for s, pred in res["pred"].items():
        cols[f"nme_iod@{s:g}"] = landmark_errors(pred, res["gt"])["nme_iod"]
        for k, v in region_errors(pred, res["gt"]).items():
            cols[f"{k}@{s:g}"] = v
    write_per_image_csv(out / "transfer_per_image.csv", res["names"], cols)
    pred = res["pred"][main_scale]
    gt = res["gt"]
    iod = np.linalg.norm(gt[:, 36] - gt[:, 45], axis=-1)[:, None, None]
    reference = ((gt - gt.mean(axis=1, keepdims=True)) / iod).mean(axis=0)
    plot_bias(landmark_bias(pred, gt), reference, out / "transfer_bias.png",
              title=f"mean signed error over {len(gt)} real images, crop {main_scale:g}")
    curves = {f"real, crop {main_scale:g}": cols[f"nme_iod@{main_scale:g}"]}
    if synthetic_csv is not None:
        with open(synthetic_csv) as fh:
            curves["synthetic test"] = np.array([float(r["nme_iod"]) for r in csv.DictReader(fh)])
    plot_ced(curves, out / "transfer_ced.png", 0.3, key="nme_iod")
    if "crops" in res:
        n = min(25, len(res["names"]))
        boxes = res["crop_boxes"][:n]
        draw_landmarks_grid(to_uint8_images(res["crops"][:n], imagenet_normalized=True),
                            crop_landmarks(gt[:n], boxes), crop_landmarks(pred[:n], boxes),
                            out / "transfer_grid.png", max_images=n, tile=160,
                            labels=[f"{res['names'][i]} {100 * cols[f'nme_iod@{main_scale:g}'][i]:.0f}%" for i in range(n)])


def format_table(res: dict[str, Any]) -> str:
    """Markdown table: one row per crop scale, NME and per-region errors in percent."""
    head = "| crop scale | NME iod | " + " | ".join(REGIONS) + " | FR@0.1 | bias share | box ratio |"
    lines = [head, "|" + " ---: |" * (len(REGIONS) + 5)]
    for s, f in res["scales"].items():
        regions = " | ".join(f"{100 * f[f'nme_{k}']:.1f}" for k in REGIONS)
        lines.append(f"| {s:g} | {100 * f['nme_iod']:.1f} | {regions} | {100 * f['fr_nme_iod@0.1']:.0f} % "
                     f"| {f['bias_share']:.2f} | {f.get('box_ratio', float('nan')):.2f} |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("ckpt", help="training checkpoint (.ckpt)")
    ap.add_argument("--folder", default=DEV_FOLDER, help="Caricature-Data folder (default: the dev set)")
    ap.add_argument("--scales", type=float, nargs="+", default=[1.0, 1.2, 1.4])
    ap.add_argument("--out", default=None, help="folder for transfer.json / csv / plots")
    ap.add_argument("--synthetic-csv", default=None, help="a run's test_per_image.csv to overlay on the CED")
    ap.add_argument("--max-images", type=int, default=None)
    ap.add_argument("--head-points", choices=["inner", "all"], default=None,
                    help="points taken from the landmark head (default: the checkpoint's setting)")
    ap.add_argument("--flip", choices=["on", "off"], default=None,
                    help="test-time flip (model.eval_flip; default: the checkpoint's setting)")
    ap.add_argument("--refine", type=int, default=0, help="Predictor refinement passes after the first crop")
    ap.add_argument("--refine-context", type=float, default=None,
                    help="refinement crops show only this x the predicted landmark box (cariface.data.context)")
    ap.add_argument("--refine-tol", type=float, default=None,
                    help="stop refining an image once its crop moves by less than this (e.g. 0.01; "
                         "--refine is then the most passes)")
    args = ap.parse_args(argv)
    from cariface.eval.real_mesh import resolve_folder

    args.folder = str(resolve_folder(args.folder))  # a relative folder: the cwd's, else the repository root's
    if not Path(args.folder).is_dir():
        raise SystemExit(f"real folder not found: {args.folder}")
    res = score_checkpoint(args.ckpt, args.folder, args.scales, max_images=args.max_images, head_points=args.head_points,
                           flip=None if args.flip is None else args.flip == "on", refine_passes=args.refine,
                           refine_context=args.refine_context, refine_tol=args.refine_tol)
    n = len(res["names"])
    how = f", {args.refine} refinement pass(es), context {args.refine_context}" if args.refine else ""
    if args.refine and args.refine_tol is not None:
        how += f", stopping once the crop moves by < {args.refine_tol:g}"
    print(f"{args.ckpt}: {n} real images scored, 0 skipped ({args.folder}; first crop from the ground-truth box{how})")
    print(format_table(res))
    print(f"mean-shape baseline (template's frontal landmarks in the ground-truth box): "
          f"{100 * res['baseline_nme_iod']:.1f} % NME iod")
    if args.out:
        main_scale = 1.2 if 1.2 in res["pred"] else float(args.scales[0])
        _write_outputs(Path(args.out), res, main_scale, Path(args.synthetic_csv) if args.synthetic_csv else None)
        print(f"written to {args.out}")
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
