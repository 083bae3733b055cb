"""A classical landmark baseline: dlib's ensemble of regression trees (Kazemi and Sullivan 2014).

``ERTBaseline.train(images, landmarks, boxes=None, **options) -> ERTBaseline``
``ERTBaseline.predict(images, boxes (N,4)) -> (N,68,2)``
``ERTBaseline.save(path)`` / ``ERTBaseline.load(path)``

The cascade starts from the mean training shape placed in a box and refines it
from pixel-intensity differences; it needs a face box at test time. We train
and test with the ground-truth landmarks' box (``baselines.landmark_boxes``)
padded by ``pad`` of its size on each side, i.e. the same oracle box as the
other baselines, so the comparison isolates the landmark regressor.

dlib stores landmark positions as integer pixels (pixel centres at integers,
as in OpenCV), so training labels are rounded: at most 0.5 px per coordinate.
``upsample=k`` trains and predicts on images scaled by k to shrink that to
0.5/k px, at about k^2 the cost. Needs the ``dlib-bin`` wheel (``import dlib``).
"""

from __future__ import annotations

import json
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from cariface.eval.baselines import landmark_boxes
from cariface.geometry.landmarks import NUM_LANDMARKS
from cariface.eval.metrics import to_numpy
from cariface.utils.files import atomic_path, atomic_write_text


def _dlib():
    try:
        import dlib
    except ImportError as exc:  # pragma: no cover - depends on the environment
        raise ImportError("the ERT baseline needs dlib: pip install dlib-bin") from exc
    return dlib


def _image_list(images: Any) -> list[np.ndarray]:
    if hasattr(images, "detach"):
        images = images.detach().cpu().numpy()
    seq = list(images) if not isinstance(images, np.ndarray) else [images[i] for i in range(images.shape[0])]
    out = []
    for i, img in enumerate(seq):
        a = np.asarray(img)
        if a.dtype != np.uint8 or not (a.ndim == 2 or (a.ndim == 3 and a.shape[2] == 3)):
            raise ValueError(f"images[{i}] must be an (H, W, 3) or (H, W) uint8 array, got {a.shape} {a.dtype}")
        out.append(np.ascontiguousarray(a))
    if not out:
        raise ValueError("images is empty")
    return out


def _scale_image(img: np.ndarray, k: int) -> np.ndarray:
    if k == 1:
        return img
    return np.ascontiguousarray(cv2.resize(img, (img.shape[1] * k, img.shape[0] * k),
                                           interpolation=cv2.INTER_LINEAR))


def _to_scaled(points: np.ndarray, k: int) -> np.ndarray:
    return (points + 0.5) * k - 0.5  # pixel centres at integers in both frames


def _from_scaled(points: np.ndarray, k: int) -> np.ndarray:
    return (points + 0.5) / k - 0.5


def _rectangle(dlib, box: np.ndarray, pad: float, k: int):
    x0, y0, x1, y1 = box
    px, py = pad * (x1 - x0), pad * (y1 - y0)
    (l, t), (r, b) = _to_scaled(np.array([[x0 - px, y0 - py], [x1 + px, y1 + py]]), k)
    return dlib.rectangle(int(round(l)), int(round(t)), int(round(r)), int(round(b)))


def _check_boxes(boxes: Any, n: int) -> np.ndarray:
    b = to_numpy(boxes, "boxes")
    if b.shape != (n, 4):
        raise ValueError(f"boxes must have shape ({n}, 4) [x0, y0, x1, y1], got {b.shape}")
    if not np.isfinite(b).all() or ((b[:, 2:] - b[:, :2]) <= 0).any():
        raise ValueError("boxes must be finite with x1 > x0 and y1 > y0")
    return b


