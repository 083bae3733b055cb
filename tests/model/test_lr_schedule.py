"""Learning-rate schedules: the factor against hand-computed values, validation, and a real Lightning run."""

import math

import lightning as L
import pytest

from cariface.model.lr_schedule import check_lr_schedule, lr_factor
from cariface.model.module import CariFaceModule
from cariface.utils.testing import ToyFaceData, tiny_template


def test_cosine_factor_hand_values():
    # 11 steps, no warm-up: step 0 -> 1, step 5 (half-way) -> (1 + r) / 2, step 10 (last) -> r
    r = 0.1
    assert lr_factor(0, 11, "cosine", 0, r) == pytest.approx(1.0)
    assert lr_factor(5, 11, "cosine", 0, r) == pytest.approx(0.55)
    assert lr_factor(10, 11, "cosine", 0, r) == pytest.approx(r)
    assert lr_factor(50, 11, "cosine", 0, r) == pytest.approx(r)  # beyond the end: stays at the floor
    t = 2.5 / 10
    assert lr_factor(2.5, 11, "cosine", 0, r) == pytest.approx(r + (1 - r) * 0.5 * (1 + math.cos(math.pi * t)))


def test_warmup_then_cosine_and_constant():
    # warm-up of 3: 1/4, 2/4, 3/4, then the cosine starts at 1
    assert [lr_factor(s, 12, "cosine", 3, 0.0) for s in range(4)] == pytest.approx([0.25, 0.5, 0.75, 1.0])
    assert lr_factor(11, 12, "cosine", 3, 0.0) == pytest.approx(0.0)  # the last step
    assert lr_factor(7, 12, "cosine", 3, 0.0) == pytest.approx(0.5)  # half-way through the 8 decay steps
    assert [lr_factor(s, 10, "constant", 2, 0.0) for s in (0, 1, 2, 9)] == pytest.approx([1 / 3, 2 / 3, 1, 1])


def test_wsd_factor_hand_values():
    # 11 steps (last = 10), decay from 0.6: constant through step 6, then linear to r at step 10
    r = 0.2
    f = [lr_factor(s, 11, "wsd", 0, r, 0.6) for s in range(11)]
    assert f[:7] == pytest.approx([1.0] * 7)
    assert f[7:] == pytest.approx([0.8, 0.6, 0.4, 0.2])
    assert lr_factor(20, 11, "wsd", 0, r, 0.6) == pytest.approx(r)


def test_bad_settings_are_named():
    assert check_lr_schedule(None) == {"kind": "constant", "warmup_steps": 0, "final_ratio": 0.05, "decay_from": 0.8}
    with pytest.raises(ValueError, match="kind must be one of"):
        check_lr_schedule({"kind": "step"})
    with pytest.raises(ValueError, match="unknown model.lr_schedule settings"):
        check_lr_schedule({"gamma": 0.5})
    with pytest.raises(ValueError, match="final_ratio"):
        check_lr_schedule({"final_ratio": 2})
    with pytest.raises(ValueError, match="warmup_steps"):
        check_lr_schedule({"warmup_steps": -1})


def _model(schedule):
    return CariFaceModule(template="tiny", template_obj=tiny_template(), image_size=32, encoder={"arch": "resnet18"},
                          pca_init=False, decoder_hidden=[16, 8], shape_dim=8,
                          optimizer={"_target_": "torch.optim.Adam", "_partial_": True, "lr": 1e-3},
                          lr_schedule=schedule)


@pytest.mark.parametrize("schedule, last", [({"kind": "cosine", "final_ratio": 0.1}, 1e-4),
                                            ({"kind": "wsd", "final_ratio": 0.3, "decay_from": 0.5}, 3e-4),
                                            (None, 1e-3)])
def test_lightning_steps_the_schedule(tmp_path, schedule, last):
    """After 6 real optimiser steps the rate is where the schedule puts the next step (cosine) or unchanged."""
    L.seed_everything(0)
    dm = ToyFaceData(tiny_template(), num_train=4, num_val=2, num_test=2, image_size=32, batch_size=4)
    m = _model(schedule)
    trainer = L.Trainer(max_steps=6, accelerator="cpu", logger=False, enable_progress_bar=False,
                        enable_model_summary=False, enable_checkpointing=False, default_root_dir=tmp_path,
                        limit_val_batches=0)
    trainer.fit(m, datamodule=dm)
    lr = trainer.optimizers[0].param_groups[0]["lr"]
    # the scheduler has stepped 6 times: factor of step 6 of 6 is past the end, the floor
    assert lr == pytest.approx(last, rel=1e-6)
    assert m.hparams.lr_schedule["kind"] == (schedule["kind"] if schedule else "constant")
