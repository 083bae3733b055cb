"""Refinement passes: re-crop each picture around its predicted landmarks and predict again.

A pass's crop is the training rule (``crop_scale`` x the landmarks' box) around the previous
pass's landmarks; with ``context`` the crop shows only a square of that many times the
predicted landmark box, the rest painted flat (:mod:`cariface.data.context`), so hair,
bodies and backgrounds cannot pull the face off its place. With ``tol`` a picture stops once
its crop moves by less than that (:func:`cariface.data.crop.crop_change`).
"""

from __future__ import annotations

import numpy as np
import torch

from cariface.data.context import mask_outside_landmarks
from cariface.data.crop import (crop_change, crop_landmarks, make_crop, square_from_landmarks, uncrop_landmarks,
                                warp_crop)
from cariface.data.transforms import to_tensor
from cariface.model.net_output import NetOutput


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
    lm = np.asarray(landmarks, dtype=np.float64)
    crop = make_crop(*square_from_landmarks(lm, crop_scale), int(image_size))
    img = warp_crop(rgb, crop, int(image_size), border)
    if context is not None:
        img = mask_outside_landmarks(img, crop_landmarks(lm, crop), float(context))
    return to_tensor(img), crop


def _with_rows(net: NetOutput, rows: list[int], again: NetOutput) -> NetOutput:
    """``net`` with the outputs of pictures ``rows`` replaced by ``again``'s (one row each, in order)."""
    out = []
    for old, new in zip(net, again):
        if old is None:
            out.append(None)
            continue
        old = old.clone()
        old[rows] = new
        out.append(old)
    return NetOutput(*out)


def refine(images, crops: list[np.ndarray], net: NetOutput, passes, run, image_size: int, crop_scale: float,
           border: str = "replicate", context: float | None = None, tol: float | None = None, on_pass=None,
           inputs: list[torch.Tensor] | None = None) -> tuple[list[np.ndarray], NetOutput, list[int]]:
    """Refinement passes for a batch of pictures (module docstring).

    Args:
        images: N (H, W, 3) uint8 RGB originals.
        crops: N (4,) crops of the pass that made ``net`` (replaced in place by the refinement crops).
        net: the first pass's :class:`~cariface.model.net_output.NetOutput` (N rows; ``landmarks``
            (N, 68, 2) crop px).
        passes: N ints, the network passes each picture may have (1 + its refinements).
        run: (B, 3, S, S) normalised crops -> their NetOutput (the fields ``net`` has).
        image_size, crop_scale, border, context: :func:`refinement_crop`'s.
        tol: None (every allowed pass runs) or a convergence test: from the second refinement on,
            a picture whose next crop moved by less than ``tol`` (:func:`cariface.data.crop.crop_change`)
            from its last refinement crop stops there (its next pass would see almost the same crop).
        on_pass: None or ``f(p, ids, crops)`` called after refinement ``p`` (1, 2, ...) with the ids of
            the pictures it ran on and the crops list (e.g. to follow how the crops move).
        inputs: None, or the N (3, S, S) inputs of the pass that made ``net``, replaced in place by
            each picture's last refinement input (what its last pass saw).
    Returns:
        (crops, net, used): the last crops, the outputs of each picture's last pass and (N,) int the
        passes each picture had.
    """
    used = [1] * len(crops)
    active = [n > 1 for n in passes]
    for p in range(1, max(passes, default=1)):
        todo = [i for i, n in enumerate(passes) if n > p and active[i]]
        if not todo:
            break
        lm = uncrop_landmarks(net.landmarks[todo].double().cpu().numpy(), np.stack([crops[i] for i in todo]))
        keep, xs = [], []
        for j, i in enumerate(todo):
            x, crop = refinement_crop(images[i], lm[j], image_size, crop_scale, border, context)
            if tol is not None and p > 1 and float(crop_change(crops[i], crop)) < tol:
                active[i] = False  # converged: the last pass's outputs stay
                continue
            keep.append(i)
            xs.append(x)
            crops[i] = crop
            if inputs is not None:
                inputs[i] = x
        if not keep:
            break
        net = _with_rows(net, keep, run(torch.stack(xs)))
        for i in keep:
            used[i] += 1
        if on_pass is not None:
            on_pass(p, keep, crops)
    return crops, net, used
