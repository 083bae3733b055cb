"""Checkpoint files on disk: atomic saves, loads that never run code, and a fallback on resume.

* :class:`AtomicCheckpointIO` is the Lightning ``CheckpointIO`` plugin the entry
  points give their trainers: a checkpoint is written to a temporary file in its
  own folder, fsync'ed and moved over the old one with ``os.replace``
  (:func:`cariface.utils.files.atomic_path`), so a kill at any moment leaves the
  old file or the new one, never a truncated one (Lightning's default writes the
  final name in place). Loads go through :func:`safe_torch_load`.
* :func:`safe_torch_load` (defined in the Lightning-free :mod:`cariface.utils.safe_load`)
  is the package's one ``torch.load``: always ``weights_only=True`` (passed explicitly,
  so ``TORCH_FORCE_NO_WEIGHTS_ONLY_LOAD`` cannot turn it off), with a ``ValueError``
  naming the file for a truncated, corrupt or code-carrying checkpoint.
* :func:`usable_resume_checkpoint` checks a resume checkpoint before any work
  starts and, when ``last.ckpt`` is unreadable, falls back to the newest readable
  checkpoint in the same folder.
"""

from __future__ import annotations

import logging
import os
from pathlib import Path
from typing import Any

import torch
from lightning.pytorch.plugins.io import CheckpointIO

from .files import atomic_path
from .safe_load import safe_torch_load

log = logging.getLogger("cariface")


class AtomicCheckpointIO(CheckpointIO):
    """Lightning checkpoint IO: atomic, fsync'ed saves; weights-only loads.

    Pass it as ``Trainer(plugins=[AtomicCheckpointIO()])``.
    """

    def save_checkpoint(self, checkpoint: dict[str, Any], path: str | os.PathLike, storage_options=None) -> None:
        if storage_options is not None:
            raise TypeError(f"{type(self).__name__} takes no storage_options, got {storage_options!r}")
        with atomic_path(path, fsync=True) as tmp, open(tmp, "wb") as f:
            torch.save(checkpoint, f)

    def load_checkpoint(self, path: str | os.PathLike, map_location: Any = None, weights_only: bool | None = None,
                        **kwargs) -> dict[str, Any]:
        # weights_only is ignored on purpose: no caller of this package may load code from a checkpoint
        return safe_torch_load(path, map_location=map_location if map_location is not None else "cpu")

    def remove_checkpoint(self, path: str | os.PathLike) -> None:
        Path(path).unlink(missing_ok=True)


def _step_of(ckpt: dict) -> int:
    return int(ckpt.get("global_step", -1)) if isinstance(ckpt, dict) else -1


def usable_resume_checkpoint(path: str | os.PathLike, fallback: bool) -> str:
    """``path`` if it loads with weights only, else (``fallback``) the newest readable checkpoint beside it.

    Args:
        path: the checkpoint to resume from.
        fallback: look for another ``*.ckpt`` in the same folder (the highest
            ``global_step`` that loads) when ``path`` is unreadable; used for the
            automatic ``last.ckpt`` resume, not for an explicit ``ckpt_path``.
    Returns:
        the path to resume from (a string).
    Raises:
        ValueError: ``path`` is unreadable and no fallback exists; the message names the file.
    """
    p = Path(path)
    try:
        # one extra read of the file (about a second for the paper's model): the price of failing before any work
        safe_torch_load(p)
        return str(p)
    except ValueError as exc:
        if not fallback:
            raise
        error = exc
    candidates = []
    for other in sorted(p.parent.glob("*.ckpt")):
        if other == p or other.name.startswith("."):  # dot files are unfinished atomic writes
            continue
        try:
            candidates.append((_step_of(safe_torch_load(other)), other))
        except (ValueError, FileNotFoundError):
            log.warning("resume: %s is unreadable too; not a fallback", other)
    if not candidates:
        raise ValueError(f"{error}; no other readable checkpoint in {p.parent} to fall back to") from None
    step, best = max(candidates)
    log.error("resume: %s is unreadable (%s); falling back to %s (step %d)", p, error, best, step)
    return str(best)
