"""The package's one ``torch.load``: weights only, and a clear error naming the file.

Apart from :mod:`cariface.utils.checkpoint_io` (which holds the Lightning plugin) so that
reading a checkpoint for prediction does not import Lightning.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import torch


def safe_torch_load(path: str | os.PathLike, map_location: Any = "cpu") -> Any:
    """``torch.load(path, weights_only=True)``; ValueError naming the file when it cannot be read that way.

    Args:
        path: a checkpoint file.
        map_location: as for ``torch.load``.
    Raises:
        FileNotFoundError: no such file. ValueError: empty, truncated or corrupt file, or
            one whose pickle asks for anything beyond tensors and plain containers.
    """
    p = Path(path).expanduser()
    if not p.is_file():
        raise FileNotFoundError(f"checkpoint {p} does not exist")
    if p.stat().st_size == 0:
        raise ValueError(f"checkpoint {p} is empty (0 bytes): a write was interrupted; delete it")
    try:
        return torch.load(p, map_location=map_location, weights_only=True)
    except Exception as exc:  # noqa: BLE001 - torch raises many types here (EOFError, RuntimeError, UnpicklingError)
        raise ValueError(
            f"checkpoint {p} could not be read with weights_only=True (truncated, corrupt, or it holds "
            f"objects other than tensors and plain containers): {type(exc).__name__}: {exc}"
        ) from exc
