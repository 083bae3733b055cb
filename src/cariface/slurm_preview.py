"""``python -m cariface.slurm_preview``: what a SLURM multirun would submit, without a cluster.

    python -m cariface.slurm_preview '+experiment=glob(ablation_*)' trainer=gpu hydra.launcher.partition=gpu

runs the real multirun (``python -m cariface.train -m launcher=slurm ...``): Hydra
expands the sweep, the submitit launcher pickles one job per point and renders the
sbatch array script from ``conf/launcher/slurm.yaml`` (+ overrides); only the last
step, ``sbatch``, is a stand-in placed first on PATH that submits nothing (as is
``srun``, which submitit looks for). Prints the
rendered script and each job's overrides; the files stay in ``--out`` (default: a
temporary folder). On the cluster, the same command line with ``python -m
cariface.train -m launcher=slurm`` submits for real (docs/training.md).

Not a Hydra app itself: its arguments are ``python -m cariface.train -m`` overrides, handed
over as they are to that multirun (which composes them); only ``--out`` is its own.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
from dataclasses import dataclass
from pathlib import Path

# Stand in for sbatch and srun (submitit checks that srun exists before it renders):
# they say what they were given and refuse, so that nothing runs or waits on a job.
_STAND_IN = """#!/bin/sh
echo "cariface.slurm_preview: not submitted: $1" >&2
exit 3
"""


@dataclass
class Submission:
    """A rendered SLURM array submission.

    Attributes:
        script: the sbatch script text (``#SBATCH`` resources, the ``srun`` command).
        jobs: each array job's Hydra overrides, in job-number order.
        folder: the submitit folder holding the script and the pickled jobs.
    """

    script: str
    jobs: list[list[str]]
    folder: Path


def render(overrides: list[str], out: str | os.PathLike, timeout: float = 600.0) -> Submission:
    """Run the multirun ``overrides`` with ``launcher=slurm`` up to (not through) ``sbatch``.

    Args:
        overrides: ``python -m cariface.train -m`` arguments (sweeps, experiment, resources).
        out: folder for the sweep (``hydra.sweep.dir``) and the stand-in ``sbatch``.
        timeout: seconds for the multirun process.
    Returns:
        the rendered :class:`Submission`.
    Raises:
        RuntimeError: the multirun stopped before rendering a script (its output is quoted).
    """
    out = Path(out).resolve()
    bin_dir = out / ".stand_in_bin"
    bin_dir.mkdir(parents=True, exist_ok=True)
    for name in ("sbatch", "srun"):
        (bin_dir / name).write_text(_STAND_IN)
        (bin_dir / name).chmod(0o755)
    sweep = out / "sweep"
    cmd = [sys.executable, "-m", "cariface.train", "-m", "launcher=slurm", *overrides, f"hydra.sweep.dir={sweep}"]
    env = {**os.environ, "PATH": f"{bin_dir}{os.pathsep}{os.environ.get('PATH', '')}", "WANDB_MODE": "disabled"}
    res = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=timeout)
    folder = sweep / ".submitit"
    scripts = sorted(folder.glob(".submission_file_*.sh")) if folder.is_dir() else []
    if not scripts or "not submitted" not in res.stderr:
        raise RuntimeError(f"the multirun rendered no submission (exit {res.returncode}):\n{res.stderr[-4000:]}")
    from submitit.core.utils import DelayedSubmission  # optional: the slurm extra (hydra-submitit-launcher)

    jobs = []
    for pkl in sorted(folder.glob("*.pkl")):
        job = DelayedSubmission.load(pkl)
        # the launcher's job call: (overrides, job_dir_key, job_num, job_id, singleton_state)
        jobs.append((int(job.args[2]), list(job.args[0])))
    return Submission(scripts[-1].read_text(), [o for _, o in sorted(jobs)], folder)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", default=None, help="folder to keep the rendered files in (default: a temporary one)")
    p.add_argument("overrides", nargs="*", help="python -m cariface.train -m arguments")
    args = p.parse_args(argv)
    out = args.out or tempfile.mkdtemp(prefix="cariface-slurm-")
    sub = render(args.overrides, out)
    print(f"# {len(sub.jobs)} job(s) as one SLURM array; files in {sub.folder}")
    for num, ov in enumerate(sub.jobs):
        print(f"#   job {num}: {' '.join(ov)}")
    print(sub.script)
    return 0


if __name__ == "__main__":
    sys.exit(main())
