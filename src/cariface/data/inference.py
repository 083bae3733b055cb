"""Turn one arbitrary image into the network's input (the same crop as training)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from .crop import crop_from_box, crop_from_landmarks, crop_full_image
from .formats import read_image, to_rgb8
from .transforms import to_tensor


def prepare_image(
    image: str | Path | np.ndarray,
    box_xyxy=None,
    landmarks: np.ndarray | None = None,
    image_size: int = 224,
    crop_scale: float = 1.2,
    border: str = "replicate",
) -> dict:
    """Crop and normalise one image for inference.

    The crop square is built from ``landmarks`` when given (the training rule), else
    from ``box_xyxy`` (e.g. a face detector's box, same rule), else the whole image.

    Args:
        image: a file path, or an (H, W, 3) uint8 RGB / (H, W) grey array.
        box_xyxy: (4,) [x_min, y_min, x_max, y_max] pixels, or None.
        landmarks: (68, 2) (or (N, 2)) pixels, or None.
        image_size: crop side S.
        crop_scale: square side / larger side of the box.
        border: "replicate" | "constant" | "reflect".
    Returns:
        dict with ``image`` (1, 3, S, S) float32 normalised, ``crop`` (1, 4) float32
        ``[x0, y0, side, scale]`` (map predictions back with ``uncrop_landmarks``),
        ``crop_image`` (S, S, 3) uint8 RGB.
    """
    if isinstance(image, (str, Path)):
        rgb = read_image(image)
    else:
        arr = np.asarray(image)
        if arr.ndim == 3 and arr.shape[2] == 3 and arr.dtype == np.uint8:
            rgb = arr
        elif arr.ndim == 2:
            rgb = to_rgb8(arr, "image")
        else:
            raise ValueError(f"image must be a path or an (H, W, 3) uint8 RGB array, got {arr.shape} {arr.dtype}")
    if landmarks is not None:
        crop_img, _, crop = crop_from_landmarks(rgb, np.asarray(landmarks, float), crop_scale, image_size,
                                                border=border)
    elif box_xyxy is not None:
        crop_img, crop = crop_from_box(rgb, box_xyxy, crop_scale, image_size, border)
    else:
        crop_img, crop = crop_full_image(rgb, image_size, border)
    return {
        "image": to_tensor(crop_img)[None],
        "crop": torch.from_numpy(crop.astype(np.float32))[None],
        "crop_image": crop_img,
    }
