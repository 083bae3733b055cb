"""E_ver and E_lan against hand-computed values."""

import pytest
import torch

from cariface.model.losses import landmark_loss, vertex_loss


def test_landmark_loss_sum_and_mean():
    pred = torch.zeros(2, 68, 2)
    gt = torch.zeros(2, 68, 2)
    gt[0, :, 0] = 3.0  # sample 0: every point 3 px off -> 68 * 9
    gt[1, 5] = torch.tensor([3.0, 4.0])  # sample 1: one point 5 px off -> 25
    assert landmark_loss(pred, gt, "sum").item() == pytest.approx((68 * 9 + 25) / 2)
    assert landmark_loss(pred, gt, "mean").item() == pytest.approx((9 + 25 / 68) / 2)


def test_vertex_loss_skips_samples_without_mesh_and_keeps_gradient_finite():
    pred = torch.zeros(3, 4, 3, requires_grad=True)
    gt = torch.zeros(3, 4, 3)
    gt[0, :, 2] = 1.0  # 4 * 1
    gt[1] = float("nan")  # absent mesh placeholder
    gt[2, 0, 0] = 2.0  # 4
    has = torch.tensor([True, False, True])
    loss = vertex_loss(pred, gt, has, "sum")
    assert loss.item() == pytest.approx(4.0)
    loss.backward()
    assert torch.isfinite(pred.grad).all()
    assert (pred.grad[1] == 0).all()


def test_vertex_loss_without_any_mesh_is_zero_and_attached():
    pred = torch.ones(2, 4, 3, requires_grad=True)
    loss = vertex_loss(pred, torch.zeros(2, 4, 3), torch.tensor([False, False]))
    assert loss.item() == 0.0 and loss.requires_grad


def test_losses_reject_bad_input():
    with pytest.raises(ValueError, match="reduction"):
        landmark_loss(torch.zeros(1, 68, 2), torch.zeros(1, 68, 2), "median")
    with pytest.raises(ValueError, match="B,V,3"):
        vertex_loss(torch.zeros(1, 4, 3), torch.zeros(1, 5, 3))
