"""Hiding the picture around a face: everything outside a square about the landmarks painted flat.

On real caricatures most of a wide crop's error comes from what surrounds the
face (hair masses, bodies, busy backgrounds), not from the face's smaller size
in the crop (docs/sim2real.md, "Clothes and short necks"). A refinement pass can
therefore look only at a square about the first pass's landmarks, with the rest
of its crop painted the ImageNet mean colour (network input 0). Training shows
the network such crops too (``augment.context_p``), with the square's size and
centre jittered, so it learns to find the face inside the flat frame rather than
to read the landmarks off the frame's edge.

Squares follow the crop rule's convention (:func:`cariface.data.crop.square_from_landmarks`):
``keep`` x the larger side of the landmarks' bounding box, centred on the box.
"""

from __future__ import annotations

import numpy as np

from cariface.utils import imagenet

from .crop import square_from_landmarks

FILL = tuple(int(round(255 * m)) for m in imagenet.IMAGENET_MEAN)
"""RGB uint8 paint outside the kept square: the ImageNet mean, so the network sees zeros there."""


def kept_window(height: int, width: int, cx: float, cy: float, side: float) -> tuple[int, int, int, int]:
    """``(r0, r1, c0, c1)``: rows r0..r1-1 and columns c0..c1-1 of an image whose pixel centres lie in the square."""
    half = side / 2
    r0, r1 = max(0, int(np.ceil(cy - half))), min(height, int(np.floor(cy + half)) + 1)
    c0, c1 = max(0, int(np.ceil(cx - half))), min(width, int(np.floor(cx + half)) + 1)
    return r0, r1, c0, c1


def mask_outside_square(image: np.ndarray, cx: float, cy: float, side: float,
                        fill: tuple[int, int, int] = FILL) -> np.ndarray:
    """A copy of ``image`` with the pixels whose centres lie outside a square painted ``fill``.

    Args:
        image: (H, W, 3) uint8.
        cx, cy, side: the kept square's centre and side, pixels (pixel centres at integers).
        fill: RGB paint.
    Returns:
        (H, W, 3) uint8; the input unchanged when the square covers it.
    Raises:
        ValueError: not an (H, W, 3) image, or a square that is not finite and positive.
    """
    if image.ndim != 3 or image.shape[2] != 3:
        raise ValueError(f"mask_outside_square expects an (H, W, 3) image, got shape {image.shape}")
    if not (np.isfinite([cx, cy, side]).all() and side > 0):
        raise ValueError(f"the kept square needs a finite centre and a side > 0, got ({cx}, {cy}, {side})")
    h, w = image.shape[:2]
    r0, r1, c0, c1 = kept_window(h, w, cx, cy, side)
    if r0 == 0 and c0 == 0 and r1 == h and c1 == w:
        return image
    out = np.empty_like(image)
    out[:] = np.asarray(fill, dtype=image.dtype)
    if r1 > r0 and c1 > c0:
        out[r0:r1, c0:c1] = image[r0:r1, c0:c1]
    return out


def mask_outside_landmarks(image: np.ndarray, landmarks: np.ndarray, keep: float,
                           fill: tuple[int, int, int] = FILL) -> np.ndarray:
    """:func:`mask_outside_square` with the square of ``keep`` x the landmarks' box (``landmarks`` (N, 2) px)."""
    return mask_outside_square(image, *square_from_landmarks(landmarks, keep), fill=fill)


def random_context_mask(image: np.ndarray, landmarks: np.ndarray, rng: np.random.Generator,
                        keep: tuple[float, float], shift: float) -> np.ndarray:
    """The training form: the square's ``keep`` drawn from U(keep) and its centre moved by up to ``shift`` x its side.

    Args:
        image: (S, S, 3) uint8 crop; landmarks: (68, 2) crop px (the sample's labels).
        rng: the sample's generator.
        keep: (lo, hi) range of the kept square / the larger side of the landmark box.
        shift: centre jitter, fraction of the kept side, per axis U(-shift, shift).
    """
    cx, cy, side = square_from_landmarks(landmarks, float(rng.uniform(*keep)))
    dx, dy = rng.uniform(-shift, shift, 2) * side
    return mask_outside_square(image, cx + dx, cy + dy, side)
