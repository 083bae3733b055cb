"""Evaluation figures: CED curves and landmark/mesh overlay grids (PNG, written atomically).

``plot_ced(curves {name: (N,) errors}, path, threshold, key) -> Path``
    One CED curve per method on [0, threshold], AUC and failure rate in the legend.
``draw_landmarks_grid(images (N,H,W,3) uint8, gt (N,68,2), pred (N,68,2), path,
                      mesh_points=None, faces=None, max_images=16) -> Path``
    Ground truth green, prediction red, projected mesh as a light wireframe.
``plot_bias(bias (68,2), reference (68,2), path) -> Path``
    The shared per-landmark error (eval.regions.landmark_bias) as arrows on a mean shape.
``to_uint8_images(images) -> (N,H,W,3) uint8``
    Helper for network batches (N,3,H,W) float, optionally ImageNet-normalised.

Figures are drawn on matplotlib's Agg canvas directly (``matplotlib.figure.Figure``,
no pyplot), so they work on headless machines and the global backend is left alone.
"""

from __future__ import annotations

import io
import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from cariface.geometry.landmarks import NUM_LANDMARKS
from cariface.eval.metrics import auc, ced, failure_rate, to_numpy
from cariface.utils import imagenet
from cariface.utils.files import atomic_write_bytes

KEY_LABELS = {
    "nme_iod": "NME (inter-ocular)",
    "nme_ipn": "NME (inter-pupil)",
    "nme_diag": "NME (box diagonal)",
    "mean_px": "mean landmark error (px)",
    "vertex_rmse": "vertex RMSE (template units)",
}

IMAGENET_MEAN = np.array(imagenet.IMAGENET_MEAN)
IMAGENET_STD = np.array(imagenet.IMAGENET_STD)

GT_COLOUR = (0, 200, 0)  # RGB
PRED_COLOUR = (230, 20, 20)
MESH_COLOUR = (80, 200, 255)


def plot_ced(curves: Mapping[str, Any], path: str | os.PathLike, threshold: float, key: str = "nme_iod",
             title: str | None = None) -> Path:
    """Cumulative error distribution of several methods in one PNG.

    Args:
        curves: method name -> (N,) per-image errors (e.g. ``{"model": e1, "mean shape": e2}``).
        path: output PNG path.
        threshold: right end of the x axis, same unit as the errors (e.g. 0.10 for NME).
        key: metric key, used for the axis label (see ``KEY_LABELS``).
        title: optional figure title.
    Returns:
        The path written.
    """
    if not curves:
        raise ValueError("curves must hold at least one method name -> errors")
    fig = Figure(figsize=(5.5, 4.2), dpi=120)
    FigureCanvasAgg(fig)
    ax = fig.add_subplot()
    for name, errors in curves.items():
        x, y = ced(errors, max_error=threshold, steps=501)
        label = (f"{name}: AUC@{threshold:g} {auc(errors, threshold):.3f},"
                 f" FR {100 * failure_rate(errors, threshold):.1f}%")
        ax.plot(x, y, lw=2, label=label)
    ax.set_xlim(0, threshold)
    ax.set_ylim(-0.01, 1.01)  # keep curves lying on 0 or 1 visible
    ax.set_xlabel(KEY_LABELS.get(key, key))
    ax.set_ylabel("fraction of images")
    ax.grid(alpha=0.3)
    ax.legend(loc="lower right", fontsize=8)
    ax.set_title(title or f"CED ({key})")
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    return atomic_write_bytes(path, buf.getvalue())


def plot_bias(bias: Any, reference: Any, path: str | os.PathLike, title: str | None = None) -> Path:
    """The shared per-landmark error as arrows on a reference shape (one PNG).

    Args:
        bias: (68, 2) mean signed error (pred - gt), inter-ocular units, y down.
        reference: (68, 2) where to draw the points (e.g. the mean ground-truth shape
            in inter-ocular units, centred), y down.
        path: output PNG path.
        title: optional title.
    Returns:
        The path written.
    """
    b, r = to_numpy(bias, "bias"), to_numpy(reference, "reference")
    if b.shape != (NUM_LANDMARKS, 2) or r.shape != (NUM_LANDMARKS, 2):
        raise ValueError(f"bias and reference must have shape (68, 2), got {b.shape} and {r.shape}")
    fig = Figure(figsize=(5.0, 5.2), dpi=120)
    FigureCanvasAgg(fig)
    ax = fig.add_subplot()
    ax.plot(r[:, 0], r[:, 1], "o", color="green", ms=3, label="mean ground truth")
    ax.plot(r[:, 0] + b[:, 0], r[:, 1] + b[:, 1], "o", color="red", ms=3, label="+ mean error")
    ax.quiver(r[:, 0], r[:, 1], b[:, 0], b[:, 1], angles="xy", scale_units="xy", scale=1.0, color="red",
              width=0.004)
    ax.invert_yaxis()
    ax.set_aspect("equal")
    ax.set_xlabel("x / inter-ocular distance")
    ax.set_ylabel("y / inter-ocular distance (down)")
    ax.legend(loc="lower right", fontsize=8)
    ax.set_title(title or "mean signed landmark error", fontsize=9)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    return atomic_write_bytes(path, buf.getvalue())


