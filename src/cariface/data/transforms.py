"""Training augmentation on the face crop, horizontal flip of a whole sample, and tensor conversion.

Geometric and photometric jitter use albumentations with keypoint support
(``KeypointParams(format="xy", remove_invisible=False)`` so the 68 points keep their
order and count even when they leave the crop). Albumentations' affine and flip use
the same pixel-centres-at-integers convention as the project (its keypoint hflip is
``x -> W - 1 - x``; tests/data/test_transforms.py checks it), but the flip is done
here rather than by albumentations because a flipped sample also needs its
landmarks re-ordered (left eye <-> right eye) and its mesh mirrored, and that
requires knowing whether the flip happened.

Vertices are in the canonical (pose-free) frame, so in-plane rotation, scale and
shift of the image leave them unchanged; only the flip changes them.
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from typing import TYPE_CHECKING

import cv2
import numpy as np
import torch

from cariface.geometry.landmarks import flip_landmarks
from cariface.utils import imagenet

from .crop import border_flag

if TYPE_CHECKING:
    import albumentations as A

IMAGENET_MEAN = np.array(imagenet.IMAGENET_MEAN, dtype=np.float32)
IMAGENET_STD = np.array(imagenet.IMAGENET_STD, dtype=np.float32)
# (image / 255 - mean) / std as one scale and one shift per channel, (3, 1, 1)
_TO_TENSOR_SCALE = (1.0 / (255.0 * IMAGENET_STD.astype(np.float64))).astype(np.float32)[:, None, None]
_TO_TENSOR_SHIFT = (IMAGENET_MEAN.astype(np.float64) / IMAGENET_STD).astype(np.float32)[:, None, None]


@dataclass
class AugmentConfig:
    """Augmentation settings (the ``augment`` block of conf/data/*.yaml).

    Probabilities are per sample; ranges are symmetric around "no change".
    """

    enabled: bool = True
    affine_p: float = 0.8  # probability of the rotation/scale/shift block
    rotate: float = 5.0  # degrees, in-plane rotation U(-rotate, rotate)
    scale: float = 0.05  # zoom U(1 - scale, 1 + scale)
    translate: float = 0.03  # shift U(-translate, translate) x crop size
    color_p: float = 0.5
    brightness: float = 0.2
    contrast: float = 0.2
    saturation: float = 0.2
    hue: float = 0.02
    gray_p: float = 0.05  # pencil / ink drawings are grey
    blur_p: float = 0.1
    blur_sigma: tuple[float, float] = (0.3, 1.5)
    jpeg_p: float = 0.2
    jpeg_quality: tuple[int, int] = (40, 95)
    style_p: float = 0.0  # re-draw the crop with an OpenCV art filter (cariface.data.styles)
    styles: tuple[str, ...] = ()  # names from cariface.data.styles.STYLES; empty: all
    border: str = "replicate"  # replicate | constant | reflect
    # paint the crop outside a square about the landmarks flat (cariface.data.context), as a
    # masked refinement pass sees it: probability, the square / the landmark box, centre jitter
    context_p: float = 0.0
    context_keep: tuple[float, float] = (1.0, 1.3)
    context_shift: float = 0.05
    # occluders: 1-3 flat rectangles of a random colour (albumentations' CoarseDropout), each side a
    # fraction of the crop; the labels stay, as annotators place hidden points where they must be
    erase_p: float = 0.0
    erase_holes: tuple[int, int] = (1, 3)
    erase_size: tuple[float, float] = (0.08, 0.25)

    def __post_init__(self):
        if any(isinstance(v, bool) or not float(v).is_integer() for v in self.erase_holes):
            raise ValueError(f"augment.erase_holes must be two whole numbers (lo, hi), got {self.erase_holes}")
        n_lo, n_hi = (int(v) for v in self.erase_holes)
        e_lo, e_hi = (float(v) for v in self.erase_size)
        if not (0 <= self.erase_p <= 1 and 1 <= n_lo <= n_hi and 0 < e_lo <= e_hi < 1):
            raise ValueError(f"augment.erase_p must be in [0, 1], erase_holes (lo, hi) with 1 <= lo <= hi and "
                             f"erase_size (lo, hi) with 0 < lo <= hi < 1 (fractions of the crop's side); got "
                             f"{self.erase_p}, {self.erase_holes}, {self.erase_size}")
        lo, hi = (float(v) for v in self.context_keep)
        if not (0 <= self.context_p <= 1 and 0 < lo <= hi and 0 <= self.context_shift < 0.5):
            raise ValueError(f"augment.context_p must be in [0, 1], context_keep (lo, hi) with 0 < lo <= hi and "
                             f"context_shift in [0, 0.5); got {self.context_p}, {self.context_keep}, {self.context_shift}")

    @classmethod
    def from_dict(cls, d: dict | None) -> "AugmentConfig":
        """Build from a plain dict; unknown keys raise ValueError naming them."""
        d = dict(d or {})
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(d) - known)
        if unknown:
            raise ValueError(f"unknown augment option(s) {unknown}; expected some of {sorted(known)}")
        for k in ("blur_sigma", "jpeg_quality", "styles", "context_keep", "erase_holes", "erase_size"):
            if k in d:
                d[k] = tuple(d[k])
        return cls(**d)


def build_augmentation(cfg: AugmentConfig, seed: int | None = None) -> A.Compose | None:
    """The albumentations pipeline applied to the (out_size, out_size) face crop.

    Args:
        cfg: augmentation settings.
        seed: initial seed of the pipeline (reseed per sample with ``set_random_seed``).
    Returns:
        ``A.Compose`` taking ``image`` (H, W, 3) uint8 and ``keypoints`` (68, 2) pixels, or None when disabled.
    """
    if not cfg.enabled:
        return None
    # albumentations (and the styles built on it) cost about a second of start-up, and the
    # prediction path imports this module for to_tensor: imported where a pipeline is built
    import albumentations as A

    from .styles import ArtStyle

    border = border_flag(cfg.border)
    ops = []
    if cfg.affine_p > 0:
        ops.append(
            A.Affine(
                rotate=(-cfg.rotate, cfg.rotate),
                scale=(1 - cfg.scale, 1 + cfg.scale),
                translate_percent=(-cfg.translate, cfg.translate),
                border_mode=border,
                fill=0,
                p=cfg.affine_p,
            )
        )
    if cfg.style_p > 0:  # before the colour jitter, so re-drawn crops get jittered colours too
        ops.append(ArtStyle(cfg.styles, p=cfg.style_p))
    if cfg.color_p > 0:
        ops.append(
            A.ColorJitter(
                brightness=cfg.brightness,
                contrast=cfg.contrast,
                saturation=cfg.saturation,
                hue=cfg.hue,
                p=cfg.color_p,
            )
        )
    if cfg.erase_p > 0:  # before blur and JPEG, so the occluders' edges get softened like the rest
        ops.append(A.CoarseDropout(num_holes_range=tuple(int(v) for v in cfg.erase_holes),
                                   hole_height_range=tuple(float(v) for v in cfg.erase_size),
                                   hole_width_range=tuple(float(v) for v in cfg.erase_size),
                                   fill="random_uniform", p=cfg.erase_p))
    if cfg.gray_p > 0:
        ops.append(A.ToGray(num_output_channels=3, p=cfg.gray_p))
    if cfg.blur_p > 0:
        ops.append(A.GaussianBlur(blur_limit=0, sigma_limit=cfg.blur_sigma, p=cfg.blur_p))
    if cfg.jpeg_p > 0:
        ops.append(A.ImageCompression(compression_type="jpeg", quality_range=cfg.jpeg_quality, p=cfg.jpeg_p))
    if not ops:
        return None
    return A.Compose(ops, keypoint_params=A.KeypointParams(format="xy", remove_invisible=False), seed=seed)


def apply_augmentation(
    aug: A.Compose | None, image: np.ndarray, landmarks: np.ndarray, seed: int
) -> tuple[np.ndarray, np.ndarray]:
    """Run the pipeline with a per-sample seed.

    Args:
        aug: pipeline from :func:`build_augmentation` (None: identity).
        image: (H, W, 3) uint8.
        landmarks: (N, 2) pixels.
        seed: per-sample seed, so a sample's augmentation depends only on it.
    Returns:
        (image (H, W, 3) uint8, landmarks (N, 2) float64 pixels).
    """
    if aug is None:
        return image, np.asarray(landmarks, dtype=np.float64)
    aug.set_random_seed(seed)
    out = aug(image=image, keypoints=np.asarray(landmarks, dtype=np.float32))
    kp = np.asarray(out["keypoints"], dtype=np.float64)[:, :2]
    if kp.shape != np.shape(landmarks):
        raise RuntimeError(f"augmentation changed the landmark count: {np.shape(landmarks)} -> {kp.shape}")
    return out["image"], kp


def mirror_vertices(vertices: np.ndarray, mirror: np.ndarray) -> np.ndarray:
    """Mesh of the mirrored face: ``v'_i = (-x, y, z)`` of ``v[mirror[i]]``.

    Args:
        vertices: (V, 3) canonical frame (x right as seen by the viewer).
        mirror: (V,) int, the template's left/right mirror map (an involution).
    Returns:
        (V, 3), same dtype.
    """
    out = np.asarray(vertices)[np.asarray(mirror)].copy()
    out[:, 0] *= -1
    return out


def hflip_sample(
    image: np.ndarray, landmarks: np.ndarray, vertices: np.ndarray | None = None, mirror: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """Flip a sample left/right: image, landmarks (x -> W - 1 - x, iBUG re-order) and mesh.

    Args:
        image: (H, W, 3) uint8.
        landmarks: (68, 2) pixels.
        vertices: (V, 3) or None.
        mirror: (V,) template mirror map; required when ``vertices`` is given.
    Returns:
        (image, landmarks, vertices) of the mirrored sample.
    """
    w = image.shape[1]
    flipped = np.ascontiguousarray(cv2.flip(image, 1))
    lm = flip_landmarks(landmarks, w)
    if vertices is not None:
        if mirror is None:
            raise ValueError("cannot flip a sample with vertices: the template has no mirror map (set flip_prob: 0)")
        vertices = mirror_vertices(vertices, mirror)
    return flipped, lm, vertices


def to_tensor(image: np.ndarray) -> torch.Tensor:
    """ImageNet-normalised network input.

    Args:
        image: (H, W, 3) uint8 RGB.
    Returns:
        (3, H, W) float32, ``(image / 255 - mean) / std`` per channel.
    """
    planes = cv2.split(np.ascontiguousarray(image))  # one pass to channel planes: a strided transpose took ten times as long
    if len(planes) != 3:
        raise ValueError(f"to_tensor expects an (H, W, 3) RGB image, got shape {image.shape}")
    x = np.empty((3, *image.shape[:2]), dtype=np.float32)
    for c, plane in enumerate(planes):
        x[c] = plane
    x *= _TO_TENSOR_SCALE
    x -= _TO_TENSOR_SHIFT
    return torch.from_numpy(x)


def to_image(tensor: torch.Tensor) -> np.ndarray:
    """Inverse of :func:`to_tensor` for display.

    Args:
        tensor: (3, H, W) float normalised image.
    Returns:
        (H, W, 3) uint8 RGB.
    """
    x = tensor.detach().cpu().float().numpy().transpose(1, 2, 0) * IMAGENET_STD + IMAGENET_MEAN
    return np.clip(x * 255.0 + 0.5, 0, 255).astype(np.uint8)
