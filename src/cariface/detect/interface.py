"""What every face detector is: the :class:`FaceDetector` interface and the check of its input image."""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np

from .box_calibration import BoxCalibration


@runtime_checkable
class FaceDetector(Protocol):
    """The interface: a name, a box calibration, and ``detect(rgb) -> (N, 5)`` boxes best first."""

    name: str
    calibration: BoxCalibration

    def detect(self, rgb: np.ndarray) -> np.ndarray: ...


def check_rgb(rgb: np.ndarray) -> np.ndarray:
    """``rgb`` as an (H, W, 3) uint8 array; ValueError naming the shape and dtype otherwise."""
    a = np.asarray(rgb)
    if a.ndim != 3 or a.shape[2] != 3 or a.dtype != np.uint8:
        raise ValueError(f"detect expects an (H, W, 3) uint8 RGB image, got {a.shape} {a.dtype}")
    return a