class ERTBaseline:
    """A trained dlib shape predictor plus the box padding and scale it was trained with."""

    def __init__(self, predictor: Any, pad: float = 0.1, upsample: int = 1):
        self.predictor = predictor
        self.pad = float(pad)
        self.upsample = int(upsample)

    @classmethod
    def train(cls, images: Any, landmarks: Any, boxes: Any = None, *, pad: float = 0.1, upsample: int = 1,
              cascade_depth: int = 10, tree_depth: int = 4, num_trees_per_cascade_level: int = 500,
              nu: float = 0.1, oversampling_amount: int = 20, feature_pool_size: int = 400,
              num_test_splits: int = 20, num_threads: int = 2, seed: int = 0,
              verbose: bool = False) -> ERTBaseline:
        """Train an ERT cascade (dlib's defaults except ``num_threads``).

        Args:
            images: N uint8 images, (H, W, 3) RGB or (H, W) grey; a list (sizes may
                differ) or an (N, H, W, 3) array.
            landmarks: (N, 68, 2) ground-truth landmarks, pixels of each image.
            boxes: optional (N, 4) ``[x0, y0, x1, y1]`` face boxes, pixels; default
                the landmarks' own boxes. Each is padded by ``pad`` of its size per side.
            upsample: integer image scale used inside (see module docstring).
            Others: dlib ``shape_predictor_training_options`` of the same name.
        Returns:
            The trained baseline.
        """
        dlib = _dlib()
        imgs = _image_list(images)
        lm = to_numpy(landmarks, "landmarks")
        if lm.shape != (len(imgs), NUM_LANDMARKS, 2):
            raise ValueError(f"landmarks must have shape ({len(imgs)}, 68, 2) to match images, got {lm.shape}")
        b = landmark_boxes(lm) if boxes is None else _check_boxes(boxes, len(imgs))
        if int(upsample) < 1:
            raise ValueError(f"upsample must be a positive integer, got {upsample}")
        k = int(upsample)
        objects = []
        for i in range(len(imgs)):
            pts = np.round(_to_scaled(lm[i], k)).astype(int)
            parts = dlib.points([dlib.point(int(x), int(y)) for x, y in pts])
            objects.append([dlib.full_object_detection(_rectangle(dlib, b[i], pad, k), parts)])
        opts = dlib.shape_predictor_training_options()
        opts.cascade_depth = int(cascade_depth)
        opts.tree_depth = int(tree_depth)
        opts.num_trees_per_cascade_level = int(num_trees_per_cascade_level)
        opts.nu = float(nu)
        opts.oversampling_amount = int(oversampling_amount)
        opts.feature_pool_size = int(feature_pool_size)
        opts.num_test_splits = int(num_test_splits)
        opts.num_threads = max(1, int(num_threads))
        opts.random_seed = str(seed)
        opts.be_verbose = bool(verbose)
        predictor = dlib.train_shape_predictor([_scale_image(im, k) for im in imgs], objects, opts)
        return cls(predictor, pad=pad, upsample=k)

    def predict(self, images: Any, boxes: Any) -> np.ndarray:
        """Landmarks of each image inside its box.

        Args:
            images: N uint8 images as in :meth:`train`.
            boxes: (N, 4) ``[x0, y0, x1, y1]`` pixels, same kind of box as in
                training (e.g. ``landmark_boxes(gt)`` for the oracle-box protocol).
        Returns:
            (N, 68, 2) float64 pixels.
        """
        dlib = _dlib()
        imgs = _image_list(images)
        b = _check_boxes(boxes, len(imgs))
        k = self.upsample
        out = np.empty((len(imgs), NUM_LANDMARKS, 2))
        for i, img in enumerate(imgs):
            det = self.predictor(_scale_image(img, k), _rectangle(dlib, b[i], self.pad, k))
            if det.num_parts != NUM_LANDMARKS:
                raise ValueError(f"the shape predictor gives {det.num_parts} points, expected 68")
            pts = np.array([[p.x, p.y] for p in det.parts()], dtype=np.float64)
            out[i] = _from_scaled(pts, k)
        return out

    def save(self, path: str | os.PathLike) -> Path:
        """Write the predictor to ``path`` (dlib .dat) and its settings to ``path + '.json'``, atomically."""
        path = Path(path)
        with atomic_path(path) as tmp:
            self.predictor.save(str(tmp))
        atomic_write_text(Path(f"{path}.json"), json.dumps({"pad": self.pad, "upsample": self.upsample}) + "\n")
        return path

    @classmethod
    def load(cls, path: str | os.PathLike) -> ERTBaseline:
        """Read a predictor written by :meth:`save` (a bare dlib .dat gets pad 0.1, upsample 1)."""
        dlib = _dlib()
        path = Path(path)
        if not path.is_file():
            raise FileNotFoundError(f"shape predictor file not found: {path}")
        settings = {"pad": 0.1, "upsample": 1}
        side = Path(f"{path}.json")
        if side.is_file():
            settings.update(json.loads(side.read_text()))
        try:
            predictor = dlib.shape_predictor(str(path))
        except RuntimeError as exc:
            raise ValueError(f"{path} is not a dlib shape predictor file: {exc}") from exc
        return cls(predictor, pad=settings["pad"], upsample=settings["upsample"])


def train(images: Sequence[np.ndarray] | np.ndarray, landmarks: Any, **kwargs: Any) -> ERTBaseline:
    """Shortcut for :meth:`ERTBaseline.train`."""
    return ERTBaseline.train(images, landmarks, **kwargs)
