"""DDP for real on the CPU: two gloo ranks train the smoke experiment, then resume it; and the
DDP-on-CPU command of docs/training.md, run as a new user runs it.

Slow (two processes, each importing the stack, on a fresh cache): a few minutes on 2 cores.
"""

import json
import os
import shutil
import subprocess
import sys

import pytest
import torch

from .conftest import compose_cfg

# 16 samples: 14 train + 2 test; val_fraction 0.65 carves 9 for validation, so that the
# ranks score 5 and 4 of them (batches 2+2+1 and 2+2) and train on 3 samples each
DDP = ["+experiment=smoke", "trainer=ddp", "trainer.accelerator=cpu", "trainer.devices=2", "data.val_fraction=0.65",
       "data.batch_size=2", "data.eval_batch_size=2", "resume=auto", "callbacks.last_checkpoint.every_n_train_steps=1"]


# as docs/training.md shows it (tests/test_docs.py checks that it is still shown there)
DOCUMENTED = "python -m cariface.train +experiment=smoke trainer=ddp trainer.accelerator=cpu"


def _fresh_cache(tmp_path):
    """A cache with only the face model (building it needs the source wheel): the runs make the
    synthetic set and the DR PCA themselves."""
    from cariface.assets import cache_path

    cache = tmp_path / "cache"
    (cache / "face_model").mkdir(parents=True)
    shutil.copy(cache_path(), cache / "face_model" / cache_path().name)
    return cache


def _one_process_validation(cfg_overrides, ckpt, cache, out, monkeypatch):
    """val/* of one process validating ``ckpt``'s weights on the whole validation split, and the split's size."""
    monkeypatch.setenv("CARIFACE_CACHE", str(cache))
    import lightning as L
    from hydra.utils import instantiate

    from cariface.train import build_model

    cfg = compose_cfg(cfg_overrides, out)
    dm = instantiate(cfg.data)
    dm.prepare_data()
    model = build_model(cfg.model, getattr(dm, "template", None))
    model.load_state_dict(ckpt["state_dict"])
    one = L.Trainer(accelerator="cpu", devices=1, logger=False, enable_progress_bar=False,
                    enable_model_summary=False).validate(model, datamodule=dm, verbose=False)[0]
    return one, len(dm.val_set)


def _best_score(run_dir):
    best = next((run_dir / "checkpoints").glob("best-*.ckpt"))
    ckpt = torch.load(best, map_location="cpu", weights_only=True)
    state = next(v for k, v in ckpt["callbacks"].items() if "val/nme_iod" in k)
    return ckpt, float(state["best_model_score"])


@pytest.mark.slow
def test_the_documented_ddp_command_runs_as_shown(tmp_path, needs_face_model, monkeypatch):
    """The smoke experiment's validation split (one sample) is smaller than the two ranks: the
    second rank gets no sample and runs one empty batch, the figure is the sample's."""
    cache = _fresh_cache(tmp_path)
    env = {**os.environ, "CARIFACE_CACHE": str(cache), "CARIFACE_OUTPUT": str(tmp_path / "out"),
           "WANDB_MODE": "disabled", "MPLBACKEND": "Agg"}
    res = subprocess.run([sys.executable, *DOCUMENTED.split()[1:]], cwd=tmp_path, env=env, capture_output=True,
                         text=True, timeout=900)
    assert res.returncode == 0, (res.stdout[-3000:], res.stderr[-5000:])
    (run,) = (tmp_path / "out" / "smoke" / "runs").iterdir()
    logs = _logs(run)
    assert set(logs) == {"train.log", "train_ddp_process_1.log"}  # both ranks ran
    metrics = json.loads((run / "metrics.json").read_text())
    assert metrics["test/num_images"] == 2.0 and metrics["global_step"] == 4.0
    ckpt, ddp_nme = _best_score(run)
    one, n_val = _one_process_validation(["+experiment=smoke"], ckpt, cache, tmp_path / "one", monkeypatch)
    assert n_val == 1  # fewer validation samples than ranks: the case the padding is for
    assert one["val/nme_iod"] == pytest.approx(ddp_nme, rel=1e-5)


def _run(run_dir, cache, extra, tmp_path):
    cmd = [sys.executable, "-m", "cariface.train", *DDP, *extra, f"hydra.run.dir={run_dir}"]
    env = {**os.environ, "CARIFACE_CACHE": str(cache), "WANDB_MODE": "disabled", "MPLBACKEND": "Agg"}
    res = subprocess.run(cmd, cwd=tmp_path, env=env, capture_output=True, text=True, timeout=900)
    assert res.returncode == 0, (res.stdout[-3000:], res.stderr[-5000:])
    return res


def _logs(run_dir):
    return {p.name: p.read_text() for p in sorted(run_dir.glob("*.log"))}


@pytest.mark.slow
def test_ddp_two_cpu_ranks_train_evaluate_once_and_resume(tmp_path, needs_face_model, monkeypatch):
    cache, run = _fresh_cache(tmp_path), tmp_path / "run"

    _run(run, cache, ["trainer.max_steps=4"], tmp_path)
    logs = _logs(run)
    assert set(logs) == {"train.log", "train_ddp_process_1.log"}  # both ranks ran
    text = "".join(logs.values())
    # rank 0 made the data before the other rank started; the DR PCA is built when fitting starts,
    # by whichever rank takes the cache's lock first, and read from the cache by the other
    assert text.count("generating 16 synthetic samples") == 1 and "generating" in logs["train.log"]
    assert text.count("DR PCA with") == 1
    for name in logs:
        assert "decoder initialised from a DR PCA" in logs[name], name
    assert "sync_batchnorm=true needs CUDA" in logs["train_ddp_process_1.log"]
    # the report is written once, by rank 0, over the whole test set (each rank scored one image)
    assert "test report written" in logs["train.log"] and "test report written" not in logs["train_ddp_process_1.log"]
    metrics = json.loads((run / "metrics.json").read_text())
    assert metrics["test/num_images"] == 2.0 and metrics["global_step"] == 4.0
    rows = (run / "test_per_image.csv").read_text().strip().splitlines()
    assert len(rows) == 3 and rows[1].split(",")[0] != rows[2].split(",")[0]

    # the validation figure of the two ranks (stored with the best checkpoint) is the
    # figure of one process validating the same weights on the whole split
    ckpt, ddp_nme = _best_score(run)
    one, n_val = _one_process_validation([o for o in DDP if not o.startswith("trainer")], ckpt, cache,
                                         tmp_path / "one", monkeypatch)
    assert n_val == 9
    assert one["val/nme_iod"] == pytest.approx(ddp_nme, rel=1e-5)

    # a resumed DDP run continues the step count on both ranks
    _run(run, cache, ["trainer.max_steps=6"], tmp_path)
    logs = _logs(run)
    for name in ("train.log", "train_ddp_process_1.log"):
        assert "training resumes at step 4" in logs[name], name
    assert json.loads((run / "metrics.json").read_text())["global_step"] == 6.0
