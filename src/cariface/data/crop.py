"""The square face crop and its inverse.

The paper states only that the network's input is 224 x 224. The crop rule
used here, a square of 1.2 x the larger side of the landmarks' bounding box
(a margin of 10 % of the box on each side), is this project's choice, a common
convention of face-alignment code; it is not from the paper.

Convention (docs/architecture.md): pixel centres sit at integer coordinates, so
an image of width W spans x in [-0.5, W - 0.5]. A crop is described by
``crop = [x0, y0, side, scale]``: the square ``[x0, x0 + side] x [y0, y0 + side]``
of the original image (continuous coordinates, so (x0, y0) is the square's
top-left *edge*, not a pixel centre) is resized to ``out_size`` pixels, with
``scale = out_size / side``. A point maps as

    u = (x - x0) * scale - 0.5,        x = x0 + (u + 0.5) / scale

so the square's left edge x0 lands on the crop's left edge -0.5.
"""

from __future__ import annotations

import cv2
import numpy as np

from .formats import FaceOutsideImageError

BORDERS = {"replicate": cv2.BORDER_REPLICATE, "constant": cv2.BORDER_CONSTANT, "reflect": cv2.BORDER_REFLECT_101}


def border_flag(border: str) -> int:
    """OpenCV border flag for "replicate" | "constant" | "reflect"."""
    if border not in BORDERS:
        raise ValueError(f"border must be one of {sorted(BORDERS)}, got {border!r}")
    return BORDERS[border]


def square_from_box(box_xyxy, scale: float = 1.2) -> tuple[float, float, float]:
    """The square around a box.

    Args:
        box_xyxy: (4,) [x_min, y_min, x_max, y_max] pixels (e.g. a detector box).
        scale: square side / larger side of the box.
    Returns:
        (cx, cy, side): square centre (the box centre) and side, pixels.
    """
    b = np.asarray(box_xyxy, dtype=np.float64).reshape(-1)
    if b.shape != (4,) or not np.isfinite(b).all():
        raise ValueError(f"box_xyxy must be 4 finite numbers [x_min, y_min, x_max, y_max], got {box_xyxy!r}")
    w, h = b[2] - b[0], b[3] - b[1]
    side = scale * max(w, h)
    if not (side > 0 and scale > 0):
        raise ValueError(f"box {b.tolist()} with scale {scale} gives a crop side {side}: expected > 0")
    return float((b[0] + b[2]) / 2), float((b[1] + b[3]) / 2), float(side)


def square_from_landmarks(landmarks: np.ndarray, scale: float = 1.2) -> tuple[float, float, float]:
    """The crop square: ``scale`` x the larger side of the landmarks' bounding box (this project's rule).

    Args:
        landmarks: (N, 2) pixels (x, y).
        scale: square side / larger side of the bounding box.
    Returns:
        (cx, cy, side): centre of the bounding box and the square side, pixels.
    """
    lm = np.asarray(landmarks, dtype=np.float64)
    if lm.ndim != 2 or lm.shape[1] != 2 or len(lm) == 0:
        raise ValueError(f"landmarks must have shape (N, 2), got {lm.shape}")
    return square_from_box([*lm.min(0), *lm.max(0)], scale)


def check_face_in_image(box_xyxy, crop: np.ndarray, height: int, width: int, what: str) -> float:
    """Reject a face region that lies wholly outside the image; measure how much of its crop is inside.

    A face box (or the landmarks' bounding box) that misses the image would give the
    network a crop of replicated border pixels and a meaningless target.

    Args:
        box_xyxy: (4,) [x_min, y_min, x_max, y_max] pixels of the face (box or landmarks' bounds).
        crop: (4,) ``[x0, y0, side, scale]`` cut around it.
        height, width: image size, pixels.
        what: names the input in the error (e.g. the image file).
    Returns:
        the share in [0, 1] of the crop square's area that lies inside the image.
    Raises:
        FaceOutsideImageError (a ValueError): the box does not overlap the image at all.
    """
    x_min, y_min, x_max, y_max = (float(v) for v in np.asarray(box_xyxy, dtype=np.float64).reshape(4))
    lo, hi_x, hi_y = -0.5, width - 0.5, height - 0.5  # image extent: pixel centres at integers
    if x_max < lo or y_max < lo or x_min > hi_x or y_min > hi_y:
        raise FaceOutsideImageError(
            f"{what}: the face region [{x_min:.1f}, {y_min:.1f}, {x_max:.1f}, {y_max:.1f}] (x_min, y_min, x_max, "
            f"y_max px) lies wholly outside the {width}x{height} image; expected landmarks or a box on the image"
        )
    x0, y0, side = float(crop[0]), float(crop[1]), float(crop[2])
    ix = max(0.0, min(x0 + side, hi_x) - max(x0, lo))
    iy = max(0.0, min(y0 + side, hi_y) - max(y0, lo))
    return ix * iy / (side * side)


MOSTLY_OUTSIDE = 0.5
"""Crops with less than this share of their area inside the image are reported (logged)."""


