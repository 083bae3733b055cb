"""DR encode/decode: identities, exact recovery of linear maps, non-rigid round trips, gradients."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from cariface.geometry import DeformationModel, Template

from . import deform_cases as cases


def _centred(v):
    return v - v.mean(0)


@pytest.fixture(scope="module")
def cap_dm(cap_template):
    return DeformationModel(cap_template)


def test_template_encodes_to_identity_and_decodes_to_itself(cap_template, cap_dm):
    v = torch.tensor(cap_template.vertices)
    dr = cap_dm.encode(v)
    assert dr.shape == (1, cap_template.num_vertices, 9)
    assert torch.allclose(dr, cap_dm.identity_dr(1, torch.float64), atol=1e-8, rtol=0)
    out = cap_dm.decode(dr)[0].numpy()
    assert np.abs(out - _centred(cap_template.vertices)).max() < 1e-8


def test_global_rotation_with_anisotropic_scaling_is_recovered(cap_template, cap_dm):
    R = Rotation.from_rotvec([0.4, -1.1, 0.7]).as_matrix()
    A = R @ np.diag([1.7, 0.6, 1.2])
    target = cap_template.vertices @ A.T + np.array([3.0, -2.0, 0.5])
    out = cap_dm.decode(cap_dm.encode(torch.tensor(target)))[0].numpy()
    expect = _centred(target)
    assert np.linalg.norm(out - expect) / np.linalg.norm(expect) < 1e-6


def _check_round_trip(dm: DeformationModel, target: np.ndarray):
    dr = dm.encode(torch.tensor(target))
    T = dm.fit_transforms(torch.tensor(target))
    assert (torch.linalg.det(T) > 0).all(), "a vertex fit has det T <= 0"
    out = dm.decode(dr)[0].numpy()
    expect = _centred(target)
    diag = np.linalg.norm(expect.max(0) - expect.min(0))
    err = np.linalg.norm(out - expect, axis=1)
    return np.sqrt((err**2).mean()) / diag, err.max() / diag


def _deformations(tpl: Template, nose: int):
    v = tpl.vertices
    return {
        "nose x2": cases.nose_scaled(v, nose, 2.0),
        "jaw x1.5": cases.jaw_widened(v, 1.5),
        "cheek 40deg": cases.cheek_rotated(v, 40.0),
        "bumps": cases.random_bumps(v, seed=3),
        "all": cases.random_bumps(cases.cheek_rotated(cases.jaw_widened(cases.nose_scaled(v, nose, 2.0))), seed=4),
    }


@pytest.mark.parametrize("name", ["nose x2", "jaw x1.5", "cheek 40deg", "bumps", "all"])
def test_nonrigid_round_trip_on_cap(cap_template, cap_dm, name):
    nose = int(np.argmax(cap_template.vertices[:, 2]))
    rms, mx = _check_round_trip(cap_dm, _deformations(cap_template, nose)[name])
    assert rms <= 1e-3 and mx <= 5e-3, (rms, mx)


@pytest.mark.parametrize("which", ["bfm", "reference"])
@pytest.mark.parametrize("name", ["nose x2", "jaw x1.5", "cheek 40deg", "bumps", "all"])
def test_nonrigid_round_trip_on_face_templates(request, which, name):
    tpl = request.getfixturevalue(f"{which}_template")
    dm = _cached_dm(which, tpl)
    nose = 2890 if which == "reference" else int(tpl.landmarks[30])
    rms, mx = _check_round_trip(dm, _deformations(tpl, nose)[name])
    assert rms <= 1e-3 and mx <= 5e-3, (rms, mx)


@pytest.mark.parametrize("which", ["bfm", "reference"])
def test_face_templates_encode_to_identity_and_recover_linear_maps(request, which):
    tpl = request.getfixturevalue(f"{which}_template")
    dm = _cached_dm(which, tpl)
    v = torch.tensor(tpl.vertices)
    assert torch.allclose(dm.encode(v), dm.identity_dr(1, torch.float64), atol=1e-8, rtol=0)
    assert np.abs(dm.decode(dm.encode(v))[0].numpy() - _centred(tpl.vertices)).max() < 1e-8
    A = Rotation.from_rotvec([-0.3, 0.9, 0.2]).as_matrix() @ np.diag([1.4, 0.7, 1.1])
    target = tpl.vertices @ A.T
    out = dm.decode(dm.encode(torch.tensor(target)))[0].numpy()
    assert np.linalg.norm(out - _centred(target)) / np.linalg.norm(_centred(target)) < 1e-6


_DM_CACHE: dict = {}


def _cached_dm(key, tpl):
    if key not in _DM_CACHE:
        _DM_CACHE[key] = DeformationModel(tpl)
    return _DM_CACHE[key]


def test_axis_angles_stay_consistent_past_pi(cap_template, cap_dm):
    import roma

    target = cases.twisted(cap_template.vertices, 200.0)
    src, dst = cap_dm.edges.undirected.T

    def worst_ratio(r):
        R = roma.rotvec_to_rotmat(r)
        geo = roma.rotmat_geodesic_distance(R[src], R[dst])
        # |dr| / geodesic is at most theta / (2 sin(theta/2)) (about 2.2 at theta = 4)
        # for a continuous field; a 2 pi branch jump makes it huge.
        return ((r[src] - r[dst]).norm(dim=-1) / (geo + 1e-2)).max().item()

    T = cap_dm.fit_transforms(torch.tensor(target))
    r = cap_dm.transform_to_dr(T)[0, :, :3]
    principal = cap_dm.transform_to_dr(T, consistent=False)[0, :, :3]
    assert r.norm(dim=-1).max() > np.pi  # the field really goes past pi
    assert worst_ratio(principal) > 10  # the principal log does jump ...
    assert worst_ratio(r) < 2.5  # ... the consistent one does not
    out = cap_dm.decode(cap_dm.transform_to_dr(T))[0].numpy()
    expect = _centred(target)
    assert np.abs(out - expect).max() / np.linalg.norm(expect.max(0) - expect.min(0)) < 5e-3


@pytest.mark.parametrize("angle", [0.0, 1e-7, 1e-3, np.pi - 1e-4, np.pi])
def test_rotations_at_special_angles_have_finite_values_and_gradients(cap_dm, angle):
    axis = torch.tensor([0.3, -0.5, 0.8], dtype=torch.float64)
    dr = cap_dm.identity_dr(2, torch.float64)
    dr[..., :3] = angle * axis / axis.norm()
    dr.requires_grad_(True)
    out = cap_dm.decode(dr)
    out.square().sum().backward()
    assert torch.isfinite(out).all() and torch.isfinite(dr.grad).all()
    # and the log side: encoding a mesh rotated by that angle is finite too
    R = torch.linalg.matrix_exp(torch.tensor([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]]) * angle / axis.norm())
    v = torch.tensor(cap_dm.template_vertices) @ R.T
    enc = cap_dm.encode(v)
    assert torch.isfinite(enc).all()
    assert abs(enc[0, :, :3].norm(dim=-1).mean().item() - angle) < 1e-5


def test_solve_gradcheck_on_small_mesh():
    from tests.conftest import cap_mesh

    v, f = cap_mesh(n=5)
    dm = DeformationModel(Template(v, f))
    T = (torch.eye(3, dtype=torch.float64) + 0.1 * torch.randn(2, len(v), 3, 3, dtype=torch.float64)).requires_grad_(True)
    assert torch.autograd.gradcheck(dm.solve, (T,), eps=1e-6, atol=1e-6)


def test_decode_gradients_reach_dr_and_float32_matches(cap_dm):
    torch.manual_seed(0)
    dr = cap_dm.identity_dr(3, torch.float32)
    dr = (dr + 0.05 * torch.randn_like(dr)).requires_grad_(True)
    out = cap_dm.decode(dr)
    assert out.dtype == torch.float32
    (out**2).sum().backward()
    assert dr.grad is not None and dr.grad.abs().sum() > 0
    ref = cap_dm.decode(dr.detach().double())
    assert torch.allclose(out.double(), ref, atol=1e-4)  # float32 factor: ~2e-5 at RMS radius 0.5


def test_combine_matches_eq4(cap_template, cap_dm):
    torch.manual_seed(2)
    v = torch.tensor(cap_template.vertices)
    basis_meshes = torch.stack([v @ torch.tensor(Rotation.from_rotvec(rv).as_matrix()).T * s for rv, s in
                                [([0, 0.3, 0], 1.2), ([0.2, 0, 0], 0.8), ([0, 0, -0.4], 1.0)]])
    basis = cap_dm.encode(basis_meshes)
    one_hot = torch.eye(3, dtype=torch.float64)
    T = cap_dm.combine(one_hot, one_hot, basis)  # weight 1 on one mesh reproduces it
    assert torch.allclose(T, cap_dm.dr_to_transform(basis), atol=1e-10)
    zero = torch.zeros(1, 3, dtype=torch.float64)
    assert torch.allclose(cap_dm.combine(zero, zero, basis), torch.eye(3, dtype=torch.float64).expand(1, v.shape[0], 3, 3))


@pytest.mark.parametrize(
    "bad, msg",
    [
        (torch.zeros(1, 7, 3), "shape"),
        (torch.zeros(1, 10, 2), "shape"),
        (torch.full((1, 576, 3), float("nan")), "NaN"),
    ],
)
def test_bad_vertices_raise(cap_dm, bad, msg):
    if bad.shape[1] == 576:
        bad = torch.full((1, cap_dm.num_vertices, 3), float("nan"))
    with pytest.raises(ValueError, match=msg):
        cap_dm.encode(bad)


def test_bad_backend_and_dr_shape_raise(cap_template, cap_dm):
    with pytest.raises(ValueError, match="backend"):
        DeformationModel(cap_template, backend="magic")
    with pytest.raises(ValueError, match="dr must have shape"):
        cap_dm.decode(torch.zeros(2, cap_dm.num_vertices, 8))


@pytest.mark.parametrize("batch", [1, 3])
@pytest.mark.parametrize("dtype,atol", [(torch.float32, 2e-5), (torch.float64, 1e-12)])
def test_decode_without_autograd_matches_the_differentiable_path(cap_dm, batch, dtype, atol):
    """decode() without autograd goes from the DR's components straight to the solve's columns."""
    g = torch.Generator().manual_seed(batch)
    dr = cap_dm.identity_dr(batch, torch.float64) + 0.3 * torch.randn(batch, cap_dm.num_vertices, 9, generator=g,
                                                                         dtype=torch.float64)
    dr = dr.to(dtype)
    with torch.no_grad():
        fast, T_fast = cap_dm.decode(dr), cap_dm.dr_to_transform(dr)
    leaf = dr.clone().requires_grad_(True)
    slow, T_slow = cap_dm.decode(leaf), cap_dm.dr_to_transform(leaf)
    assert fast.dtype == dtype and fast.shape == (batch, cap_dm.num_vertices, 3)
    torch.testing.assert_close(T_fast, T_slow.detach(), atol=atol, rtol=0)
    torch.testing.assert_close(fast, slow.detach(), atol=atol, rtol=0)
    torch.testing.assert_close(fast.mean(1), torch.zeros(batch, 3, dtype=dtype), atol=10 * atol, rtol=0)  # centred


def test_solve_of_transform_rows_checks_its_layout(cap_dm):
    from cariface.geometry.solve import transform_solve_rows

    N, _ = cap_dm._rhs_matrix(torch.device("cpu"), torch.float64)
    with pytest.raises(ValueError, match=r"\(3, 3, B, "):
        transform_solve_rows(torch.zeros(3, 3, 1, cap_dm.num_vertices + 1, dtype=torch.float64), N, cap_dm.solver())


def test_rhs_parts_and_solve_rows_factor_the_solve(cap_dm):
    """b_i = 1/2 f_i (T_i d_i + (sum_j c_ij T_j) q_i - sum_j c_ij T_j q_j) and C b give solve(T) at chosen vertices."""
    g = torch.Generator().manual_seed(5)
    dr = cap_dm.identity_dr(2, torch.float64) + 0.2 * torch.randn(2, cap_dm.num_vertices, 9, generator=g,
                                                                     dtype=torch.float64)
    T = cap_dm.dr_to_transform(dr).numpy()
    q, d, A, f = cap_dm.rhs_parts()
    assert q.shape == d.shape == (cap_dm.num_vertices, 3) and A.shape == (cap_dm.num_vertices,) * 2
    assert set(np.unique(f)) == {0.0, 1.0} and (f == 0).sum() >= 1  # one pinned vertex per component
    AT = np.einsum("ij,bjac->biac", A.toarray(), T)
    AP = A.toarray() @ np.einsum("bjac,jc->bja", T, q)  # (V, V) @ (B, V, 3) broadcasts over the batch
    b = 0.5 * f[None, :, None] * (np.einsum("bjac,jc->bja", T, d) + np.einsum("biac,ic->bia", AT, q) - AP)
    ids = [0, 5, cap_dm.num_vertices - 1]
    C = cap_dm.solve_rows(ids)
    assert C.shape == (3, cap_dm.num_vertices)
    np.testing.assert_allclose(np.einsum("kj,bja->bka", C, b), cap_dm.solve(torch.as_tensor(T))[:, ids].numpy(),
                               atol=1e-10, rtol=0)
    with pytest.raises(ValueError, match="vertex ids"):
        cap_dm.solve_rows([-1])
