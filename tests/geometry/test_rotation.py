"""cariface.geometry.rotation: exp/log against Rodrigues by hand, the left Jacobian by finite differences,
polar, branch consistency."""

import math

import numpy as np
import pytest
import roma
import torch

from cariface.geometry.rotation import (bfs_levels, exp_so3, left_jacobian, left_jacobian_matrix, log_so3,
                                       make_consistent, polar, skew)


def _rodrigues(r: np.ndarray) -> np.ndarray:
    """R = I + sin(t) K + (1 - cos(t)) K^2 for one axis-angle, written out by hand."""
    t = np.linalg.norm(r)
    if t == 0:
        return np.eye(3)
    k = r / t
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + math.sin(t) * K + (1 - math.cos(t)) * K @ K


def test_exp_matches_rodrigues_and_quarter_turn_about_z():
    rng = np.random.default_rng(0)
    r = rng.normal(size=(20, 3)) * 1.5
    R = exp_so3(torch.as_tensor(r)).numpy()
    for a, b in zip(R, r):
        np.testing.assert_allclose(a, _rodrigues(b), atol=1e-12)
    quarter = exp_so3(torch.tensor([0.0, 0.0, math.pi / 2], dtype=torch.float64)).numpy()
    np.testing.assert_allclose(quarter @ [1.0, 0, 0], [0.0, 1.0, 0], atol=1e-12)  # x -> y, counter-clockwise


def test_log_inverts_exp_below_pi_and_wraps_above():
    rng = np.random.default_rng(1)
    axis = rng.normal(size=(50, 3))
    axis /= np.linalg.norm(axis, axis=1, keepdims=True)
    angle = rng.uniform(0, math.pi - 1e-3, size=(50, 1))
    r = torch.as_tensor(axis * angle)
    torch.testing.assert_close(log_so3(exp_so3(r)), r, atol=1e-9, rtol=0)
    # an angle of 3 pi / 2 about z is the principal -pi / 2 about z
    back = log_so3(exp_so3(torch.tensor([0.0, 0.0, 1.5 * math.pi], dtype=torch.float64)))
    torch.testing.assert_close(back, torch.tensor([0.0, 0.0, -0.5 * math.pi], dtype=torch.float64))


def test_polar_recovers_a_known_rotation_and_stretch():
    rng = np.random.default_rng(2)
    R0 = exp_so3(torch.as_tensor(rng.normal(size=(8, 3)))).numpy()
    Q = exp_so3(torch.as_tensor(rng.normal(size=(8, 3)))).numpy()
    S0 = Q @ np.einsum("bi,ij->bij", rng.uniform(0.5, 2.0, size=(8, 3)), np.eye(3)) @ Q.transpose(0, 2, 1)
    R, S = polar(torch.as_tensor(R0 @ S0))
    np.testing.assert_allclose(R.numpy(), R0, atol=1e-9)
    np.testing.assert_allclose(S.numpy(), S0, atol=1e-9)
    np.testing.assert_allclose(np.linalg.det(R.numpy()), 1.0, atol=1e-12)


def test_make_consistent_removes_2pi_jumps_along_a_chain():
    # a chain 0-1-2-3 whose rotation about z grows past pi: principal logs jump by 2 pi
    angles = np.array([2.8, 3.0, 3.3, 3.6])
    R = exp_so3(torch.as_tensor(np.stack([np.zeros(4), np.zeros(4), angles], 1)))
    r = log_so3(R)[None]
    assert float(r[0, 2, 2]) < 0  # the principal log wrapped
    parent = torch.tensor([-1, 0, 1, 2])
    levels = [torch.as_tensor(lv) for lv in bfs_levels(np.arange(4), parent.numpy())]
    assert [lv.tolist() for lv in levels] == [[1], [2], [3]]
    out = make_consistent(r, parent, levels)
    np.testing.assert_allclose(out[0, :, 2].numpy(), angles, atol=1e-9)
    torch.testing.assert_close(exp_so3(out[0]), R)  # the same rotations


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_exp_keeps_dtype_and_is_finite_at_zero(dtype):
    r = torch.zeros(2, 3, dtype=dtype, requires_grad=True)
    R = exp_so3(r)
    assert R.dtype == dtype
    R.sum().backward()
    assert torch.isfinite(r.grad).all()
    torch.testing.assert_close(R.detach(), torch.eye(3, dtype=dtype).expand(2, 3, 3))


@pytest.mark.parametrize("dtype,atol", [(torch.float32, 5e-6), (torch.float64, 1e-12)])
def test_closed_form_without_autograd_matches_rodrigues_at_every_angle(dtype, atol):
    """No gradient wanted: exp_so3 takes its own closed form (rodrigues_rows); with one, roma's."""
    rng = np.random.default_rng(3)
    axis = rng.normal(size=(11, 3))
    axis /= np.linalg.norm(axis, axis=1, keepdims=True)
    angle = np.array([0.0, 1e-30, 1e-9, 1e-4, 1e-2, 0.5, 2.0, math.pi - 1e-6, math.pi, 5.0, 20.0])[:, None]
    r = axis * angle
    R = exp_so3(torch.as_tensor(r, dtype=dtype))
    assert R.dtype == dtype and not R.requires_grad
    for got, want in zip(R.double().numpy(), r):
        np.testing.assert_allclose(got, _rodrigues(want), atol=atol, rtol=0)
    assert torch.equal(R[0], torch.eye(3, dtype=dtype))  # exactly the identity at 0
    rg = torch.as_tensor(r, dtype=dtype).requires_grad_(True)
    import roma

    assert torch.equal(exp_so3(rg), roma.rotvec_to_rotmat(rg))  # the differentiable path is roma's


def test_skew_is_the_cross_product():
    a, b = torch.randn(2, 5, 3, dtype=torch.float64, generator=torch.Generator().manual_seed(3))
    torch.testing.assert_close((skew(a) @ b[..., None])[..., 0], torch.linalg.cross(a, b), rtol=0, atol=1e-12)


@pytest.mark.parametrize("scale", [1e-5, 0.3, 2.5])
def test_left_jacobian_is_the_derivative_of_exp(scale):
    gen = torch.Generator().manual_seed(1)
    phi = scale * torch.randn(6, 3, dtype=torch.float64, generator=gen)
    v = torch.randn(6, 3, dtype=torch.float64, generator=gen)
    a, b = left_jacobian(phi)
    k = skew(phi)
    jl = left_jacobian_matrix(phi)
    by_products = torch.eye(3, dtype=torch.float64) + a[:, None, None] * k + b[:, None, None] * (k @ k)
    torch.testing.assert_close(jl, by_products, rtol=0, atol=1e-14)
    t = 1e-6
    rp = roma.rotvec_to_rotmat(phi + t * v)
    rm = roma.rotvec_to_rotmat(phi - t * v)
    numeric = (rp - rm) / (2 * t) @ roma.rotvec_to_rotmat(phi).transpose(-1, -2)
    torch.testing.assert_close(numeric, skew((jl @ v[..., None])[..., 0]), rtol=0, atol=1e-8)
    # the right Jacobian: exp(phi + t v) = exp(phi) exp(t [J_r v]x) + O(t^2), J_r = J_left(-phi)
    right = roma.rotvec_to_rotmat(phi).transpose(-1, -2) @ (rp - rm) / (2 * t)
    torch.testing.assert_close(right, skew((left_jacobian_matrix(-phi) @ v[..., None])[..., 0]), rtol=0, atol=1e-8)
