"""What a rerun does with a run folder: ``job.json`` and the skip / resume / start decision.

A multirun that was stopped (killed, crashed, pre-empted on SLURM) is continued
by running the same command again with the same sweep folder: each job lands in
the same ``<sweep>/<job number>/`` folder, reads the ``job.json`` it left there
and

* **skips** when it finished (``state: finished``, written last, after the test
  report, with the same overrides): its checkpoints and test figures stay as
  they are and its ``metrics.json`` is returned;
* **resumes** from ``checkpoints/last.ckpt`` otherwise (``resume: null`` means
  ``auto`` in a multirun). A job that finished training but not its test resumes
  at its last step, so ``fit`` has nothing left to do and the test runs;
* **starts** afresh when there is no ``last.ckpt`` yet.

``job.json`` holds ``{"state": started|failed|interrupted|finished, "overrides": [...],
"global_step": n}``; the overrides are the job's command-line overrides
(``hydra.overrides.task``) less :data:`IGNORED_KEYS`. In a multirun, a folder
whose ``job.json`` names other overrides belongs to another job (the sweep
changed, e.g. a new experiment file now matches ``glob(...)``): that is a
ValueError rather than a resume of the wrong model. A single run with
``resume=auto`` and changed overrides (say a larger ``trainer.max_steps``)
resumes, as it always has.
"""

from __future__ import annotations

import json
import logging
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from .files import atomic_write_text

log = logging.getLogger("cariface")

JOB_FILE = "job.json"
STATES = ("started", "failed", "interrupted", "finished")
IGNORED_KEYS = ("resume", "launcher")
"""Override keys that do not change what a job computes (a rerun may add ``resume=auto`` or move to SLURM)."""

_OFF = (False, "false", "null", "none", "")
_ON = (True, "auto", "true")


@dataclass(frozen=True)
class JobPlan:
    """What a (re)started job does.

    Attributes:
        skip: the job finished already; leave its folder as it is.
        resume: ``"auto"`` (resume from ``last.ckpt`` when there is one) or None (start afresh).
        reason: one line for the log ("" for a plain fresh start).
    """

    skip: bool
    resume: str | None
    reason: str


def job_identity(overrides: list[str] | tuple[str, ...] | None) -> list[str]:
    """The overrides that define a job: sorted, without :data:`IGNORED_KEYS` (``+key`` and ``key`` alike)."""
    out = []
    for o in overrides or ():
        key = str(o).partition("=")[0].lstrip("~+")
        if key.split("@")[0] not in IGNORED_KEYS:
            out.append(str(o))
    return sorted(out)


def current_job() -> tuple[list[str], bool]:
    """(the job's command-line overrides, whether it is a multirun job) from Hydra's runtime config.

    Outside a Hydra run (``HydraConfig`` unset): no overrides, not a multirun.
    """
    from hydra.core.hydra_config import HydraConfig
    from hydra.types import RunMode

    if not HydraConfig.initialized():
        return [], False
    hc = HydraConfig.get()
    overrides = [str(o) for o in (hc.overrides.task or [])]
    return overrides, hc.mode == RunMode.MULTIRUN


def read_job_record(run_dir: str | os.PathLike) -> dict[str, Any] | None:
    """The run folder's ``job.json``, or None when it has none.

    Raises:
        ValueError: the file is not a JSON object with a known ``state`` and an ``overrides`` list.
    """
    path = Path(run_dir) / JOB_FILE
    if not path.is_file():
        return None
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except json.JSONDecodeError as exc:
        raise ValueError(f"{path} is not valid JSON ({exc}); delete it to run the job again") from exc
    if not isinstance(data, dict) or data.get("state") not in STATES or not isinstance(data.get("overrides"), list):
        raise ValueError(f"{path} must hold {{'state': one of {STATES}, 'overrides': [...]}}, got {data!r}")
    return data


def write_job_record(run_dir: str | os.PathLike, state: str, overrides: list[str], **extra: Any) -> Path:
    """Write ``job.json`` atomically (a reader sees the old record or the new one).

    Args:
        run_dir: the job's folder.
        state: one of :data:`STATES`.
        overrides: the job's command-line overrides (stored as :func:`job_identity`).
        extra: further JSON values (``global_step``, ``error``).
    """
    if state not in STATES:
        raise ValueError(f"job state must be one of {STATES}, got {state!r}")
    record = {"state": state, "overrides": job_identity(overrides), **extra}
    return atomic_write_text(Path(run_dir) / JOB_FILE, json.dumps(record, indent=2, sort_keys=True) + "\n")


