"""Turn one arbitrary image into the network's input (the same crop as training)."""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np
import torch

from .crop import MOSTLY_OUTSIDE, check_face_in_image, crop_from_box, crop_from_landmarks, crop_full_image
from .formats import read_image, to_rgb8
from .transforms import to_tensor

log = logging.getLogger(__name__)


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
    Raises:
        ValueError (FaceOutsideImageError): the box or landmarks lie wholly outside the image
            (a warning is logged when most of the crop does).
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
        lm = np.asarray(landmarks, float)
        crop_img, _, crop = crop_from_landmarks(rgb, lm, crop_scale, image_size, border=border)
        _check_region([*lm.min(0), *lm.max(0)], crop, rgb.shape, "landmarks", image)
    elif box_xyxy is not None:
        crop_img, crop = crop_from_box(rgb, box_xyxy, crop_scale, image_size, border)
        _check_region(box_xyxy, crop, rgb.shape, "box", image)
    else:
        crop_img, crop = crop_full_image(rgb, image_size, border)
    return {
        "image": to_tensor(crop_img)[None],
        "crop": torch.from_numpy(crop.astype(np.float32))[None],
        "crop_image": crop_img,
    }


def _check_region(box_xyxy, crop, shape, what: str, image) -> None:
    name = f"image {image}" if isinstance(image, (str, Path)) else f"the {shape[1]}x{shape[0]} image"
    inside = check_face_in_image(box_xyxy, crop, shape[0], shape[1], f"{what} for {name}")
    if inside < MOSTLY_OUTSIDE:
        log.warning("%s for %s: only %.0f %% of the crop lies inside the image (the rest is border fill)",
                    what, name, 100 * inside)


def refinement_crop(rgb: np.ndarray, landmarks: np.ndarray, image_size: int, crop_scale: float,
                    border: str = "replicate", context: float | None = None) -> tuple[torch.Tensor, np.ndarray]:
    """The crop of a refinement pass: the training rule around predicted landmarks.

    Args:
        rgb: (H, W, 3) uint8 original picture.
        landmarks: (N, 2) the previous pass's landmarks, image px.
        image_size: crop side S; crop_scale: the crop rule's scale; border: fill outside the image.
        context: None, or paint outside ``context`` x the landmarks' box flat (:mod:`cariface.data.context`).
    Returns:
        ((3, S, S) float32 normalised network input, crop (4,) ``[x0, y0, side, scale]``).
    """
    from .context import mask_outside_landmarks
    from .crop import crop_landmarks, make_crop, square_from_landmarks, warp_crop

    lm = np.asarray(landmarks, dtype=np.float64)
    crop = make_crop(*square_from_landmarks(lm, crop_scale), int(image_size))
    img = warp_crop(rgb, crop, int(image_size), border)
    if context is not None:
        img = mask_outside_landmarks(img, crop_landmarks(lm, crop), float(context))
    return to_tensor(img), crop


def refine(images, crops: list[np.ndarray], net: dict, passes, run, image_size: int, crop_scale: float,
           border: str = "replicate", context: float | None = None, tol: float | None = None, on_pass=None):
    """Refinement passes for a batch of pictures: re-crop around the predicted landmarks, predict again.

    Args:
        images: N (H, W, 3) uint8 RGB originals.
        crops: N (4,) crops of the pass that made ``net`` (replaced in place by the refinement crops).
        net: the first pass's outputs, a dict of (N, ...) tensors with ``landmarks`` (N, 68, 2) crop px.
        passes: N ints, the network passes each picture may have (1 + its refinements).
        run: (B, 3, S, S) normalised crops -> a dict with ``net``'s keys.
        image_size, crop_scale, border, context: :func:`refinement_crop`'s.
        tol: None (every allowed pass runs) or a convergence test: from the second refinement on,
            a picture whose next crop moved by less than ``tol`` (:func:`cariface.data.crop.crop_change`)
            from its last refinement crop stops there (its next pass would see almost the same crop).
        on_pass: None or ``f(p, ids, crops)`` called after refinement ``p`` (1, 2, ...) with the ids of
            the pictures it ran on and the crops list (e.g. to follow how the crops move).
    Returns:
        (crops, net, used): the last crops, the outputs of each picture's last pass and (N,) int the
        passes each picture had.
    """
    from .crop import crop_change, uncrop_landmarks

    used = [1] * len(crops)
    active = [n > 1 for n in passes]
    for p in range(1, max(passes, default=1)):
        todo = [i for i, n in enumerate(passes) if n > p and active[i]]
        if not todo:
            break
        lm = uncrop_landmarks(net["landmarks"][todo].double().cpu().numpy(), np.stack([crops[i] for i in todo]))
        keep, xs = [], []
        for j, i in enumerate(todo):
            x, crop = refinement_crop(images[i], lm[j], image_size, crop_scale, border, context)
            if tol is not None and p > 1 and float(crop_change(crops[i], crop)) < tol:
                active[i] = False  # converged: the last pass's outputs stay
                continue
            keep.append(i)
            xs.append(x)
            crops[i] = crop
        if not keep:
            break
        again = run(torch.stack(xs))
        for key in net:
            net[key] = net[key].clone()
            net[key][keep] = again[key]
        for i in keep:
            used[i] += 1
        if on_pass is not None:
            on_pass(p, keep, crops)
    return crops, net, used
