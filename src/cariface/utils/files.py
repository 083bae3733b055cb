"""The package's cache folder and atomic file writes (one home for both).

Every write that a killed job could leave half-done goes through
:func:`atomic_path`: the data is written to a temporary file in the destination
folder and moved into place with ``os.replace`` only when the write succeeded,
so readers see either the old file or the new one, never a truncated one.
With ``fsync=True`` (checkpoints) the temporary file is flushed to disk before
the move and the folder after it, so that not even a power cut can leave the
final name pointing at unwritten blocks; the many small cache files skip that cost.
"""

from __future__ import annotations

import os
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import platformdirs

CACHE_ENV = "CARIFACE_CACHE"


def cache_root() -> Path:
    """``$CARIFACE_CACHE`` if set, else the platform's user cache dir for ``cariface``."""
    env = os.environ.get(CACHE_ENV)
    if env:
        return Path(env).expanduser()
    return Path(platformdirs.user_cache_dir("cariface"))


@contextmanager
def atomic_path(path: str | os.PathLike, mode: int = 0o644, fsync: bool = False) -> Iterator[Path]:
    """A temporary path next to ``path`` that replaces it when the block exits cleanly.

    The temporary name keeps ``path``'s suffix, so writers that pick the format
    from the extension (``cv2.imwrite``, ``np.save``) work on it. The parent
    folder is created. On an exception the temporary file is removed and
    ``path`` is left as it was.

    Args:
        path: the final file.
        mode: permission bits of the final file (mkstemp makes owner-only files;
            caches may be shared).
        fsync: flush the file (and then the folder) to disk around the move.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=f".tmp{path.suffix}")
    os.close(fd)
    try:
        yield Path(tmp)
        os.chmod(tmp, mode)
        if fsync:
            _fsync_file(tmp)
        os.replace(tmp, path)
        if fsync:
            _fsync_dir(path.parent)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def _fsync_file(path: str | os.PathLike) -> None:
    # the data must be on disk before the rename makes it visible under the final name
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _fsync_dir(folder: Path) -> None:
    # the rename itself lives in the folder's entry table; some filesystems refuse this (ignored)
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically; returns the path."""
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)
    return Path(path)


def atomic_write_text(path: str | os.PathLike, text: str) -> Path:
    """UTF-8 text version of :func:`atomic_write_bytes`."""
    return atomic_write_bytes(path, text.encode("utf-8"))


def atomic_save_npz(path: str | os.PathLike, **arrays: np.ndarray) -> Path:
    """``np.savez`` (uncompressed) of ``arrays`` to ``path``, atomically; returns the path."""
    with atomic_path(path) as tmp, open(tmp, "wb") as f:
        np.savez(f, **arrays)
    return Path(path)


@contextmanager
def file_lock(path: str | os.PathLike) -> Iterator[None]:
    """Hold an exclusive advisory lock (``fcntl.flock``) on ``path`` for the block.

    Cache builders take it around "check, else build and write", so that when several
    processes start at once (DDP ranks under torchrun or srun) one builds and the
    others wait, then find the finished file instead of writing it a second time.
    The lock file is created (with its folder) and left in place; the lock is released
    when the block exits or the process dies.
    """
    import fcntl  # POSIX only: imported where a lock is taken, so the rest of this module imports anywhere

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "a") as handle:
        fcntl.flock(handle, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(handle, fcntl.LOCK_UN)
