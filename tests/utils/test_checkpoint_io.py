"""Checkpoint files: atomic under a kill, readable-or-named on resume, never a code path."""

from __future__ import annotations

import logging
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch

from cariface.utils.checkpoint_io import AtomicCheckpointIO, safe_torch_load
from cariface.utils.run import resume_checkpoint

WRITER = """
import sys, torch
from cariface.utils.checkpoint_io import AtomicCheckpointIO
AtomicCheckpointIO().save_checkpoint({"global_step": 2, "w": torch.ones(int(sys.argv[2]))}, sys.argv[1])
"""


def _other_tmpfs() -> str | None:
    """A temp dir on another filesystem than the test's tmp_path when the machine has one (tmpfs /dev/shm)."""
    shm = Path("/dev/shm")
    return str(shm) if shm.is_dir() and os.access(shm, os.W_OK) else None


def test_checkpoint_killed_mid_write_keeps_the_previous_file(tmp_path):
    target = tmp_path / "checkpoints" / "last.ckpt"
    AtomicCheckpointIO().save_checkpoint({"global_step": 1, "w": torch.zeros(3)}, target)
    env = {**os.environ}
    if (tmp := _other_tmpfs()) is not None:
        env["TMPDIR"] = tmp  # a writer that staged in $TMPDIR would move across filesystems (not atomic)
    proc = subprocess.Popen([sys.executable, "-c", WRITER, str(target), str(60_000_000)], env=env)
    try:
        deadline = time.time() + 120
        while time.time() < deadline and proc.poll() is None:
            temps = [p for p in target.parent.iterdir() if p.name != "last.ckpt"]
            if temps and temps[0].stat().st_size > 0:
                break
            time.sleep(0.001)
        assert proc.poll() is None, "the writer finished before it could be killed mid-write"
        proc.kill()  # SIGKILL: no handler, no cleanup
        proc.wait(30)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == -9
    ckpt = safe_torch_load(target)  # the old checkpoint, whole
    assert ckpt["global_step"] == 1 and ckpt["w"].shape == (3,)
    # the unfinished temp file is a dot file beside it, which resume ignores
    assert resume_checkpoint(None, "auto", tmp_path) == str(target)


def _save(path: Path, step: int) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    torch.save({"global_step": step, "state_dict": {}}, path)
    return path


def test_truncated_last_ckpt_falls_back_to_the_newest_readable_one(tmp_path, caplog):
    ck = tmp_path / "checkpoints"
    _save(ck / "best-step000002.ckpt", 2)
    _save(ck / "best-step000004.ckpt", 4)
    (ck / "broken.ckpt").write_bytes(b"PK\x03\x04 not a zip")
    last = _save(ck / "last.ckpt", 6)
    last.write_bytes(last.read_bytes()[:100])  # truncated by a kill
    with caplog.at_level(logging.ERROR, logger="cariface"):
        got = resume_checkpoint(None, "auto", tmp_path)
    assert got == str(ck / "best-step000004.ckpt")
    assert str(last) in caplog.text and "falling back" in caplog.text


def test_unreadable_last_ckpt_without_fallback_names_the_file(tmp_path):
    last = tmp_path / "checkpoints" / "last.ckpt"
    last.parent.mkdir(parents=True)
    last.write_bytes(b"")
    with pytest.raises(ValueError, match=r"last\.ckpt is empty"):
        resume_checkpoint(None, "auto", tmp_path)
    last.write_bytes(b"\x80\x02garbage")
    with pytest.raises(ValueError, match=r"last\.ckpt could not be read"):
        resume_checkpoint(None, "auto", tmp_path)
    with pytest.raises(ValueError, match=r"last\.ckpt"):  # an explicit ckpt_path never falls back
        resume_checkpoint(str(last), None, tmp_path)


class _Payload:
    """Unpickling this creates ``marker`` (what a hostile checkpoint could do with any callable)."""

    def __init__(self, marker: Path):
        self.marker = str(marker)

    def __reduce__(self):
        return (open, (self.marker, "w"))


def crafted_checkpoint(path: Path, marker: Path) -> Path:
    """A checkpoint-shaped file whose hyper-parameters run code when loaded without weights_only."""
    torch.save({"state_dict": {}, "hyper_parameters": {"template": _Payload(marker)}, "global_step": 1}, path)
    return path


@pytest.fixture
def payload(tmp_path, monkeypatch):
    # the environment switch that makes torch's *default* load unsafe again must change nothing
    monkeypatch.setenv("TORCH_FORCE_NO_WEIGHTS_ONLY_LOAD", "1")
    marker = tmp_path / "pwned"
    ckpt = crafted_checkpoint(tmp_path / "evil.ckpt", marker)
    # the payload is live: an unsafe load does run it (so the checks below are meaningful)
    torch.load(ckpt, weights_only=False)
    assert marker.exists()
    marker.unlink()
    return ckpt, marker


