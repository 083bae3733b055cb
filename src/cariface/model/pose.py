"""Pose head: maps 6 raw network outputs to a weak-perspective pose.

Pose layout (``cariface.geometry.camera``): ``[s, r_x, r_y, r_z, t_x, t_y]``.
The mapping is chosen so that raw outputs of zero give a frontal, centred face
that fills the crop the way the data module's crops do (the landmark box is
about 1/1.2 of the crop side):

    s = s0 * exp(raw_s)        (always positive)
    r = raw_r                  (zero -> frontal)
    t = t0 + raw_t * W         (zero -> landmark box centred in the crop)

``s0`` and ``t0`` come from the template's landmarks (:func:`initial_pose`).
"""

from __future__ import annotations

import numpy as np
import torch
from torch import nn


def initial_pose(landmarks_3d: np.ndarray, image_size: int, box_fill: float = 1 / 1.2) -> tuple[float, float, float]:
    """Scale and translation that frame the template's landmarks in a square crop.

    Args:
        landmarks_3d: (68, 3) template landmark positions, template units (y up).
        image_size: crop side W in pixels.
        box_fill: fraction of the crop side taken by the larger side of the
            landmark box.
    Returns:
        (s0, tx0, ty0): pixels per template unit and the crop pixel of the template origin.
    """
    lm = np.asarray(landmarks_3d, dtype=np.float64)
    if lm.ndim != 2 or lm.shape[1] != 3 or not np.isfinite(lm).all():
        raise ValueError(f"landmarks_3d must be a finite (N,3) array, got shape {lm.shape}")
    lo, hi = lm[:, :2].min(0), lm[:, :2].max(0)
    side = float(max(hi - lo))
    if side <= 0:
        raise ValueError("template landmarks span no area; cannot derive an initial scale")
    s0 = box_fill * image_size / side
    cx, cy = (lo + hi) / 2
    centre = (image_size - 1) / 2.0  # pixel centres at integers: the crop spans [-0.5, W-0.5]
    return s0, centre - s0 * cx, centre + s0 * cy  # + because image y points down


class PoseHead(nn.Module):
    """raw (B, 6) -> pose (B, 6), see module docstring.

    Args:
        image_size: crop side W in pixels.
        s0, tx0, ty0: the pose at raw = 0 (see :func:`initial_pose`).
    """

    def __init__(self, image_size: int, s0: float, tx0: float, ty0: float):
        super().__init__()
        if image_size <= 0 or not s0 > 0:
            raise ValueError(f"PoseHead needs image_size > 0 and s0 > 0, got {image_size}, {s0}")
        self.image_size = int(image_size)
        self.register_buffer("s0", torch.tensor(float(s0)))
        self.register_buffer("t0", torch.tensor([float(tx0), float(ty0)]))

    def forward(self, raw: torch.Tensor) -> torch.Tensor:
        if raw.dim() != 2 or raw.shape[1] != 6:
            raise ValueError(f"PoseHead expects raw outputs (B,6), got {tuple(raw.shape)}")
        # clamp keeps exp finite if a bad step throws raw_s far out
        s = self.s0 * torch.exp(raw[:, :1].clamp(-10.0, 10.0))
        t = self.t0 + raw[:, 4:6] * self.image_size
        return torch.cat([s, raw[:, 1:4], t], dim=1)
