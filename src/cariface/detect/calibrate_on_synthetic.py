"""``python -m cariface.detect.calibrate_on_synthetic root=SYNTH_DIR``: fit a detector's box calibration.

    python -m cariface.detect.calibrate_on_synthetic root=SYNTH_DIR detector=blazeface num=300 upscale=2

(Hydra, ``conf/calibrate_on_synthetic.yaml``; ``--help`` lists the options.)

Runs the detector on labelled images of a set in the release layout (what
``cariface.synth`` writes: synthetic caricatures with exact landmarks), keeps
the best box of each image where one was found, and fits
:class:`~cariface.detect.box_calibration.BoxCalibration` (medians). Prints the
numbers to put in :mod:`cariface.detect.detectors`, the detection rate, and
how far the calibrated box's centre and size land from the landmark box's.
Never run it on the real development caricatures: they measure, they do not fit.
"""

from __future__ import annotations

import json
import time

import cv2
import hydra
import numpy as np
from omegaconf import DictConfig

from cariface.data.formats import read_image, read_release
from cariface.detect.box_calibration import BoxCalibration, fit_calibration
from cariface.detect.detectors import make_detector
from cariface.utils.files import atomic_write_text


def calibrate(root, detector: str = "dlib_hog", split: str = "train", num: int = 300, upscale: float = 1.0) -> dict:
    """Detect on up to ``num`` images of ``root``'s ``split`` and fit the calibration.

    Args:
        root: release-layout folder (``{split}_images.txt``, ``{split}_landmarks.txt``).
        detector: detector name.
        split: which list to read.
        num: images used (the first ``num`` in list order).
        upscale: images are enlarged by this factor first (small synthetic renders vs large real pictures).
    Returns:
        dict with the calibration, ``found`` / ``images``, seconds per image and the residual spread.
    """
    det = make_detector(detector, calibration=BoxCalibration())
    recs, _ = read_release(root, split, on_bad_sample="skip")
    recs = recs[: int(num)]
    if not recs:
        raise ValueError(f"no labelled images in the {split} split of {root}")
    boxes, lms = [], []
    t0 = time.perf_counter()
    for r in recs:
        img = read_image(r.image_path)
        if upscale != 1.0:
            img = cv2.resize(img, None, fx=upscale, fy=upscale, interpolation=cv2.INTER_CUBIC)
        found = det.detect(img)
        if len(found):
            boxes.append(found[0, :4])
            lms.append((np.asarray(r.landmarks, float) + 0.5) * upscale - 0.5)
    sec = (time.perf_counter() - t0) / len(recs)
    if not boxes:
        raise ValueError(f"{detector} found no face in {len(recs)} images of {root}")
    cal = fit_calibration(np.asarray(boxes), np.asarray(lms))
    pred = np.stack([cal.landmark_box(b) for b in boxes])
    lm = np.asarray(lms)
    size = (lm.max(1) - lm.min(1)).max(1)
    centre_err = np.linalg.norm((pred[:, :2] + pred[:, 2:]) / 2 - (lm.min(1) + lm.max(1)) / 2, axis=1) / size
    size_err = np.abs((pred[:, 2] - pred[:, 0]) / size - 1)
    return {"detector": detector, "calibration": cal.to_dict(), "found": len(boxes), "images": len(recs),
            "seconds_per_image": sec, "median_centre_error": float(np.median(centre_err)),
            "median_size_error": float(np.median(size_err)), "root": str(root), "upscale": upscale}


def run(cfg: DictConfig) -> dict:
    """:func:`calibrate` with the config's options; prints its JSON (and writes it to ``cfg.out`` when set)."""
    result = calibrate(cfg.root, str(cfg.detector), str(cfg.split), int(cfg.num), float(cfg.upscale))
    text = json.dumps(result, indent=1)
    print(text)
    if cfg.get("out"):
        atomic_write_text(cfg.out, text + "\n")
    return result


@hydra.main(config_path="../conf", config_name="calibrate_on_synthetic", version_base="1.3")
def main(cfg: DictConfig) -> None:
    run(cfg)


if __name__ == "__main__":
    main()
