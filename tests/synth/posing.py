"""A posed toy template for tests that draw over a face (accessories, fringes)."""

from __future__ import annotations

import numpy as np
import torch

from cariface.geometry import camera


def posed_template(toy_model, size: int, yaw: float = 0.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(vertices (V, 3) float64, pose (6,), rotation (3, 3)): the template filling 0.6 of a size x size
    image, centred, turned by ``yaw`` radians."""
    verts = np.asarray(toy_model.template.vertices, np.float64)
    span = np.ptp(verts[:, :2], axis=0).max()
    pose = np.array([0.6 * size / span, 0.0, yaw, 0.0, size / 2, size / 2])
    return verts, pose, camera.pose_rotation(torch.as_tensor(pose)).numpy()