def make_crop(cx: float, cy: float, side: float, out_size: int = 224) -> np.ndarray:
    """Crop parameters of the square centred at (cx, cy).

    Returns:
        (4,) float64 ``[x0, y0, side, scale]`` with ``x0 = cx - side / 2`` and ``scale = out_size / side``.
    """
    if not side > 0:
        raise ValueError(f"crop side must be > 0, got {side}")
    return np.array([cx - side / 2, cy - side / 2, side, out_size / side], dtype=np.float64)


def crop_change(old: np.ndarray, new: np.ndarray) -> np.ndarray:
    """How far a crop moved: the larger of its centre's shift / the old side and |log(new side / old side)|.

    Args:
        old, new: (..., 4) crops ``[x0, y0, side, scale]``.
    Returns:
        (...) float64, unitless (0.01: the centre moved 1 % of the side, or the side changed by about 1 %).
    """
    a, b = np.asarray(old, dtype=np.float64), np.asarray(new, dtype=np.float64)
    shift = np.abs((b[..., :2] + b[..., 2:3] / 2) - (a[..., :2] + a[..., 2:3] / 2)).max(-1) / a[..., 2]
    return np.maximum(shift, np.abs(np.log(b[..., 2] / a[..., 2])))


def crop_matrix(crop: np.ndarray) -> np.ndarray:
    """Affine map from original-image pixels to crop pixels.

    Args:
        crop: (4,) ``[x0, y0, side, scale]``.
    Returns:
        (2, 3) float64 matrix M with ``[u, v] = M @ [x, y, 1]``.
    """
    x0, y0, _, s = (float(c) for c in np.asarray(crop).reshape(4))
    return np.array([[s, 0.0, -x0 * s - 0.5], [0.0, s, -y0 * s - 0.5]], dtype=np.float64)


def crop_landmarks(landmarks, crop):
    """Map points from the original image into the crop.

    Args:
        landmarks: (..., N, 2) pixels of the original image (numpy or torch).
        crop: (..., 4) ``[x0, y0, side, scale]``, broadcast against the leading dims.
    Returns:
        (..., N, 2) crop pixels, same type as ``landmarks``.
    """
    origin, scale = crop[..., None, 0:2], crop[..., None, 3:4]
    return (landmarks - origin) * scale - 0.5


def uncrop_landmarks(lm_crop, crop):
    """Map points from the crop back into the original image (inverse of :func:`crop_landmarks`).

    Args:
        lm_crop: (..., N, 2) crop pixels (numpy or torch), e.g. a model's prediction.
        crop: (..., 4) ``[x0, y0, side, scale]`` as returned with the crop (batch key ``crop``).
    Returns:
        (..., N, 2) original-image pixels, same type as ``lm_crop``.
    """
    origin, scale = crop[..., None, 0:2], crop[..., None, 3:4]
    return (lm_crop + 0.5) / scale + origin


