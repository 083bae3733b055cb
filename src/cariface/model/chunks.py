"""How many faces go through the network at once (:meth:`cariface.model.network.CariFaceNet.infer`'s ``chunk``)."""

from __future__ import annotations

import torch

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
