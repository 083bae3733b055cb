"""Pictures in: paths or arrays to (H, W, 3) uint8 RGB, and the image files of a folder."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from cariface.data.formats import IMAGE_SUFFIXES, read_image, to_rgb8


def as_rgb(image, name: str = "image") -> np.ndarray:
    """A path or array -> (H, W, 3) uint8 RGB (grey, RGBA and 16-bit converted).

    Raises:
        FileNotFoundError / ValueError: a file that cannot be read as a picture (named), or an
            array that is not (H, W[, 1|2|3|4]).
    """
    if isinstance(image, (str, Path)):
        return read_image(image)
    arr = np.asarray(image)
    if arr.ndim == 3 and arr.shape[2] == 3 and arr.dtype == np.uint8:
        return arr
    if arr.ndim == 2 or (arr.ndim == 3 and arr.shape[2] in (1, 2, 4)):
        if arr.ndim == 3 and arr.shape[2] == 4:  # RGBA array: to_rgb8 expects OpenCV's BGRA order
            arr = arr[..., [2, 1, 0, 3]]
        return to_rgb8(arr, name)
    raise ValueError(f"{name} must be a path or an (H, W[, 1|3|4]) image array, got {arr.shape} {arr.dtype}")


def list_images(folder: str | Path) -> list[Path]:
    """Image files (``IMAGE_SUFFIXES``) directly in ``folder``, or ``[folder]`` for a single file; sorted."""
    p = Path(folder).expanduser()
    if p.is_file():
        return [p]
    if not p.is_dir():
        raise FileNotFoundError(f"input {p} is neither an image file nor a folder")
    return sorted(f for f in p.iterdir() if f.is_file() and f.suffix.lower() in IMAGE_SUFFIXES)
