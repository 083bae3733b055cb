"""Where the network looks in a picture: the face box, its crop, and the crop as network input.

:func:`find_face` is the one face-finding rule of the package (the Predictor, its folder
workers and the real-transfer scores use it): given landmarks, crop around them (the
training rule); else a given box, the same rule on the box; else the detector's best box
mapped to the expected landmark box by the detector's calibration; else the whole picture
(a pre-cropped face; source ``"whole_image"``). A box or landmarks wholly outside the
picture are a ValueError; a crop mostly outside it is logged.
"""

from __future__ import annotations

import logging
from typing import NamedTuple

import numpy as np
import torch

from cariface.data.crop import (MOSTLY_OUTSIDE, check_face_in_image, make_crop, square_from_box,
                                square_from_landmarks, warp_crop)
from cariface.data.transforms import to_tensor

log = logging.getLogger(__name__)


class FaceCrop(NamedTuple):
    """Where a picture's first network pass looks.

    crop: (4,) float64 ``[x0, y0, side, scale]`` (cariface.data.crop).
    box: (4,) float64 ``[x_min, y_min, x_max, y_max]`` face box the crop came from, or None (whole picture).
    source: "landmarks" | "box" (given) | "detector:STAGE" | "whole_image".
    info: plain-typed facts for the JSON (detector name, detections, its box and score, stages tried).
    """

    crop: np.ndarray
    box: np.ndarray | None
    source: str
    info: dict


def check_box(box) -> np.ndarray:
    """(4,) float64 ``[x_min, y_min, x_max, y_max]``; ValueError unless finite with x_max > x_min, y_max > y_min."""
    b = np.asarray(box, dtype=np.float64).reshape(-1)
    if b.shape != (4,) or not np.isfinite(b).all() or b[2] <= b[0] or b[3] <= b[1]:
        raise ValueError(f"box must be finite [x_min, y_min, x_max, y_max] with x_max > x_min, got {b}")
    return b


def find_face(rgb: np.ndarray, image_size: int, crop_scale: float, detector=None, box=None, landmarks=None,
              crop_mode: str = "landmarks", name: str | None = None) -> FaceCrop:
    """The first crop of a picture (module docstring).

    Args:
        rgb: (H, W, 3) uint8.
        image_size: crop side S in pixels; crop_scale: crop side / the face box's larger side.
        detector: None, or an object with ``detect(rgb) -> (N, 5)`` and ``calibration`` (a
            :class:`~cariface.detect.DetectorChain`'s ``detect_staged`` also says which stage found it).
        box: optional (4,) face box px; landmarks: optional (N, 2) rough landmarks px.
        crop_mode: "full" looks at the whole picture unless given a box or landmarks (no detection).
        name: the picture in messages (default: its size).
    Returns:
        :class:`FaceCrop`.
    Raises:
        ValueError: a bad box, or a box / landmarks wholly outside the picture.
    """
    S, k = int(image_size), float(crop_scale)
    h, w = rgb.shape[:2]
    if landmarks is not None:
        lm = np.asarray(landmarks, dtype=np.float64)
        crop, region = make_crop(*square_from_landmarks(lm, k), S), np.r_[lm.min(0), lm.max(0)]
        _check_region(region, crop, rgb.shape, "landmarks", name)
        return FaceCrop(crop, region, "landmarks", {})
    if box is not None:
        b = check_box(box)
        crop = make_crop(*square_from_box(b, k), S)
        _check_region(b, crop, rgb.shape, "box", name)
        return FaceCrop(crop, b, "box", {})
    whole = make_crop((w - 1) / 2, (h - 1) / 2, float(max(h, w)), S)
    if detector is None or crop_mode != "landmarks":
        return FaceCrop(whole, None, "whole_image", {})
    staged = getattr(detector, "detect_staged", None)
    if staged is not None:  # a chain: the stage that found the face and its own calibration
        res = staged(rgb)
        found, stage, calibration = res.boxes, res.stage, res.calibration
        info = {"detector": detector.name, "detections": int(len(found)), "detector_stage": stage,
                "detector_stages": res.tried}
        if getattr(detector, "skipped", None):
            info["detector_stages_skipped"] = dict(detector.skipped)
    else:
        found, stage, calibration = detector.detect(rgb), detector.name, detector.calibration
        info = {"detector": detector.name, "detections": int(len(found))}
    if not len(found):
        return FaceCrop(whole, None, "whole_image", info)
    det = found[0]
    lm_box = calibration.landmark_box(det[:4])
    info["detector_box"] = [float(v) for v in det[:4]]
    info["detector_score"] = float(det[4])
    return FaceCrop(make_crop(*square_from_box(lm_box, k), S), lm_box, f"detector:{stage}", info)


def _check_region(region, crop, shape, what: str, name: str | None) -> None:
    where = f"image {name}" if name else f"the {shape[1]}x{shape[0]} image"
    inside = check_face_in_image(region, crop, shape[0], shape[1], f"{what} for {where}")
    if inside < MOSTLY_OUTSIDE:
        log.warning("%s for %s: only %.0f %% of the crop lies inside the image (the rest is border fill)",
                    what, where, 100 * inside)


def crop_tensor(rgb: np.ndarray, crop: np.ndarray, image_size: int, border: str = "replicate") -> torch.Tensor:
    """The network input of a crop: (H, W, 3) uint8 picture, crop (4,) -> (3, S, S) float32 normalised."""
    return to_tensor(warp_crop(rgb, crop, int(image_size), border))