def to_uint8_images(images: Any, imagenet_normalized: bool = False) -> np.ndarray:
    """Convert network images to displayable uint8 RGB.

    Args:
        images: (N, 3, H, W) or (N, H, W, 3), numpy or torch. uint8 is returned
            as is (moved to channels-last); floats are read as [0, 1] RGB, or as
            ImageNet-normalised when ``imagenet_normalized``.
    Returns:
        (N, H, W, 3) uint8.
    """
    if hasattr(images, "detach"):
        images = images.detach().cpu().numpy()
    arr = np.asarray(images)
    if arr.ndim != 4 or (arr.shape[1] != 3 and arr.shape[-1] != 3):
        raise ValueError(f"images must have shape (N, 3, H, W) or (N, H, W, 3), got {arr.shape}")
    if arr.shape[-1] != 3:
        arr = arr.transpose(0, 2, 3, 1)
    if arr.dtype == np.uint8:
        return np.ascontiguousarray(arr)
    arr = arr.astype(np.float64)
    if imagenet_normalized:
        arr = arr * IMAGENET_STD + IMAGENET_MEAN
    return np.ascontiguousarray(np.clip(np.round(arr * 255.0), 0, 255).astype(np.uint8))


def _unique_edges(faces: np.ndarray) -> np.ndarray:
    """(E, 2) int64 edges of (F, 3) triangles, each once as (low id, high id), sorted lexicographically."""
    e = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]]).astype(np.int64)
    lo, hi = e.min(1), e.max(1)
    # one int64 key per edge sorts as the pairs do, far faster than np.unique(axis=0) on the pairs
    keys = np.sort((lo << 32) | hi)
    keys = keys[np.r_[True, keys[1:] != keys[:-1]]] if len(keys) else keys
    return np.stack([keys >> 32, keys & 0xFFFFFFFF], 1)


def _front_faces(points: np.ndarray, faces: np.ndarray) -> np.ndarray:
    # The 2D points carry no depth, so cull by winding: on a mostly visible face
    # the front-facing triangles hold the larger share of the signed projected area.
    a, b, c = points[faces[:, 0]], points[faces[:, 1]], points[faces[:, 2]]
    area = (b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0])
    sign = np.sign(area.sum()) or 1.0
    return faces[area * sign > 0]


def _to_cv(points: np.ndarray, scale: float) -> np.ndarray:
    # pixel centres at integers: x' = (x + 0.5) * s - 0.5; cv2 sub-pixel shift of 4 bits
    return np.round(((points + 0.5) * scale - 0.5) * 16).astype(np.int32)


