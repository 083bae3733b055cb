"""How many faces go through the network at once (:meth:`cariface.model.network.CariFaceNet.infer`'s ``chunk``)."""

from __future__ import annotations

from collections.abc import Callable

import torch

from cariface.model.net_output import NetOutput, concat_outputs

CPU_FACES_PER_PASS = 4
"""Faces per forward pass on the CPU (``chunk="auto"``): a large batch's activations no longer fit
the caches there, so a few faces at a time run faster per face than the whole batch at once
(the measurements are in docs/benchmarks.md)."""


def faces_per_pass(chunk: int | str | None, device: torch.device | str) -> int | None:
    """Faces per forward pass of :meth:`~cariface.model.network.CariFaceNet.infer`: ``"auto"`` ->
    :data:`CPU_FACES_PER_PASS` on the CPU, None (no limit) elsewhere; None: no limit; a positive
    integer: that many.

    Raises:
        ValueError: for anything but None, "auto" or a positive integer.
    """
    if chunk == "auto":
        return CPU_FACES_PER_PASS if torch.device(device).type == "cpu" else None
    if chunk is None:
        return None
    if isinstance(chunk, (str, bool)) or int(chunk) != chunk or int(chunk) < 1:
        raise ValueError(f"the chunk (network_batch) must be None, 'auto' or a positive number of faces, got {chunk!r}")
    return int(chunk)


def infer_in_chunks(one_pass: Callable[[torch.Tensor, bool], NetOutput], crops: torch.Tensor, mesh: bool,
                    chunk: int | str | None) -> NetOutput:
    """``one_pass(crops, mesh)`` over crops (B, 3, S, S) at most :func:`faces_per_pass` faces at a time.

    Raises:
        ValueError: crops that are not (B, 3, S, S).
    """
    if crops.dim() != 4 or crops.shape[1] != 3:
        raise ValueError(f"infer expects crops (B, 3, S, S), got {tuple(crops.shape)}")
    n = faces_per_pass(chunk, crops.device)
    if n is None or crops.shape[0] <= n:
        return one_pass(crops, mesh)
    return concat_outputs([one_pass(part, mesh) for part in crops.split(n)])
