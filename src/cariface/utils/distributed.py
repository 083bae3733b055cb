"""What the training code needs from torch.distributed, safe to call in a single process.

Evaluation under DDP splits the validation/test set over the ranks without
repeating samples (:func:`eval_sampler`; a rank left without a sample by a split smaller
than the group runs one empty batch); each rank sums its per-image errors
and counts its images, and :func:`mean_over_ranks` adds both over the ranks
before dividing, so that the figure is the mean over every image, whatever
the share of each rank (a mean of per-rank means would weigh a rank that
scored fewer images as much as one that scored more). Test predictions are
gathered on every rank with :func:`gather_objects` and put back in dataset
order with :func:`interleaved_order`.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch


def is_distributed() -> bool:
    """True inside an initialised process group of more than one process."""
    return torch.distributed.is_available() and torch.distributed.is_initialized() and world_size() > 1


def world_size() -> int:
    """Processes in the default group (1 without one)."""
    if torch.distributed.is_available() and torch.distributed.is_initialized():
        return int(torch.distributed.get_world_size())
    return 1


def rank() -> int:
    """This process's rank in the default group (0 without one)."""
    if torch.distributed.is_available() and torch.distributed.is_initialized():
        return int(torch.distributed.get_rank())
    return 0


def mean_over_ranks(sums: torch.Tensor, counts: torch.Tensor) -> torch.Tensor:
    """``sum over ranks of sums / sum over ranks of counts``, element-wise.

    Args:
        sums: (K,) this rank's sums (e.g. of per-image errors), any float dtype.
        counts: (K,) how many items entered each sum on this rank.
    Returns:
        (K,) float64 means over the items of every rank (NaN where no rank had any),
        on ``sums``' device; the same tensor on every rank.
    """
    both = torch.stack([sums.detach().to(torch.float64), counts.detach().to(torch.float64, copy=True).to(sums.device)])
    if is_distributed():
        torch.distributed.all_reduce(both, op=torch.distributed.ReduceOp.SUM)
    total, n = both[0], both[1]
    return torch.where(n > 0, total / n.clamp_min(1.0), torch.full_like(total, float("nan")))


def gather_objects(obj: Any) -> list[Any]:
    """``[obj of rank 0, obj of rank 1, ...]`` on every rank (``[obj]`` in a single process)."""
    if not is_distributed():
        return [obj]
    out: list[Any] = [None] * world_size()
    torch.distributed.all_gather_object(out, obj)
    return out


def interleaved_order(sizes: list[int]) -> np.ndarray:
    """Dataset positions of the concatenated per-rank items of :func:`eval_sampler`.

    Rank ``r`` of ``W`` scores positions ``r, r + W, r + 2W, ...``; given each rank's
    item count, returns the (N,) int64 position of every item of the rank-by-rank
    concatenation, so that ``argsort`` of it restores the dataset order.
    """
    w = len(sizes)
    return np.concatenate([r + w * np.arange(n, dtype=np.int64) for r, n in enumerate(sizes)] or [np.zeros(0, np.int64)])


PAD = -1
"""The one position :func:`eval_sampler` gives a rank that an evaluation split has no sample for."""


class Padding:
    """What a :class:`PaddedSet` returns for :data:`PAD`: no sample; :class:`DropPadding` removes it."""

    def __repr__(self) -> str:
        return "Padding()"


class EvalShareSampler(torch.utils.data.distributed.DistributedSampler):
    """Rank ``r`` of ``W``: the positions ``r, r + W, r + 2W, ...`` of the set, each once, in order.

    A set of ``N < W`` samples leaves ranks ``N .. W-1`` without one; each of those gets the one
    position :data:`PAD` instead (``padded`` is then True), so that it still runs one batch, an
    empty one once :class:`DropPadding` has removed the padding, and joins the other ranks'
    collective calls at the epoch end. No sample is repeated, so none counts twice.
    (A ``DistributedSampler``, so Lightning keeps it instead of injecting its own.)
    """

    def __init__(self, dataset, num_replicas: int, rank: int):
        super().__init__(dataset, num_replicas=num_replicas, rank=rank, shuffle=False, drop_last=False)
        n = len(dataset)
        self.positions = list(range(rank, n, num_replicas)) or ([PAD] if n else [])
        self.padded = self.positions == [PAD]
        self.num_samples = len(self.positions)
        self.total_size = n

    def __iter__(self):
        return iter(self.positions)

    def __len__(self) -> int:
        return self.num_samples


class PaddedSet(torch.utils.data.Dataset):
    """``dataset`` that also answers :data:`PAD` (with a :class:`Padding`); other positions as ``dataset``."""

    def __init__(self, dataset):
        self.dataset = dataset

    def __len__(self) -> int:
        return len(self.dataset)

    def __getitem__(self, i):
        return Padding() if i == PAD else self.dataset[i]


class DropPadding:
    """``collate`` of a batch's items without the :class:`Padding` ones (picklable, for loader workers)."""

    def __init__(self, collate):
        self.collate = collate

    def __call__(self, items: list):
        return self.collate([it for it in items if not isinstance(it, Padding)])


def eval_sampler(dataset, num_replicas: int | None = None, rank_: int | None = None) -> EvalShareSampler | None:
    """The :class:`EvalShareSampler` of this rank for an evaluation split of ``dataset``.

    Lightning's default for validation/test pads the shares by repeating samples so that
    every rank gets as many; a repeated sample would count twice in the figures. Here each
    sample is scored once; a rank the split has no sample for gets :data:`PAD` (read it
    through :class:`PaddedSet` and collate with :class:`DropPadding`; ``sampler.padded``).
    Returns None outside a process group (the loader then reads the set in order).
    """
    w = world_size() if num_replicas is None else int(num_replicas)
    if w <= 1:
        return None
    return EvalShareSampler(dataset, num_replicas=w, rank=rank() if rank_ is None else int(rank_))
