"""Interrupted, crashed and resumed runs: what they leave behind and what they test (real Lightning + Hydra runs)."""

from __future__ import annotations

import csv
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from .conftest import TOY_OVERRIDES, compose_cfg, use_toy_data

REPO = Path(__file__).resolve().parents[2]
NO_LOGGER = [o for o in TOY_OVERRIDES if o != "logger=none"]
BASE = ["trainer.val_check_interval=4", "callbacks.last_checkpoint.every_n_train_steps=2", "seed=0"]


def _cfg(run, extra):
    return use_toy_data(compose_cfg([*NO_LOGGER, *extra], run))


@pytest.fixture(scope="module")
def crashed_and_resumed(tmp_path_factory):
    """An uninterrupted 4-step run, and the same run crashed after step 4's validation and then resumed."""
    from cariface.train import train

    root = tmp_path_factory.mktemp("runs")
    whole, crashed = root / "whole", root / "crashed"
    train(_cfg(whole, [*BASE, "logger=none", "trainer.max_steps=4"]))
    crash = ["+callbacks.crash._target_=tests.train.helpers.CrashAtStep", "+callbacks.crash.step=4"]
    with pytest.raises(RuntimeError, match="simulated crash"):
        train(_cfg(crashed, [*BASE, "logger=csv", "trainer.max_steps=6", *crash]))
    first_csv = (crashed / "csv" / "metrics.csv").read_text()
    train(_cfg(crashed, [*BASE, "logger=csv", "trainer.max_steps=4", "resume=auto"]))
    return whole, crashed, first_csv


def test_resumed_run_tests_the_checkpoint_an_uninterrupted_run_would(crashed_and_resumed):
    whole, crashed, _ = crashed_and_resumed
    a = json.loads((whole / "metrics.json").read_text())
    b = json.loads((crashed / "metrics.json").read_text())
    assert a["ckpt_path"] and Path(a["ckpt_path"]).name == "best-step000004.ckpt"
    assert b["ckpt_path"] == str(crashed / "checkpoints" / "best-step000004.ckpt")
    assert b["test/nme_iod"] == pytest.approx(a["test/nme_iod"], rel=1e-5)


def test_csv_logger_resume_keeps_the_first_runs_metrics(crashed_and_resumed):
    _, crashed, first_csv = crashed_and_resumed
    rows = list(csv.DictReader(open(crashed / "csv" / "metrics.csv")))
    first_rows = list(csv.DictReader(first_csv.splitlines()))
    assert any(r.get("train/loss") for r in first_rows) and any(r.get("val/nme_iod") for r in first_rows)
    key = lambda r: (r["step"], r.get("train/loss", ""), r.get("val/nme_iod", ""))  # noqa: E731
    assert {key(r) for r in first_rows} <= {key(r) for r in rows}  # every first-run row is still there
    assert any(r.get("test/nme_iod") for r in rows)  # and the resumed run's test rows follow


def test_bad_ckpt_path_is_reported_before_the_data_is_prepared(tmp_path):
    from cariface.train import train

    bad = tmp_path / "half.ckpt"
    bad.write_bytes(b"PK\x03\x04truncated")
    cfg = compose_cfg([*TOY_OVERRIDES, f"ckpt_path={bad}", "data.synthetic.num_samples=3"], tmp_path / "run")
    cache = tmp_path / "cache"
    from omegaconf import open_dict

    with open_dict(cfg):
        cfg.data.cache_root = str(cache)  # the synthetic set would be generated here
    with pytest.raises(ValueError, match="half.ckpt could not be read"):
        train(cfg)
    assert not cache.exists()
    with pytest.raises(FileNotFoundError, match="missing.ckpt"):
        train(compose_cfg([*TOY_OVERRIDES, f"ckpt_path={tmp_path / 'missing.ckpt'}"], tmp_path / "run2"))


def test_sigterm_in_process_raises_exit_143_and_saves_last_ckpt(tmp_path, caplog):
    """The cheap in-process version of the subprocess test below: Lightning's own SIGTERM handler runs."""
    import logging

    from cariface.train import train
    from cariface.utils.checkpoint_io import safe_torch_load

    term = ["+callbacks.term._target_=tests.train.helpers.SigtermAtStep", "+callbacks.term.step=3"]
    cfg = _cfg(tmp_path, [*BASE, "logger=none", "trainer.max_steps=50", "callbacks.last_checkpoint.every_n_train_steps=100",
                          *term])
    with caplog.at_level(logging.INFO, logger="cariface"), pytest.raises(SystemExit) as exit_info:
        train(cfg)
    assert exit_info.value.code == 143
    assert "interrupted by SIGTERM" in caplog.text and "task train ended" not in caplog.text
    assert safe_torch_load(tmp_path / "checkpoints" / "last.ckpt")["global_step"] == 3
    assert not (tmp_path / "metrics.json").exists()


@pytest.mark.slow
def test_sigterm_exits_143_says_so_and_leaves_a_resumable_checkpoint(tmp_path):
    """A SIGTERM'd training subprocess exits with 128 + 15 and its last.ckpt resumes (about 40 s)."""
    from cariface.utils.checkpoint_io import safe_torch_load

    run, beacon = tmp_path / "run", tmp_path / "step.txt"
    toy = ["~data", "++data._target_=cariface.utils.testing.ToyFaceData", "++data.image_size=32",
           "++data.batch_size=2", "++data.num_train=4", "++data.num_val=2", "++data.num_test=2", "model.image_size=32"]
    cmd = [sys.executable, "-m", "cariface.train", *TOY_OVERRIDES, *toy, "trainer.max_steps=100000",
           "trainer.val_check_interval=100000", "callbacks.last_checkpoint.every_n_train_steps=100000",
           "+callbacks.beacon._target_=tests.train.helpers.StepBeacon", f"+callbacks.beacon.path={beacon}",
           f"hydra.run.dir={run}"]
    env = {**os.environ, "WANDB_MODE": "disabled",
           "PYTHONPATH": os.pathsep.join([str(REPO / "src"), str(REPO), os.environ.get("PYTHONPATH", "")])}
    proc = subprocess.Popen(cmd, cwd=tmp_path, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        deadline = time.time() + 300
        while time.time() < deadline and proc.poll() is None and not (beacon.is_file() and int(beacon.read_text() or 0) >= 2):
            time.sleep(0.2)
        assert proc.poll() is None, proc.stdout.read()[-3000:]
        proc.send_signal(signal.SIGTERM)
        out, _ = proc.communicate(timeout=300)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 143, out[-3000:]
    assert "interrupted by SIGTERM" in out and "task train ended" not in out
    last = run / "checkpoints" / "last.ckpt"
    step = safe_torch_load(last)["global_step"]
    assert step >= 2  # only the SIGTERM handler could have saved it (the periodic save is every 100000 steps)
    assert not (run / "metrics.json").exists()  # no test on the interrupted weights

    from cariface.train import train

    cfg = use_toy_data(compose_cfg([*TOY_OVERRIDES, "resume=auto", f"trainer.max_steps={step + 2}",
                                    "trainer.val_check_interval=1", "test=false"], run))
    _, objects = train(cfg)
    assert objects["model"].fit_start_step == step and objects["trainer"].global_step == step + 2
