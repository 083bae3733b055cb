"""Known deformations of a face-like mesh, shared by the DR round-trip tests."""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation


def smooth_weight(dist: np.ndarray, radius: float) -> np.ndarray:
    """1 at distance 0, 0 beyond ``radius``, C1 in between."""
    t = np.clip(dist / radius, 0.0, 1.0)
    return 1.0 - t * t * (3.0 - 2.0 * t)


def nose_scaled(v: np.ndarray, nose: int, factor: float = 2.0) -> np.ndarray:
    """Scale the region around vertex ``nose`` by ``factor`` about a point behind it."""
    diag = np.linalg.norm(v.max(0) - v.min(0))
    base = v[nose] - np.array([0.0, 0.0, 0.08 * diag])
    w = smooth_weight(np.linalg.norm(v - v[nose], axis=1), 0.18 * diag)[:, None]
    return v + w * (factor - 1.0) * (v - base)


def jaw_widened(v: np.ndarray, factor: float = 1.5) -> np.ndarray:
    """Widen the lower half in x, fading in from the middle of the face."""
    y0, y1 = v[:, 1].min(), v[:, 1].max()
    t = np.clip((0.5 * (y0 + y1) - v[:, 1]) / (0.5 * (y1 - y0)), 0.0, 1.0)
    w = t * t * (3 - 2 * t)
    out = v.copy()
    out[:, 0] *= 1.0 + (factor - 1.0) * w
    return out


def cheek_rotated(v: np.ndarray, degrees: float = 40.0) -> np.ndarray:
    """Rotate one cheek region about its centre, blended smoothly into the rest."""
    diag = np.linalg.norm(v.max(0) - v.min(0))
    centre = np.array([v[:, 0].max() * 0.55, v[:, 1].mean() - 0.05 * diag, 0.0])
    centre[2] = v[np.argmin(np.linalg.norm(v[:, :2] - centre[:2], axis=1)), 2]
    R = Rotation.from_rotvec(np.deg2rad(degrees) * np.array([0.3, 1.0, 0.2]) / np.linalg.norm([0.3, 1.0, 0.2])).as_matrix()
    w = smooth_weight(np.linalg.norm(v - centre, axis=1), 0.3 * diag)[:, None]
    rotated = (v - centre) @ R.T + centre
    return (1 - w) * v + w * rotated


def random_bumps(v: np.ndarray, seed: int = 0, count: int = 12, amplitude: float = 0.03) -> np.ndarray:
    """Smooth Gaussian bumps, each displacing along its own random direction near +z.

    A constant direction per bump keeps the field smooth even where the surface
    folds tightly (eyelids, lips), where displacing along vertex normals would
    fold triangles over.
    """
    rng = np.random.default_rng(seed)
    diag = np.linalg.norm(v.max(0) - v.min(0))
    disp = np.zeros_like(v)
    for c in rng.choice(len(v), size=count, replace=False):
        sigma = rng.uniform(0.05, 0.12) * diag
        direction = np.array([0.0, 0.0, 1.0]) + 0.5 * rng.normal(size=3)
        direction /= np.linalg.norm(direction)
        amp = rng.uniform(-1, 1) * amplitude * diag
        disp += amp * np.exp(-((np.linalg.norm(v - v[c], axis=1) / sigma) ** 2))[:, None] * direction
    return v + disp


def twisted(v: np.ndarray, max_degrees: float) -> np.ndarray:
    """Rotate each horizontal slab about the y axis by an angle growing smoothly with height."""
    y0, y1 = v[:, 1].min(), v[:, 1].max()
    t = (v[:, 1] - y0) / (y1 - y0)
    ang = np.deg2rad(max_degrees) * t * t * (3 - 2 * t)
    c, s = np.cos(ang), np.sin(ang)
    out = v.copy()
    out[:, 0] = c * v[:, 0] + s * v[:, 2]
    out[:, 2] = -s * v[:, 0] + c * v[:, 2]
    return out