def _draw_tile(image: np.ndarray, gt: np.ndarray | None, pred: np.ndarray | None, tile: int,
               mesh: np.ndarray | None, faces: np.ndarray | None, label: str | None) -> np.ndarray:
    h, w = image.shape[:2]
    scale = tile / max(h, w)
    canvas = cv2.resize(image, (round(w * scale), round(h * scale)), interpolation=cv2.INTER_LINEAR)
    canvas = np.ascontiguousarray(canvas)
    if mesh is not None:
        overlay = canvas.copy()
        finite = np.isfinite(mesh).all(axis=1)
        if faces is not None:
            f = faces[finite[faces].all(axis=1)]
            f = _front_faces(mesh, f)
            edges = _unique_edges(f)
            if len(edges):
                pts = _to_cv(mesh, scale)
                lines = pts[edges]  # (E, 2, 2)
                cv2.polylines(overlay, list(lines), False, MESH_COLOUR, 1, cv2.LINE_AA, shift=4)
        else:
            step = max(1, len(mesh) // 2000)
            for x, y in _to_cv(mesh[finite][::step], scale):
                cv2.circle(overlay, (int(x), int(y)), 8, MESH_COLOUR, -1, cv2.LINE_AA, shift=4)
        canvas = cv2.addWeighted(overlay, 0.25, canvas, 0.75, 0.0)
    radius = max(2, round(tile / 150))
    for pts, colour in ((gt, GT_COLOUR), (pred, PRED_COLOUR)):
        if pts is None:
            continue
        for x, y in _to_cv(pts[np.isfinite(pts).all(axis=1)], scale):
            cv2.circle(canvas, (int(x), int(y)), radius * 16, colour, -1, cv2.LINE_AA, shift=4)
    if label:
        cv2.putText(canvas, label, (4, 16), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (0, 0, 0), 3, cv2.LINE_AA)
        cv2.putText(canvas, label, (4, 16), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (255, 255, 255), 1, cv2.LINE_AA)
    return canvas


def _check_points(x: Any, name: str, n: int) -> np.ndarray | None:
    if x is None:
        return None
    arr = to_numpy(x, name)
    if arr.ndim != 3 or arr.shape[0] != n or arr.shape[2] != 2:
        raise ValueError(f"{name} must have shape ({n}, K, 2), got {arr.shape}")
    return arr


def draw_landmarks_grid(images: Any, gt: Any, pred: Any, path: str | os.PathLike, mesh_points: Any = None,
                        faces: Any = None, max_images: int = 16, tile: int = 320,
                        labels: Sequence[str] | None = None, columns: int | None = None) -> Path:
    """Grid of images with ground-truth (green) and predicted (red) landmarks and the projected mesh.

    Args:
        images: (N, H, W, 3) uint8 RGB (see :func:`to_uint8_images` for network batches).
        gt: (N, 68, 2) ground-truth landmarks, pixels of ``images``, or None.
        pred: (N, 68, 2) predicted landmarks, pixels, or None.
        path: output PNG path.
        mesh_points: optional (N, V, 2) projected mesh vertices, pixels.
        faces: optional (F, 3) int triangles of the mesh; with them the mesh is
            a light wireframe of its front-facing triangles (culled by 2D
            winding), without them a light cloud of dots.
        max_images: at most this many images (the first ones) are drawn.
        tile: side in pixels of each tile (images are scaled to fit it).
        labels: optional N short texts drawn in each tile's corner (e.g. NMEs).
        columns: tiles per row (default: ceil(sqrt(n))).
    Returns:
        The path written.
    """
    if hasattr(images, "detach"):
        images = images.detach().cpu().numpy()
    imgs = np.asarray(images)
    if imgs.ndim != 4 or imgs.shape[-1] != 3 or imgs.dtype != np.uint8:
        raise ValueError(f"images must be a (N, H, W, 3) uint8 array, got {imgs.shape} {imgs.dtype}"
                         " (use to_uint8_images for network batches)")
    n_all = imgs.shape[0]
    if n_all == 0:
        raise ValueError("images is empty")
    g = _check_points(gt, "gt", n_all)
    p = _check_points(pred, "pred", n_all)
    for arr, name in ((g, "gt"), (p, "pred")):
        if arr is not None and arr.shape[1] != NUM_LANDMARKS:
            raise ValueError(f"{name} must have shape ({n_all}, 68, 2), got {arr.shape}")
    m = _check_points(mesh_points, "mesh_points", n_all)
    f = None
    if faces is not None:
        if m is None:
            raise ValueError("faces given without mesh_points")
        f = np.asarray(faces.detach().cpu().numpy() if hasattr(faces, "detach") else faces)
        if f.ndim != 2 or f.shape[1] != 3 or not np.issubdtype(f.dtype, np.integer):
            raise ValueError(f"faces must be an (F, 3) integer array, got {f.shape} {f.dtype}")
        if f.size and (f.min() < 0 or f.max() >= m.shape[1]):
            raise ValueError(f"faces index vertices outside [0, {m.shape[1]})")
    if labels is not None and len(labels) != n_all:
        raise ValueError(f"labels must hold {n_all} strings, got {len(labels)}")
    if int(max_images) < 1:
        raise ValueError(f"max_images must be >= 1, got {max_images}")

    n = min(n_all, int(max_images))
    tiles = [_draw_tile(imgs[i], None if g is None else g[i], None if p is None else p[i], int(tile),
                        None if m is None else m[i], f, None if labels is None else str(labels[i]))
             for i in range(n)]
    cols = int(columns) if columns else int(np.ceil(np.sqrt(n)))
    rows = int(np.ceil(n / cols))
    th, tw = tiles[0].shape[:2]
    gap = 2
    grid = np.full((rows * th + (rows - 1) * gap, cols * tw + (cols - 1) * gap, 3), 255, np.uint8)
    for i, t in enumerate(tiles):
        r, c = divmod(i, cols)
        grid[r * (th + gap):r * (th + gap) + th, c * (tw + gap):c * (tw + gap) + tw] = t
    ok, png = cv2.imencode(".png", cv2.cvtColor(grid, cv2.COLOR_RGB2BGR))
    if not ok:
        raise RuntimeError("cv2 could not encode the grid as PNG")
    return atomic_write_bytes(path, png.tobytes())


def draw_prediction(image: np.ndarray, landmarks: np.ndarray, mesh_points: np.ndarray | None = None,
                    faces: np.ndarray | None = None, max_side: int = 1024, label: str | None = None) -> np.ndarray:
    """One picture with predicted landmarks and the projected mesh's wireframe (front faces only).

    Args:
        image: (H, W, 3) uint8 RGB.
        landmarks: (68, 2) pixels of ``image``.
        mesh_points: (V, 2) projected mesh vertices, pixels of ``image``, or None.
        faces: (F, 3) triangles of the mesh (None: vertices drawn as dots).
        max_side: the picture is resized so its larger side is at most this.
        label: optional text in the top-left corner.
    Returns:
        (h, w, 3) uint8 RGB, ``image`` scaled by min(1, max_side / max(H, W)).
    """
    img = np.ascontiguousarray(np.asarray(image))
    if img.ndim != 3 or img.shape[2] != 3 or img.dtype != np.uint8:
        raise ValueError(f"draw_prediction expects an (H, W, 3) uint8 image, got {img.shape} {img.dtype}")
    tile = min(max(img.shape[:2]), int(max_side))
    return _draw_tile(img, None, np.asarray(landmarks, float), tile,
                      None if mesh_points is None else np.asarray(mesh_points, float), faces, label)