def test_payload_does_not_run_in_load_module_or_predictor(payload):
    from cariface.api import Predictor
    from cariface.model.checkpoint import load_checkpoint
    from cariface.model.module_classes import load_module

    ckpt, marker = payload
    for load in (safe_torch_load, load_checkpoint, load_module, Predictor.from_checkpoint,
                 lambda p: AtomicCheckpointIO().load_checkpoint(p, weights_only=False)):
        with pytest.raises(ValueError, match="weights_only=True"):
            load(ckpt)
        assert not marker.exists(), load


def test_payload_does_not_run_on_train_resume_or_evaluate(payload, tmp_path):
    from cariface.evaluate import evaluate
    from cariface.train import train
    from tests.train.conftest import TOY_OVERRIDES, compose_cfg, use_toy_data

    ckpt, marker = payload
    cfg = use_toy_data(compose_cfg([*TOY_OVERRIDES, f"ckpt_path={ckpt}"], tmp_path / "run"))
    with pytest.raises(ValueError, match="weights_only=True"):
        train(cfg)
    assert not marker.exists()
    (tmp_path / "run" / "checkpoints").mkdir(parents=True)
    os.link(ckpt, tmp_path / "run" / "checkpoints" / "last.ckpt")
    cfg = use_toy_data(compose_cfg([*TOY_OVERRIDES, "resume=auto"], tmp_path / "run"))
    with pytest.raises(ValueError, match="weights_only=True"):
        train(cfg)
    assert not marker.exists()
    ecfg = compose_cfg([f"ckpt_path={ckpt}", "trainer.accelerator=cpu"], tmp_path / "eval", config_name="evaluate")
    with pytest.raises(ValueError, match="weights_only=True"):
        evaluate(use_toy_data(ecfg))
    assert not marker.exists()


def test_hparams_targets_are_allow_listed(tmp_path):
    """A checkpoint's optimizer _target_ must name a torch.optim class; no other _target_ is accepted."""
    from cariface.model.module_classes import load_module, module_class
    from cariface.utils.targets import build_optimizer, check_no_targets

    p = [torch.zeros(2, requires_grad=True)]
    opt = build_optimizer({"_target_": "torch.optim.Adam", "_partial_": True, "lr": 0.5, "betas": [0.8, 0.9]}, p)
    assert isinstance(opt, torch.optim.Adam) and opt.defaults["lr"] == 0.5 and opt.defaults["betas"] == (0.8, 0.9)
    marker = tmp_path / "copied"
    for node in ({"_target_": "shutil.copyfile", "_partial_": True, "src": __file__, "dst": str(marker)},
                 {"_target_": "torch.optim.Adam", "lr": {"_target_": "numpy.save", "file": str(marker), "arr": 1}},
                 {"_target_": "torch.optim.Optimizer", "defaults": {}}):
        with pytest.raises(ValueError, match="not allowed|must be a number"):
            build_optimizer(node, p)
    assert not marker.exists()
    with pytest.raises(ValueError, match="unexpected _target_ 'numpy.save' at encoder"):
        check_no_targets({"optimizer": {"_target_": "torch.optim.SGD"}, "encoder": {"_target_": "numpy.save"}})
    with pytest.raises(ValueError, match="not allowed"):
        module_class("builtins.eval")
    assert module_class("cariface.model.module.CariFaceModule").__name__ == "CariFaceModule"

    # a real checkpoint whose optimizer node was edited to a foreign target is refused at load
    from cariface.model.module import CariFaceModule
    from cariface.geometry.template import template_to_tensors as template_to_checkpoint
    from cariface.model.checkpoint import TEMPLATE_KEY
    from cariface.utils.testing import tiny_template

    tpl = tiny_template()
    model = CariFaceModule(template="tiny", image_size=32, encoder={"arch": "resnet18"}, shape_dim=8,
                           decoder_hidden=[8, 8], template_obj=tpl)
    hp = dict(model.hparams)
    hp["optimizer"] = {"_target_": "shutil.copyfile", "_partial_": True, "src": __file__, "dst": str(marker)}
    path = tmp_path / "edited.ckpt"
    torch.save({"state_dict": model.state_dict(), "hyper_parameters": hp,
                TEMPLATE_KEY: template_to_checkpoint(tpl)}, path)
    with pytest.raises(ValueError, match="shutil.copyfile"):
        load_module(path)
    assert not marker.exists()