def warp_crop(
    image: np.ndarray, crop: np.ndarray, out_size: int = 224, border: str = "replicate", fill: int = 0
) -> np.ndarray:
    """Cut and resize the crop square out of an image (bilinear, anti-aliased when shrinking).

    Args:
        image: (H, W, C) uint8.
        crop: (4,) ``[x0, y0, side, scale]`` with ``scale == out_size / side``.
        out_size: crop side in pixels.
        border: how pixels outside the image are filled: "replicate" | "constant" | "reflect".
        fill: grey value for ``border="constant"``.
    Returns:
        (out_size, out_size, C) uint8.
    """
    flag = border_flag(border)
    m = crop_matrix(crop)
    s = float(crop[3])
    # Bilinear sampling aliases when shrinking by more than 2; halve first with
    # Gaussian pyramid steps (pyrDown keeps pixel centres: new i sits on old 2i).
    levels, size = 0, image.shape[:2]
    while s * 2.0**levels < 0.5 and min(size) >= 4:
        size = ((size[0] + 1) // 2, (size[1] + 1) // 2)
        levels += 1
    factor = 2.0**levels
    src = image
    # only the part of the image the crop reads goes down the pyramid: the same pixels there, for the
    # borders that read nothing but the image's edge rows (a mirrored one reads far inside, and its
    # warp differed by one grey level on a few pixels even for crops inside the image)
    if levels and flag in (cv2.BORDER_REPLICATE, cv2.BORDER_CONSTANT):
        (r0, r1), (c0, c1) = _pyramid_window(crop, image.shape[:2], levels)
        src = image[r0:r1, c0:c1]
        m[:, 2] += m[:, :2] @ np.array([c0, r0], dtype=np.float64)
    m[:, :2] *= factor
    if levels and src.ndim == 3 and src.shape[2] > 1:
        # channel by channel: OpenCV's pyrDown on one plane is three times as fast as on interleaved
        # RGB, so splitting first halves the crop's cost; the same pixels (both filter each channel alone)
        planes = []
        for plane in cv2.split(src):
            for _ in range(levels):
                plane = cv2.pyrDown(plane)
            planes.append(cv2.warpAffine(plane, m, (out_size, out_size), flags=cv2.INTER_LINEAR, borderMode=flag,
                                         borderValue=fill))
        return cv2.merge(planes)
    for _ in range(levels):
        src = cv2.pyrDown(src)
    out = cv2.warpAffine(
        src, m, (out_size, out_size), flags=cv2.INTER_LINEAR, borderMode=flag, borderValue=(fill, fill, fill)
    )
    if out.ndim == 2:
        out = out[..., None]
    return out


def _pyramid_window(crop: np.ndarray, shape: tuple[int, int], levels: int) -> tuple[tuple[int, int], tuple[int, int]]:
    """Rows and columns ``(start, stop)`` of the image whose ``levels`` pyrDown steps give the crop's pixels.

    A level's pixel i reads the level above at 2i-2 .. 2i+2, so after L levels a pixel reaches
    2^(L+1) - 2 source pixels each way; the bilinear warp reads one level pixel beyond its
    sample. The window is the crop square widened by that reach and two level pixels, starting
    on a multiple of 2^L so that its pyramid's pixels sit on the whole image's, and clipped to
    the image, whose own edges then have the same border pixels as before. Inside the crop the
    result equals the whole image's pyramid.
    """
    x0, y0, side = (float(c) for c in np.asarray(crop).reshape(4)[:3])
    step = 2**levels
    reach = 2 * step + 2 * step  # the pyramid's reach plus two level pixels for the bilinear read
    out = []
    for lo, length in ((y0, shape[0]), (x0, shape[1])):
        start = max(0, int(np.floor(lo - reach)) // step * step)
        stop = min(length, int(np.ceil(lo + side + reach)))
        if stop - start < 4 * step:  # a sliver: the whole image keeps the level sizes' own rule
            start, stop = 0, length
        out.append((start, stop))
    return out[0], out[1]


def crop_from_box(
    image: np.ndarray, box_xyxy, scale: float = 1.2, out_size: int = 224, border: str = "replicate"
) -> tuple[np.ndarray, np.ndarray]:
    """The network's input crop around a face box (e.g. from a detector), for inference.

    Same rule as training: a square of side ``scale`` x the larger box side, centred on the box.

    Args:
        image: (H, W, 3) uint8 RGB.
        box_xyxy: (4,) [x_min, y_min, x_max, y_max] pixels.
        scale: square side / larger box side.
        out_size: crop side in pixels.
        border: "replicate" | "constant" | "reflect".
    Returns:
        (crop_image (out_size, out_size, 3) uint8, crop (4,) ``[x0, y0, side, scale]``);
        map predictions back with :func:`uncrop_landmarks`.
    """
    image = _check_image(image)
    crop = make_crop(*square_from_box(box_xyxy, scale), out_size)
    return warp_crop(image, crop, out_size, border), crop


def crop_full_image(image: np.ndarray, out_size: int = 224, border: str = "replicate"):
    """The square around the whole image (side = max(H, W)), for inputs that are already face crops.

    Returns:
        (crop_image (out_size, out_size, 3) uint8, crop (4,)); identity when the image is out_size square.
    """
    image = _check_image(image)
    h, w = image.shape[:2]
    crop = make_crop((w - 1) / 2, (h - 1) / 2, float(max(h, w)), out_size)
    return warp_crop(image, crop, out_size, border), crop


def crop_from_landmarks(
    image: np.ndarray,
    landmarks: np.ndarray,
    scale: float = 1.2,
    out_size: int = 224,
    jitter: float = 0.0,
    scale_jitter: float = 0.0,
    rng: np.random.Generator | None = None,
    border: str = "replicate",
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The training crop: square around the landmarks (see module docstring), centre optionally jittered.

    Args:
        image: (H, W, 3) uint8.
        landmarks: (N, 2) pixels of ``image``.
        scale: square side / larger side of the landmarks' bounding box (1.2, this project's choice).
        out_size: crop side in pixels.
        jitter: the centre moves by U(-jitter, jitter) x side in x and y independently.
        scale_jitter: the side is multiplied by 1 + U(-scale_jitter, scale_jitter).
        rng: random source for the jitter (required when jitter or scale_jitter > 0).
        border: "replicate" | "constant" | "reflect".
    Returns:
        (crop_image (out_size, out_size, 3) uint8, landmarks (N, 2) crop pixels, crop (4,)).
    """
    cx, cy, side = square_from_landmarks(landmarks, scale)
    if jitter > 0 or scale_jitter > 0:
        if rng is None:
            raise ValueError("crop jitter needs an rng (numpy Generator)")
        side *= 1.0 + rng.uniform(-scale_jitter, scale_jitter)
        dx, dy = rng.uniform(-jitter, jitter, size=2) * side
        cx, cy = cx + dx, cy + dy
    crop = make_crop(cx, cy, side, out_size)
    return warp_crop(image, crop, out_size, border), crop_landmarks(np.asarray(landmarks), crop), crop


def _check_image(image: np.ndarray) -> np.ndarray:
    image = np.asarray(image)
    if image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8:
        raise ValueError(f"image must be (H, W, 3) uint8 RGB, got {image.shape} {image.dtype}")
    return image
