"""Sweeps that survive interruption: a rerun skips finished jobs and resumes the others (real runs, fake folders)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from cariface.utils.job_state import JOB_FILE, JobRecorder, job_identity, plan_job, read_job_record, write_job_record
from cariface.utils.run import resume_checkpoint

from .conftest import TOY_OVERRIDES, compose_cfg, use_toy_data

REPO = Path(__file__).resolve().parents[2]
JOB = ["+experiment=table2_ours", "seed=1"]


def _last(run: Path, step: int) -> Path:
    last = run / "checkpoints" / "last.ckpt"
    last.parent.mkdir(parents=True, exist_ok=True)
    torch.save({"global_step": step}, last)
    return last


def test_rerun_plan_of_each_kind_of_job_folder(tmp_path):
    # a fresh folder: a multirun job resumes by default (nothing there yet), a single run only when asked
    fresh = tmp_path / "fresh"
    assert plan_job(fresh, JOB, None, multirun=True).resume == "auto"
    assert resume_checkpoint(None, "auto", fresh) is None
    assert plan_job(fresh, JOB, None, multirun=False).resume is None
    assert plan_job(fresh, JOB, "auto", multirun=False).resume == "auto"

    # killed (no record change after "started") and crashed jobs resume from their last.ckpt
    for state in ("started", "failed", "interrupted"):
        run = tmp_path / state
        write_job_record(run, state, JOB)
        last = _last(run, 4)
        plan = plan_job(run, JOB, None, multirun=True)
        assert not plan.skip and plan.resume == "auto" and str(last) in plan.reason
        assert resume_checkpoint(None, plan.resume, run) == str(last)
    # a folder with a checkpoint but no record (made before job.json existed) resumes too
    old = tmp_path / "old"
    _last(old, 2)
    assert plan_job(old, JOB, None, multirun=True).resume == "auto"

    # a finished job is skipped, also when the rerun adds resume=auto, moves to SLURM or reorders
    done = tmp_path / "done"
    write_job_record(done, "finished", JOB, global_step=6)
    _last(done, 6)
    assert plan_job(done, JOB, None, multirun=True).skip
    assert plan_job(done, ["resume=auto", "launcher=slurm", *JOB[::-1]], None, multirun=True).skip
    assert plan_job(done, JOB, "auto", multirun=False).skip
    assert not plan_job(done, JOB, False, multirun=True).skip  # resume=false: train again from scratch
    assert plan_job(done, JOB, False, multirun=True).resume is None

    # other overrides: in a multirun the folder is another job's (the sweep changed) ...
    other = ["+experiment=table2_lpca", "seed=1"]
    with pytest.raises(ValueError, match=r"done holds the job .*table2_ours.*table2_lpca"):
        plan_job(done, other, None, multirun=True)
    # ... while a single run with resume=auto continues (e.g. to a larger trainer.max_steps) and tests again
    longer = plan_job(done, [*JOB, "trainer.max_steps=12"], "auto", multirun=False)
    assert not longer.skip and longer.resume == "auto"

    with pytest.raises(ValueError, match="resume must be"):
        plan_job(fresh, JOB, "sometimes", multirun=True)
    bad = tmp_path / "bad"
    bad.mkdir()
    (bad / JOB_FILE).write_text('{"state": "started"')
    with pytest.raises(ValueError, match=r"bad/job.json is not valid JSON"):
        plan_job(bad, JOB, None, multirun=True)
    (bad / JOB_FILE).write_text('{"state": "done", "overrides": []}')
    with pytest.raises(ValueError, match="must hold"):
        read_job_record(bad)


def test_job_recorder_states(tmp_path):
    with JobRecorder(tmp_path / "ok", JOB) as job:
        assert read_job_record(tmp_path / "ok")["state"] == "started"
        job.finish(global_step=3)
    assert read_job_record(tmp_path / "ok") == {"state": "finished", "overrides": sorted(JOB), "global_step": 3}
    for exc, state in ((RuntimeError("boom"), "failed"), (KeyboardInterrupt(), "interrupted"),
                       (SystemExit(143), "interrupted")):
        with pytest.raises(type(exc)), JobRecorder(tmp_path / state, JOB):
            raise exc
        assert read_job_record(tmp_path / state)["state"] == state
    assert "boom" in read_job_record(tmp_path / "failed")["error"]


def test_sweep_summary_tells_unfinished_jobs_from_failed_ones(tmp_path):
    from cariface.eval.report import summarize_sweep, write_metrics_json

    sweep = tmp_path / "sweep"
    figs = {"test/mean_px": 6.0, "test/nme_ipn": 0.1, "test/nme_iod": 0.07, "test/nme_diag": 0.03}
    for num, state in enumerate(("finished", "started", "failed", None, "finished")):
        job = sweep / str(num)
        (job / ".hydra").mkdir(parents=True)
        (job / ".hydra" / "overrides.yaml").write_text(f"- seed={num}\n")
        if state is not None:
            write_job_record(job, state, [f"seed={num}"])
    write_metrics_json(sweep / "0" / "metrics.json", figs)
    markdown, csv_path = summarize_sweep(sweep)
    rows = [line.split("|")[3].strip() for line in markdown.splitlines()[6:]]
    assert rows == ["ok", "unfinished", "failed", "failed", "untested"]
    assert "5 job(s), 2 failed, 1 unfinished, 1 untested." in markdown


@pytest.mark.slow  # a real training, its crashed test, its rerun and a skipped one: about 20 s of CPU
def test_job_stopped_in_its_test_is_tested_on_rerun_without_training_then_skipped(tmp_path):
    from cariface.train import train
    from cariface.utils.checkpoint_io import safe_torch_load

    run = tmp_path / "run"
    over = [*TOY_OVERRIDES, "trainer.max_steps=3", "trainer.val_check_interval=3", "resume=auto",
            "+callbacks.crash._target_=tests.train.helpers.CrashOnceInTest", f"+callbacks.crash.flag={tmp_path / 'f'}",
            "+callbacks.fit_log._target_=tests.train.helpers.FitStartLog", f"+callbacks.fit_log.path={run / 'fits'}"]
    with pytest.raises(RuntimeError, match="simulated crash in the test"):
        train(use_toy_data(compose_cfg(over, run)))
    assert read_job_record(run)["state"] == "failed" and not (run / "metrics.json").exists()
    assert safe_torch_load(run / "checkpoints" / "last.ckpt")["global_step"] == 3

    metrics, objects = train(use_toy_data(compose_cfg(over, run)))
    assert (run / "fits").read_text().split() == ["0"]  # the rerun's fit had no step left to train
    assert objects["trainer"].global_step == 3
    saved = json.loads((run / "metrics.json").read_text())
    assert saved["global_step"] == 3 and saved["test/nme_iod"] == pytest.approx(metrics["test/nme_iod"])
    assert read_job_record(run) == {"state": "finished", "overrides": job_identity(over), "global_step": 3}

    stamps = {p: p.stat().st_mtime_ns for p in run.rglob("*") if p.is_file()}
    again, objects = train(use_toy_data(compose_cfg(over, run)))
    assert "trainer" not in objects and again["test/nme_iod"] == saved["test/nme_iod"]
    assert {p: p.stat().st_mtime_ns for p in run.rglob("*") if p.is_file()} == stamps


def _files(job: Path) -> dict[str, tuple[bytes, int]]:
    names = ["metrics.json", "test_per_image.csv", "ced.png", "test_grid.png", "bias.png", JOB_FILE]
    paths = [job / n for n in names] + sorted((job / "checkpoints").iterdir())
    return {p.name: (p.read_bytes(), p.stat().st_mtime_ns) for p in paths}


@pytest.mark.slow  # two multirun processes of two toy jobs: about a minute on 2 cores
def test_killed_two_job_multirun_continues_where_it_stopped(tmp_path):
    """SIGKILL in the second job's training; the same command again skips job 0 and resumes job 1 at its last.ckpt."""
    from cariface.utils.checkpoint_io import safe_torch_load

    sweep = tmp_path / "sweep"
    toy = ["~data", "++data._target_=cariface.utils.testing.ToyFaceData", "++data.image_size=32",
           "++data.batch_size=2", "++data.num_train=4", "++data.num_val=2", "++data.num_test=2", "model.image_size=32"]
    # last.ckpt at steps 2, 3 (after validation) and 4; job 1 is killed after step 5
    cmd = [sys.executable, "-m", "cariface.train", "-m", *TOY_OVERRIDES, *toy, "trainer.max_steps=6",
           "trainer.val_check_interval=3", "callbacks.last_checkpoint.every_n_train_steps=2", "seed=0,1",
           "+callbacks.kill._target_=tests.train.helpers.KillOnce", "+callbacks.kill.step=5",
           f"+callbacks.kill.flag={tmp_path / 'killed'}", "+callbacks.kill.job=${hydra:job.num}",
           "+callbacks.kill.at_job=1", "+callbacks.fit_log._target_=tests.train.helpers.FitStartLog",
           "+callbacks.fit_log.path=${paths.output_dir}/fits",
           f"hydra.sweep.dir={sweep}"]
    env = {**os.environ, "WANDB_MODE": "disabled", "MPLBACKEND": "Agg",
           "PYTHONPATH": os.pathsep.join([str(REPO / "src"), str(REPO), os.environ.get("PYTHONPATH", "")])}

    def run():
        return subprocess.run(cmd, cwd=tmp_path, env=env, capture_output=True, text=True, timeout=900)

    first = run()
    assert first.returncode == -9, first.stderr[-3000:]
    assert read_job_record(sweep / "0")["state"] == "finished" and read_job_record(sweep / "1")["state"] == "started"
    assert safe_torch_load(sweep / "1" / "checkpoints" / "last.ckpt")["global_step"] == 4  # lost 1 step of 5
    assert not (sweep / "1" / "metrics.json").exists() and not (sweep / "summary.md").exists()
    job0 = _files(sweep / "0")

    second = run()
    out = second.stdout + second.stderr
    assert second.returncode == 0, out[-3000:]
    assert _files(sweep / "0") == job0  # checkpoints, figures and record: same bytes, same mtimes
    assert (sweep / "0" / "fits").read_text().split() == ["0"]  # job 0 did not train again
    assert (sweep / "1" / "fits").read_text().split() == ["0", "4"]  # job 1 went on from step 4
    assert "finished already" in out and "resuming from" in out
    assert json.loads((sweep / "1" / "metrics.json").read_text())["global_step"] == 6
    assert read_job_record(sweep / "1")["state"] == "finished"
    import csv

    rows = list(csv.DictReader((sweep / "summary.csv").open()))
    assert [(r["job"], r["seed"], r["status"]) for r in rows] == [("0", "0", "ok"), ("1", "1", "ok")]
    assert "2 job(s), 0 failed." in (sweep / "summary.md").read_text()
