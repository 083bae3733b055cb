"""Run plumbing for the Hydra entry points: task wrapper, resume lookup, config helpers."""

from __future__ import annotations

import functools
import logging
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

log = logging.getLogger("cariface")

SIGTERM_EXIT_CODE = 128 + 15  # what a shell reports for a process ended by SIGTERM


def close_loggers(loggers: Any = None) -> None:
    """Finalise Lightning loggers and end any open wandb run (safe to call twice)."""
    for lg in loggers or []:
        try:
            lg.finalize("success")
        except Exception as exc:  # noqa: BLE001 - closing must never mask the real error
            log.warning("logger %s did not finalise: %s", type(lg).__name__, exc)
    try:
        import sys

        if "wandb" in sys.modules:
            import wandb

            if wandb.run is not None:
                wandb.finish()
    except Exception as exc:  # noqa: BLE001
        log.warning("wandb.finish failed: %s", exc)


def task_wrapper(task: Callable[..., tuple[dict, dict]]) -> Callable[..., tuple[dict, dict]]:
    """Wrap a task ``cfg -> (metrics, objects)`` so that loggers are always closed.

    The wrapped task returns what the task returns; on an exception the error
    is logged with the run directory and re-raised (so Hydra multiruns record
    the failure), after closing the loggers found in ``objects`` so far.
    A run stopped by SIGTERM (Lightning's ``SIGTERMException``, a ``SystemExit``
    with code 0) leaves as ``SystemExit(143)``, the shell's code for SIGTERM, so
    that schedulers do not record a pre-empted job as a success.
    """

    @functools.wraps(task)
    def wrapped(cfg, *args, **kwargs):
        from lightning.pytorch.utilities.exceptions import SIGTERMException

        objects: dict[str, Any] = kwargs.pop("objects", None) or {}
        start = time.time()
        status = "failed"
        try:
            metrics, objs = task(cfg, *args, objects=objects, **kwargs)
            objects.update(objs)
            status = "ended"
            return metrics, objects
        except SIGTERMException:
            status = "was interrupted by SIGTERM"
            log.error("task %s was interrupted by SIGTERM; resume it with resume=auto in %s (exit code %d)",
                      task.__name__, _out_dir(cfg), SIGTERM_EXIT_CODE)
            raise SystemExit(SIGTERM_EXIT_CODE) from None
        except (KeyboardInterrupt, SystemExit):
            status = "was interrupted"
            raise
        except Exception:
            log.exception("task %s failed (outputs so far in %s)", task.__name__, _out_dir(cfg))
            raise
        finally:
            close_loggers(objects.get("loggers"))
            log.info("task %s %s after %.1f s; outputs in %s", task.__name__, status, time.time() - start,
                     _out_dir(cfg))

    return wrapped


def _out_dir(cfg) -> str:
    try:
        return str(cfg.paths.output_dir)
    except Exception:  # noqa: BLE001
        return "?"


def resume_checkpoint(ckpt_path: str | None, resume: Any, output_dir: str | Path) -> str | None:
    """The checkpoint to resume from.

    The file is read here (weights only), so that a missing, truncated or unsafe
    checkpoint is reported before any data is prepared.

    Args:
        ckpt_path: explicit checkpoint (must exist and load): where the run starts from.
        resume: "auto" / true: ``output_dir/checkpoints/last.ckpt`` if it exists, also over
            ``ckpt_path`` (a rerun of a job that started from ``ckpt_path`` goes on from its own
            progress); when it is unreadable: the newest readable checkpoint beside it, with an
            error in the log; a ValueError naming it when there is none.
            null / false: no automatic resume.
        output_dir: the run directory.
    Returns:
        a path string or None.
    """
    from .checkpoint_io import usable_resume_checkpoint

    last = Path(output_dir) / "checkpoints" / "last.ckpt"
    if resume in (True, "auto", "true") and last.is_file():
        log.info("resume=auto: resuming from %s", last)
        return usable_resume_checkpoint(last, fallback=True)
    if ckpt_path not in (None, "", "null"):
        p = Path(str(ckpt_path)).expanduser()
        if not p.is_file():
            raise FileNotFoundError(f"ckpt_path={ckpt_path} does not exist")
        return usable_resume_checkpoint(p, fallback=False)
    if resume in (True, "auto", "true"):
        log.info("resume=auto: no %s yet, starting fresh", last)
    elif resume not in (None, False, "false", "null", ""):
        raise ValueError(f"resume must be 'auto', true, false or null, got {resume!r}")
    return None


def instantiate_list(node: Any) -> list:
    """Instantiate every ``_target_`` entry of a config mapping (None entries skipped)."""
    from hydra.utils import instantiate
    from omegaconf import DictConfig

    out = []
    if not node:
        return out
    if not isinstance(node, DictConfig):
        raise ValueError(f"expected a config mapping name -> {{_target_: ...}}, got {type(node).__name__}")
    for name, sub in node.items():
        if isinstance(sub, DictConfig) and "_target_" in sub:
            out.append(instantiate(sub))
        elif sub is not None:
            raise ValueError(f"config entry {name!r} has no _target_")
    return out


def to_plain(x: Any) -> Any:
    """OmegaConf containers -> plain Python (Hydra passes DictConfig for nested blocks); anything else as is."""
    from omegaconf import DictConfig, ListConfig, OmegaConf

    if isinstance(x, (DictConfig, ListConfig)):
        return OmegaConf.to_container(x, resolve=True)
    return x
