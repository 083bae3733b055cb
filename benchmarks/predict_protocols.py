"""Inter-ocular NME on labelled real caricatures: the detector protocol beside the ground-truth-box protocol.

    .venv/bin/python benchmarks/predict_protocols.py --ckpt CKPT [--root ../shared/reference/caricature_data_dev]

Protocols (every image is scored in each; none of them lets a prediction see its labels
except through the box where that is the protocol):

* ``gt box``: the crop around the true landmarks' box (the training crop rule), one pass;
* ``gt box + refine N``: the same, then N re-crops from the predicted landmarks (each N of ``--refine``);
* ``detector D, refine N``: the box of detector D (``--detectors``; ``accurate`` is the chain
  BlazeFace -> dlib CNN -> dlib HOG, ``auto`` the chain BlazeFace -> dlib HOG -> HOG retry -> dlib CNN,
  ``blazeface`` that stage alone) mapped by the
  calibration of the stage that found it, N re-crops from the prediction; an image where no
  face is found falls back to the whole picture and is scored like the others (counted in
  "faces found");
* ``whole image, refine N``: no detector at all (the largest N of ``--refine``, at least 1).

``--refine-context K`` paints every refinement crop outside K x the predicted landmark box
flat (``Predictor(refine_context=K)``, for models trained with ``augment.context_p``);
``--refine-tol T`` stops an image's refinement once its crop moves by less than T.

Prints a markdown table: protocol, faces found, images scored, mean and median NME iod;
then, per detector, which stage found how many faces and the seconds per image each stage took
(a chain's stages time themselves; a single detector shows "-").
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--ckpt", required=True)
    ap.add_argument("--root", default=str(REPO.parent / "shared/reference/caricature_data_dev"))
    ap.add_argument("--refine", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--detectors", nargs="+", default=["accurate", "auto"])
    ap.add_argument("--refine-context", type=float, default=None, metavar="K",
                    help="refinement crops show only K x the predicted landmark box (Predictor.refine_context)")
    ap.add_argument("--refine-tol", type=float, default=None, metavar="T",
                    help="stop refining an image once its crop moves by less than T (Predictor.refine_tol; "
                         "each N of --refine is then the most)")
    ap.add_argument("--per-image", default=None, metavar="CSV",
                    help="also write each image's NME iod and crop side / ground-truth box side per protocol")
    args = ap.parse_args(argv)

    from cariface import Predictor
    from cariface.data.formats import read_caricature_data, read_image
    from cariface.eval.metrics import landmark_errors

    recs, skipped = read_caricature_data(args.root, "all", on_bad_sample="skip")
    rgbs = [read_image(r.image_path) for r in recs]
    gts = np.stack([np.asarray(r.landmarks, float) for r in recs])
    gt_boxes = [np.r_[g.min(0), g.max(0)] for g in gts]
    names = [Path(r.image_path).name for r in recs]
    print(f"{len(recs)} labelled images in {args.root} ({len(skipped)} unreadable, left out); checkpoint {args.ckpt}")
    plain = Predictor.from_checkpoint(args.ckpt, refine_passes=0, refine_context=args.refine_context,
                                      refine_tol=args.refine_tol)
    rows, stages, per_image = [], {}, {}
    gt_side = np.array([max(b[2] - b[0], b[3] - b[1]) for b in gt_boxes])

    def score(name, preds, seconds):
        nme = landmark_errors(np.stack([p.landmarks for p in preds]), gts)["nme_iod"]
        found = sum(p.face_found for p in preds)
        per_image[f"nme_iod[{name}]"] = nme
        per_image[f"crop_ratio[{name}]"] = np.array([float(p.crop[2]) for p in preds]) / gt_side  # [x0, y0, side, scale]
        rows.append((name, found, len(preds), 100 * nme.mean(), 100 * np.median(nme), 1e3 * seconds / len(preds)))

    for r in sorted({0, *args.refine}):  # the box protocol at every pass count the detectors run with
        t = time.perf_counter()
        preds = plain.predict_batch(rgbs, boxes=gt_boxes, refine_passes=r)
        score("gt box" + (f" + refine {r}" if r else ""), preds, time.perf_counter() - t)
    for d in args.detectors:
        det = Predictor.from_checkpoint(args.ckpt, detector=d, refine_context=args.refine_context,
                                        refine_tol=args.refine_tol)
        for r in args.refine:
            t = time.perf_counter()
            preds = det.predict_batch(rgbs, refine_passes=r)
            score(f"detector {d}, refine {r}", preds, time.perf_counter() - t)
        stages[d] = _stage_table(preds, names)
    whole = max(1, *args.refine)
    t = time.perf_counter()
    score(f"whole image, refine {whole}", plain.predict_batch(rgbs, refine_passes=whole), time.perf_counter() - t)
    if args.per_image:
        _write_per_image(args.per_image, names, per_image)
    print("| protocol | faces found | images scored | NME iod mean | NME iod median | ms / image |")
    print("| --- | ---: | ---: | ---: | ---: | ---: |")
    for name, found, n, mean, med, ms in rows:
        print(f"| {name} | {found} / {n} | {n} | {mean:.1f} % | {med:.1f} % | {ms:.0f} |")
    for d, table in stages.items():
        print(f"\ndetector {d}, per stage (last run):")
        print("| stage | ran on | found faces in | s / image it ran on | images |")
        print("| --- | ---: | ---: | ---: | --- |")
        for name, st in table.items():
            sec = st["seconds"] / max(1, st["ran"])
            print(f"| {name} | {st['ran']} | {st['found']} | {'-' if sec != sec else f'{sec:.2f}'} | "
                  f"{' '.join(st['images'])} |")


def _write_per_image(path: str, names: list[str], columns: dict[str, np.ndarray]) -> None:
    import csv

    from cariface.utils.files import atomic_path

    with atomic_path(Path(path)) as tmp, open(tmp, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["image", *columns])
        for i, name in enumerate(names):
            w.writerow([name, *(f"{float(v[i]):.5f}" for v in columns.values())])
    print(f"per-image figures written to {path}")


def _stage_table(preds, names) -> dict:
    """{stage: ran, found, seconds, images found} from the predictions' ``detector_stages`` (or their box source)."""
    table: dict[str, dict] = {}
    for p, name in zip(preds, names):
        tried = p.info.get("detector_stages") or [{"stage": p.info.get("detector"), "found": p.info.get("detections", 0),
                                                    "seconds": float("nan")}]
        for t in tried:
            st = table.setdefault(t["stage"], {"ran": 0, "found": 0, "seconds": 0.0, "images": []})
            st["ran"] += 1
            st["seconds"] += t["seconds"]
            if t["found"]:
                st["found"] += 1
                st["images"].append(name)
        if not p.face_found:
            table.setdefault("none (whole image)", {"ran": 0, "found": 0, "seconds": 0.0, "images": []})["images"].append(name)
    return table


if __name__ == "__main__":
    main()
