"""The test split's predictions, collected batch by batch and gathered over the ranks.

Every Table 2 method's ``test_step`` appends one *part* per batch (names, predictions,
ground truth, per-image vertex error, ms / image of the timed batches, the first crops
for the report grid); :func:`gather_test_outputs` turns the parts of every rank into the
``test_outputs`` dict the :class:`~cariface.callbacks.test_report.TestReport` callback
scores, in dataset order, so that the report covers the whole set under DDP as in one
process (:mod:`cariface.utils.distributed`).
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np
import torch

from cariface.utils.distributed import gather_objects, interleaved_order
from cariface.utils.imagenet import IMAGENET_MEAN, IMAGENET_STD

TIMED_TEST_BATCHES = 6
"""Test batches whose prediction is timed again for the report's ms / image."""


def median_ms_per_image(timings: list) -> float:
    """Median of per-batch ms / image, leaving out the first (warm-up) batch when there are more."""
    t = [float(x) for x in timings if x is not None]
    return float(np.median(t[1:] if len(t) > 1 else t)) if t else float("nan")


def time_per_image(predict, images: torch.Tensor) -> float:
    """Milliseconds per image of ``predict(images)`` on the images' device.

    The same measurement for every Table 2 method: wall clock around one batch,
    synchronised on CUDA.
    """
    sync = torch.cuda.synchronize if images.device.type == "cuda" else (lambda: None)
    sync()
    start = time.perf_counter()
    predict(images)
    sync()
    return 1000.0 * (time.perf_counter() - start) / max(1, images.shape[0])


def denormalize_images(image: torch.Tensor) -> np.ndarray:
    """(B,3,H,W) ImageNet-normalised float -> (B,H,W,3) uint8 RGB."""
    mean = torch.tensor(IMAGENET_MEAN, device=image.device).view(1, 3, 1, 1)
    std = torch.tensor(IMAGENET_STD, device=image.device).view(1, 3, 1, 1)
    x = (image.detach().float() * std + mean).clamp(0, 1) * 255.0
    return x.round().to(torch.uint8).permute(0, 2, 3, 1).cpu().numpy()


def dataset_positions(shares: list[list[dict[str, Any]]]) -> list[np.ndarray]:
    """Test-set position of every item of every part, parts listed rank by rank.

    ``shares[r]`` holds rank ``r``'s parts (batches) in the order it scored them; its
    ``i``-th item is position ``r + W * i`` of the set (``cariface.utils.distributed.eval_sampler``;
    plain order for one process).
    """
    out = []
    for r, share in enumerate(shares):
        sizes = [len(p["names"]) for p in share]
        if not sizes:
            continue
        # this rank's positions: entry r of the interleaving of len(shares) ranks
        mine = interleaved_order([sum(sizes) if k == r else 0 for k in range(len(shares))])
        out.extend(np.split(mine, np.cumsum(sizes)[:-1]))
    return out


def gather_test_outputs(parts: list[dict[str, Any]], skipped: list[dict[str, str]], keep_images: int) -> dict:
    """Every rank's parts -> the ``test_outputs`` dict (a no-op gather in one process).

    Args:
        parts: this rank's parts, each with ``names``, ``pred`` (b,68,2), ``gt`` (b,68,2),
            ``vertex_rmse`` (b,), ``ms`` (float or None) and optionally ``images`` (k,S,S,3)
            uint8 / ``mesh_2d`` (k,P,2), its first crops for the report grid.
        skipped: the samples the data left out on this rank ({name, reason}).
        keep_images: report grid size: the crops of the first this many positions are kept.
    Returns:
        ``names``, ``pred``, ``gt``, ``vertex_rmse``, ``ms_per_image``, ``skipped`` and, when
        images were kept, ``images`` / ``mesh_2d``, all in dataset order; only ``skipped``
        when no rank scored an image; {} when there was nothing at all.
    """
    shares = gather_objects(parts)
    flat = [p for share in shares for p in share]
    gone = [s for share in gather_objects(skipped) for s in share]
    if not flat:
        return {"skipped": gone} if gone else {}
    pos = dataset_positions(shares)  # one array per part
    order = np.argsort(np.concatenate(pos), kind="stable")
    names = [n for p in flat for n in p["names"]]
    res: dict[str, Any] = {"names": [names[i] for i in order]}
    for key in ("pred", "gt", "vertex_rmse"):
        res[key] = np.concatenate([p[key] for p in flat])[order]
    kept = [(p, q[: len(p["images"])]) for p, q in zip(flat, pos) if "images" in p]
    if kept:
        # each rank kept its own first images; the report shows those of the first positions
        first = np.argsort(np.concatenate([q for _, q in kept]), kind="stable")[:keep_images]
        res["images"] = np.concatenate([p["images"] for p, _ in kept])[first]
        res["mesh_2d"] = np.concatenate([p["mesh_2d"] for p, _ in kept])[first]
    res["ms_per_image"] = median_ms_per_image([p["ms"] for p in flat])
    res["skipped"] = gone
    return res