def plan_job(run_dir: str | os.PathLike, overrides: list[str], resume: Any, multirun: bool) -> JobPlan:
    """Decide what a job started in ``run_dir`` does (see the module docstring).

    Args:
        run_dir: the job's folder (it may hold a previous attempt).
        overrides: this attempt's command-line overrides.
        resume: the config's ``resume``: null (``auto`` in a multirun, off in a single run),
            ``auto`` / true, or false (always start afresh, never skip).
        multirun: whether the job is one of a multirun's (its folder was chosen by job number).
    Raises:
        ValueError: an unknown ``resume``; in a multirun, a folder left by a job with other overrides.
    """
    if resume is None or (isinstance(resume, str) and resume.lower() in ("null", "none", "")):
        resume = "auto" if multirun else None
    elif isinstance(resume, str):
        resume = resume.lower()
    if resume in _OFF or resume is None:
        return JobPlan(False, None, "")
    if resume not in _ON:
        raise ValueError(f"resume must be 'auto', true, false or null, got {resume!r}")

    run_dir = Path(run_dir)
    record = read_job_record(run_dir)
    last = run_dir / "checkpoints" / "last.ckpt"
    if record is not None and record["overrides"] != job_identity(overrides):
        if multirun:
            raise ValueError(
                f"{run_dir} holds the job {record['overrides']}, but this job of the sweep is "
                f"{job_identity(overrides)}: the sweep's jobs changed (another command, or a new file matched "
                f"glob(...)). Continue it with its original command, or start a new hydra.sweep.dir")
        return JobPlan(False, "auto", f"overrides changed since {run_dir / JOB_FILE}: resuming from {last} "
                                      "if it exists, then testing again")
    if record is not None and record["state"] == "finished":
        return JobPlan(True, None, f"{run_dir} finished already (job.json): left as it is")
    if last.is_file():
        state = record["state"] if record else "no job.json"
        return JobPlan(False, "auto", f"{run_dir} was stopped ({state}): resuming from {last}")
    return JobPlan(False, "auto", "")  # nothing to resume: a fresh start (resume_checkpoint says so)



def _rank_zero() -> bool:
    # Lightning sets the rank from RANK / LOCAL_RANK / SLURM_PROCID: under DDP every rank runs the
    # job, one of them keeps its record
    from lightning.fabric.utilities.rank_zero import rank_zero_only

    return getattr(rank_zero_only, "rank", 0) == 0


class JobRecorder:
    """Keeps ``job.json`` up to date around a job's work (rank 0 only).

    ``with JobRecorder(run_dir, overrides) as job: ...; job.finish(global_step=n)``: ``started`` on
    entry, ``failed`` (an exception) or ``interrupted`` (SIGTERM, Ctrl-C, exit) when the block
    raises, ``finished`` when :meth:`finish` is called, last of all. A SIGKILL leaves ``started``
    (with its ``last.ckpt``), which a rerun resumes like the others.
    """

    def __init__(self, run_dir: str | os.PathLike, overrides: list[str]):
        self.run_dir = Path(run_dir)
        self.overrides = list(overrides)
        self.enabled = _rank_zero()

    def _write(self, state: str, **extra: Any) -> None:
        if self.enabled:
            write_job_record(self.run_dir, state, self.overrides, **extra)

    def __enter__(self) -> JobRecorder:
        self._write("started")
        return self

    def finish(self, **extra: Any) -> None:
        """Mark the job finished: a rerun of its command skips it."""
        self._write("finished", **extra)

    def __exit__(self, exc_type, exc, tb) -> bool:
        if exc_type is not None:
            state = "failed" if issubclass(exc_type, Exception) else "interrupted"
            try:
                self._write(state, error=f"{exc_type.__name__}: {exc}"[:500])
            except OSError as err:  # the job's own error matters more than its record
                log.warning("could not record the job state in %s: %s", self.run_dir / JOB_FILE, err)
        return False
