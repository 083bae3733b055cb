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


def _scaled_model(lr_scale, schedule=None):
    return CariFaceModule(template="tiny", template_obj=tiny_template(), image_size=32,
                          encoder={"arch": "resnet18", "lr_scale": lr_scale}, pca_init=False, decoder_hidden=[16, 8],
                          shape_dim=8, optimizer={"_target_": "torch.optim.Adam", "_partial_": True, "lr": 1e-3},
                          lr_schedule=schedule)


def test_backbone_lr_scale_groups_and_schedule(tmp_path):
    """encoder.lr_scale: the backbone's group runs at the scaled rate through the schedule, the rest at full rate."""
    L.seed_everything(0)
    dm = ToyFaceData(tiny_template(), num_train=4, num_val=2, num_test=2, image_size=32, batch_size=4)
    m = _scaled_model(0.1, {"kind": "wsd", "final_ratio": 0.3, "decay_from": 0.5})
    conv = m.net.encoder.net.conv1.weight.detach().clone()
    trainer = L.Trainer(max_steps=6, accelerator="cpu", logger=False, enable_progress_bar=False,
                        enable_model_summary=False, enable_checkpointing=False, default_root_dir=tmp_path,
                        limit_val_batches=0)
    trainer.fit(m, datamodule=dm)
    backbone, rest = trainer.optimizers[0].param_groups
    assert backbone["lr"] == pytest.approx(3e-5, rel=1e-6) and rest["lr"] == pytest.approx(3e-4, rel=1e-6)
    ids = {id(p) for p in backbone["params"]}
    assert id(m.net.encoder.net.conv1.weight) in ids and id(m.net.encoder.head.weight) not in ids
    assert not any(id(p) in ids for p in m.net.decoder.parameters())
    assert len(ids) + len(rest["params"]) == len(list(m.parameters()))
    assert not m.net.encoder.net.conv1.weight.detach().equal(conv)  # the backbone still learns


def test_backbone_lr_scale_moves_the_backbone_less():
    """One identical Adam step: the first convolution moves by lr_scale x as much (Adam's step is rate-sized)."""
    import torch

    moves = {}
    for scale in (1.0, 0.25):
        torch.manual_seed(0)
        m = _scaled_model(scale)
        opt = m.configure_optimizers()
        before = m.net.encoder.net.conv1.weight.detach().clone()
        x = torch.randn(2, 3, 32, 32)
        m.net.encoder(x).square().sum().backward()
        opt.step()
        moves[scale] = (m.net.encoder.net.conv1.weight.detach() - before).abs().max().item()
    assert moves[0.25] == pytest.approx(0.25 * moves[1.0], rel=1e-4)


@pytest.mark.parametrize("bad", [0, -1.0, "x", float("nan"), True])
def test_backbone_lr_scale_rejects_bad_values(bad):
    with pytest.raises(ValueError, match="lr_scale"):
        _scaled_model(bad)


def test_decoder_lr_scale_moves_the_basis_less_and_keeps_every_parameter_once():
    """decoder_lr_scale: one identical Adam step moves the decoder's last layer by that factor as much, the
    rest as before; with the backbone scaled too, three groups cover every parameter once."""
    import torch

    def model(**kw):
        return CariFaceModule(template="tiny", template_obj=tiny_template(), image_size=32,
                              encoder={"arch": "resnet18", "lr_scale": kw.pop("lr_scale", 1.0)}, pca_init=False,
                              decoder_hidden=[16, 8], shape_dim=8,
                              optimizer={"_target_": "torch.optim.Adam", "_partial_": True, "lr": 1e-3}, **kw)

    moves = {}
    for scale in (1.0, 0.1):
        torch.manual_seed(0)
        m = model(decoder_lr_scale=scale)
        opt = m.configure_optimizers()
        last, first = m.net.decoder.last.weight, m.net.decoder.body[0].weight
        before = last.detach().clone(), first.detach().clone()
        m.net.decoder(torch.randn(2, 8)).square().sum().backward()
        opt.step()
        moves[scale] = [(w.detach() - b).abs().max().item() for w, b in zip((last, first), before)]
    assert moves[0.1][0] == pytest.approx(0.1 * moves[1.0][0], rel=1e-4)
    assert moves[0.1][1] == pytest.approx(moves[1.0][1], rel=1e-6)
    groups = model(decoder_lr_scale=0.5, lr_scale=0.25).configure_optimizers().param_groups
    assert [g["lr"] for g in groups] == pytest.approx([2.5e-4, 5e-4, 1e-3])
    ids = [id(p) for g in groups for p in g["params"]]
    assert len(ids) == len(set(ids)) == len(list(m.parameters()))
    with pytest.raises(ValueError, match="model.decoder_lr_scale"):
        model(decoder_lr_scale=0)
