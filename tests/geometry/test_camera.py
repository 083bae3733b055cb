"""Weak perspective: projection against hand-computed values, inverses and round trips."""

from __future__ import annotations

import math

import pytest
import torch

from cariface.geometry import camera


def test_frontal_projection_flips_y_once():
    pose = camera.make_pose(torch.tensor([100.0]), torch.zeros(1, 3), torch.tensor([[112.0, 120.0]]))
    pts = torch.tensor([[[0.0, 0.0, 0.3], [0.5, 0.0, 0.0], [0.0, 0.25, -1.0]]])
    uv = camera.project(pts, pose)
    expect = torch.tensor([[[112.0, 120.0], [162.0, 120.0], [112.0, 95.0]]])  # +y template = up in the image
    assert torch.allclose(uv, expect)


def test_yaw_pitch_roll_signs():
    nose = torch.tensor([0.0, 0.0, 1.0])
    R = camera.euler_to_matrix(torch.tensor(0.4), torch.tensor(0.0), torch.tensor(0.0))
    assert (R @ nose)[0] > 0  # yaw+: nose to image right
    R = camera.euler_to_matrix(torch.tensor(0.0), torch.tensor(0.4), torch.tensor(0.0))
    pose = camera.make_pose(torch.tensor([10.0]), R[None], torch.zeros(1, 2))
    assert camera.project(nose[None, None], pose)[0, 0, 1] > 0  # pitch+: nose lower in the image
    R = camera.euler_to_matrix(torch.tensor(0.0), torch.tensor(0.0), torch.tensor(0.4))
    pose = camera.make_pose(torch.tensor([10.0]), R[None], torch.zeros(1, 2))
    x = camera.project(torch.tensor([[[1.0, 0.0, 0.0]]]), pose)[0, 0]
    assert x[1] < 0  # roll+: clockwise in the image (the +x axis tilts up)


@pytest.mark.parametrize("ypr", [(0.3, -0.2, 0.1), (-1.0, 0.4, -0.3), (1.2, -0.6, 0.5)])
def test_euler_round_trip(ypr):
    angles = [torch.tensor(a, dtype=torch.float64) for a in ypr]
    back = camera.matrix_to_euler(camera.euler_to_matrix(*angles))
    for a, b in zip(angles, back):
        assert abs(a.item() - b.item()) < 1e-10


def test_project_unproject_round_trip():
    torch.manual_seed(0)
    B, N = 3, 50
    pts = torch.randn(B, N, 3, dtype=torch.float64)
    pose = camera.make_pose(
        torch.rand(B, dtype=torch.float64) * 100 + 50,
        torch.randn(B, 3, dtype=torch.float64),
        torch.rand(B, 2, dtype=torch.float64) * 224,
    )
    uv = camera.project(pts, pose)
    depth = camera.camera_depth(pts, pose)
    assert torch.allclose(camera.unproject(uv, depth, pose), pts, atol=1e-10)


def test_projection_matches_rotation_and_scale():
    R = camera.euler_to_matrix(torch.tensor(math.radians(30.0)), torch.tensor(0.0), torch.tensor(0.0))
    pose = camera.make_pose(torch.tensor([2.0]), R[None], torch.tensor([[5.0, 7.0]]))
    p = torch.tensor([[[1.0, 0.0, 0.0]]])
    uv = camera.project(p, pose)[0, 0]
    assert torch.allclose(uv, torch.tensor([5.0 + 2.0 * math.cos(math.radians(30.0)), 7.0]), atol=1e-6)


def test_bad_shapes_raise():
    with pytest.raises(ValueError, match="last dimension 6"):
        camera.project(torch.zeros(1, 4, 3), torch.zeros(1, 5))
    with pytest.raises(ValueError, match=r"\(B,N,3\)"):
        camera.project(torch.zeros(4, 3), torch.zeros(1, 6))
