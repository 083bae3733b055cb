"""Score a checkpoint on real caricatures through ``Predictor`` (no ground truth given to the model).

    python benchmarks/score_real.py CKPT ../shared/reference/caricatureface/testset        # release test layout
    python benchmarks/score_real.py CKPT ../shared/reference/caricature_data_dev           # Caricature-Data layout

Each image is cropped from the box of its ground-truth landmarks (the training
crop rule, ``crop_scale`` x the larger box side), then refined as the checkpoint
recommends (``model.predict_refine``); the model gets only the crop,
and its contour vertices follow its label-free ``eval_contour`` rule. The ground
truth then scores the prediction (in original-image pixels) and places the
mean-shape baseline (the template's frontal landmarks fitted to the same box).
The layout is read with the data package's readers: a folder with ``test.txt``
(or ``test_images.txt``) is the release test split, any other folder is read as
Caricature-Data (all images). Prints how many images were scored and skipped,
the per-image inter-ocular NME and the means; ``--csv FILE`` writes the per-image rows.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np


def read_records(root: Path) -> tuple[list, list[str]]:
    """(records, skipped) of the folder's scored split (see module docstring)."""
    from cariface.data.formats import read_caricature_data, read_release

    if (root / "test.txt").is_file() or (root / "test_images.txt").is_file():
        return read_release(root, "test", on_bad_sample="skip")
    return read_caricature_data(root, "all", on_bad_sample="skip")


def score(predictor, records) -> dict:
    """Predict every record from its ground-truth box crop; returns names, pred, gt (N,68,2) pixels, skipped."""
    from cariface.data.formats import read_image

    names, preds, gts, skipped = [], [], [], []
    for r in records:
        try:
            img = read_image(r.image_path)
        except (ValueError, FileNotFoundError) as err:
            skipped.append(f"{r.name}: {err}")
            continue
        box = [*r.landmarks.min(0), *r.landmarks.max(0)]  # only the box of the labels reaches the model
        out = predictor.predict(img, box=box)
        names.append(r.name)
        preds.append(out.landmarks)
        gts.append(r.landmarks)
    return {"names": names, "pred": np.asarray(preds), "gt": np.asarray(gts), "skipped": skipped}


def main(argv: list[str] | None = None) -> int:
    from cariface.eval.baselines import mean_shape_baseline
    from cariface.eval.metrics import landmark_errors
    from cariface import Predictor

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("ckpt", type=Path)
    ap.add_argument("root", type=Path, help="release test folder or Caricature-Data folder")
    ap.add_argument("--crop-scale", type=float, default=1.2)
    ap.add_argument("--csv", type=Path, default=None)
    args = ap.parse_args(argv)

    predictor = Predictor.from_checkpoint(args.ckpt, crop_scale=args.crop_scale)
    records, bad = read_records(args.root)
    res = score(predictor, records)
    skipped = bad + res["skipped"]
    n = len(res["names"])
    print(f"checkpoint: {args.ckpt}\nimages: {args.root}  scored {n}, skipped {len(skipped)}")
    for s in skipped:
        print(f"  skipped {s}")
    if n == 0:
        return 1
    m = predictor.model
    lm3d = np.asarray(m.template.vertices)[np.asarray(m.template.landmarks)]
    errs = landmark_errors(res["pred"], res["gt"])
    base = landmark_errors(mean_shape_baseline(lm3d, res["gt"]), res["gt"])
    print(f"eval_contour: {m.hparams.get('eval_contour', 'visibility')}  silhouette_update: {m.hparams.silhouette_update}"
          f"  refinement passes: {predictor.refine_passes} (context {predictor.refine_context}, tol"
          f" {predictor.refine_tol}; the checkpoint's model.predict_refine)")
    for i, name in enumerate(res["names"]):
        print(f"  {name}: NME_iod {100 * errs['nme_iod'][i]:.2f} %  (mean shape {100 * base['nme_iod'][i]:.2f} %)")
    for key in ("nme_iod", "nme_ipn", "nme_diag"):
        print(f"{key}: model {100 * np.mean(errs[key]):.2f} %   mean-shape baseline {100 * np.mean(base[key]):.2f} %")
    if args.csv is not None:
        from cariface.eval.report import write_per_image_csv

        write_per_image_csv(args.csv, res["names"], errs)
    return 0


if __name__ == "__main__":
    sys.exit(main())
