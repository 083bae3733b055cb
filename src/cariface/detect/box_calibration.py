"""From a detector's face box to the box the 68 landmarks span.

A face detector's box is not the landmark box: dlib's HOG box runs from the
brows to the mouth or chin and is narrower than the jaw, and real caricatures
have huge chins and foreheads. The network was trained on crops around the
landmark box, so a detector box is first mapped to the expected landmark box:

    centre = box centre + (dx, dy) * box_size,      size = scale * box_size

with ``box_size`` the larger side of the detector box and ``size`` the larger
side of the landmark box. The three numbers are fitted (medians, robust to the
odd bad detection) on synthetic images whose landmarks are known
(:func:`fit_calibration`; ``python -m cariface.detect.calibrate_on_synthetic``), and the
crop is then refined from the predicted landmarks.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class BoxCalibration:
    """Detector box -> expected landmark box.

    Attributes:
        dx, dy: landmark-box centre minus detector-box centre, in detector box sizes (y down).
        scale: larger landmark-box side / larger detector-box side.
        fitted_on: how many images the numbers come from (0: a hand-set guess).
    """

    dx: float = 0.0
    dy: float = 0.0
    scale: float = 1.0
    fitted_on: int = 0

    def landmark_box(self, box_xyxy) -> np.ndarray:
        """(4,) detector box ``[x_min, y_min, x_max, y_max]`` px -> (4,) square expected landmark box, px."""
        b = np.asarray(box_xyxy, dtype=np.float64).reshape(-1)[:4]
        if b.shape != (4,) or not np.isfinite(b).all() or b[2] <= b[0] or b[3] <= b[1]:
            raise ValueError(f"detector box must be finite [x_min, y_min, x_max, y_max] with positive size, got {b}")
        size = max(b[2] - b[0], b[3] - b[1])
        cx = (b[0] + b[2]) / 2 + self.dx * size
        cy = (b[1] + b[3]) / 2 + self.dy * size
        half = self.scale * size / 2
        return np.array([cx - half, cy - half, cx + half, cy + half])

    def to_dict(self) -> dict:
        return {"dx": float(self.dx), "dy": float(self.dy), "scale": float(self.scale), "fitted_on": int(self.fitted_on)}


def fit_calibration(boxes: np.ndarray, landmarks: np.ndarray) -> BoxCalibration:
    """Fit :class:`BoxCalibration` from detector boxes and the true landmarks of the same faces.

    Args:
        boxes: (N, 4+) detector boxes ``[x_min, y_min, x_max, y_max, ...]`` px, one per image.
        landmarks: (N, 68, 2) true landmarks px.
    Returns:
        the median offsets and size ratio over the N faces.
    """
    b = np.asarray(boxes, dtype=np.float64)[:, :4]
    lm = np.asarray(landmarks, dtype=np.float64)
    if b.ndim != 2 or lm.ndim != 3 or len(b) != len(lm) or len(b) == 0 or lm.shape[2] != 2:
        raise ValueError(f"fit_calibration needs boxes (N, 4) and landmarks (N, 68, 2), N > 0; got {b.shape}, {lm.shape}")
    size = np.maximum(b[:, 2] - b[:, 0], b[:, 3] - b[:, 1])
    lo, hi = lm.min(1), lm.max(1)
    dx = ((lo[:, 0] + hi[:, 0]) / 2 - (b[:, 0] + b[:, 2]) / 2) / size
    dy = ((lo[:, 1] + hi[:, 1]) / 2 - (b[:, 1] + b[:, 3]) / 2) / size
    scale = (hi - lo).max(1) / size
    return BoxCalibration(float(np.median(dx)), float(np.median(dy)), float(np.median(scale)), int(len(b)))
