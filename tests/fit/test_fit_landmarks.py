"""Fitting pose + shape to 2D landmarks: exact recovery of known models, poses and coefficients."""

import numpy as np
import pytest
import torch

from cariface.geometry.camera import project

from .conftest import known_pose


def _landmarks(model, theta, template, pose):
    ids = torch.as_tensor(np.asarray(template.landmarks)).expand(len(theta), 68)
    return project(model.points(theta, ids), pose)


def test_vertex_operator_matches_the_solve(face_model, bfm_dm):
    from cariface.fit import fit_vertex_ids

    tpl = face_model.template
    ids = fit_vertex_ids(tpl)
    H = bfm_dm.vertex_operator(ids)
    verts = torch.as_tensor(face_model.compose(np.random.default_rng(0).normal(size=(2, 40)) * 2))
    T = bfm_dm.dr_to_transform(bfm_dm.encode(verts))
    full = bfm_dm.solve(T)
    assert torch.allclose(torch.einsum("kjc,bjac->bka", H, T), full[:, ids], atol=1e-10)
    with pytest.raises(ValueError, match="vertex ids"):
        bfm_dm.vertex_operator([tpl.num_vertices])


def test_dr_jacobian_matches_finite_differences(small_dr_model, face_model):
    m = small_dr_model
    ids = torch.as_tensor(np.asarray(face_model.template.landmarks)).expand(2, 68)
    w = 0.3 * torch.randn(2, m.num_params, generator=torch.Generator().manual_seed(1), dtype=torch.float64)
    J = m.jacobian(w, ids)
    for p in (0, 3, m.n, m.num_params - 1):  # rotation and stretch weights
        # step 1e-4: the points carry ~1e-14 round-off (a sum over 3V terms), which a 1e-6
        # central difference amplifies to ~5e-9; at 1e-4 truncation (~5e-11) dominates
        d = torch.zeros_like(w)
        d[:, p] = 1e-4
        fd = (m.points(w + d, ids) - m.points(w - d, ids)) / 2e-4
        assert torch.allclose(J[..., p], fd, atol=1e-7 * fd.abs().max() + 1e-12), p
    # the landmark points are those of the decoded mesh
    assert torch.allclose(m.points(w, ids), m.vertices(w)[:, face_model.template.landmarks], atol=1e-10)


def test_dr_mesh_with_known_pose_is_fitted_back(small_dr_model, face_model):
    from cariface.fit import fit_landmarks

    tpl, m = face_model.template, small_dr_model
    w = 0.4 * torch.randn(2, m.num_params, generator=torch.Generator().manual_seed(2), dtype=torch.float64)
    pose = known_pose()
    y = _landmarks(m, w, tpl, pose)
    fit = fit_landmarks(m, y, tpl, regulariser=1e-12, silhouette=False, max_iter=30)
    assert float(fit.rmse_px.max()) < 0.1
    assert torch.allclose(fit.pose[:, 0], pose[:, 0], rtol=1e-4)  # scale
    from cariface.geometry.camera import pose_rotation

    angle = (pose_rotation(fit.pose).transpose(1, 2) @ pose_rotation(pose)).diagonal(dim1=1, dim2=2).sum(-1)
    assert float(torch.arccos(((angle - 1) / 2).clamp(-1, 1)).max()) < 1e-3  # rotation within 0.06 degrees
    assert torch.allclose(fit.pose[:, 4:], pose[:, 4:], atol=1e-2)
    assert torch.allclose(fit.theta, w, atol=1e-3)


def test_linear_fit_recovers_coefficients_in_the_span(face_model):
    from cariface.fit import face_model_linear, fit_landmarks

    tpl = face_model.template
    for expression in (False, True):
        m = face_model_linear(face_model, expression)
        c = torch.randn(2, m.num_params, generator=torch.Generator().manual_seed(3), dtype=torch.float64)
        pose = known_pose()
        y = _landmarks(m, c, tpl, pose)
        fit = fit_landmarks(m, y, tpl, regulariser=1e-12, silhouette=False, max_iter=30)
        assert float(fit.rmse_px.max()) < 1e-4
        assert torch.allclose(fit.theta, c, atol=1e-3), (fit.theta - c).abs().max()
        assert torch.allclose(fit.pose, pose, atol=1e-4, rtol=1e-5)


def test_silhouette_update_moves_contour_ids_towards_the_labels(face_model):
    """Targets made with the visible jaw line of a turned face: the label update must pick those vertices."""
    from cariface.fit import face_model_linear, fit_landmarks
    from cariface.model.silhouette import gather_landmarks, update_landmark_ids

    tpl = face_model.template
    m = face_model_linear(face_model, False)
    c = torch.zeros(2, m.num_params, dtype=torch.float64)
    pose = known_pose()
    v = m.vertices(c)
    ids = update_landmark_ids(v, pose, torch.as_tensor(tpl.landmarks), torch.as_tensor(tpl.contour_candidates),
                              None, "visibility", torch.as_tensor(tpl.faces))
    y = project(gather_landmarks(v, ids), pose)
    fixed = fit_landmarks(m, y, tpl, silhouette=False, max_iter=20)
    moving = fit_landmarks(m, y, tpl, silhouette=True, max_iter=20)
    assert float(fixed.rmse_px.min()) > 0.3  # the fixed jaw vertices cannot reach a turned face's outline
    assert float(moving.rmse_px.max()) < 1e-3
    assert torch.equal(moving.landmark_ids, ids)


def test_bad_targets_are_rejected(face_model):
    from cariface.fit import face_model_linear, fit_landmarks

    with pytest.raises(ValueError, match=r"\(B, 68, 2\)"):
        fit_landmarks(face_model_linear(face_model, False), torch.zeros(2, 5, 2), face_model.template)


def test_dr_pca_jacobian_matches_finite_differences(face_model, bfm_dm):
    """DR PCA directions move rotation and stretch together: both Jacobian blocks write the same columns."""
    from cariface.fit import DRPCAShapeModel
    from cariface.space.reference_set import builtin_reference_set

    ref = builtin_reference_set(face_model, dm=bfm_dm)
    m = DRPCAShapeModel(ref.dr, bfm_dm, k=6, template=face_model.template, dtype=torch.float64)
    assert len(m._rot_cols) == len(m._str_cols) == m.num_params == 6
    ids = torch.as_tensor(np.asarray(face_model.template.landmarks)).expand(2, 68)
    c = torch.randn(2, 6, generator=torch.Generator().manual_seed(4), dtype=torch.float64)
    J = m.jacobian(c, ids)
    for p in range(6):
        d = torch.zeros_like(c)
        d[:, p] = 1e-4
        fd = (m.points(c + d, ids) - m.points(c - d, ids)) / 2e-4
        assert torch.allclose(J[..., p], fd, atol=1e-6 * fd.abs().max() + 1e-12), p
    assert torch.allclose(m.points(c, ids), m.vertices(c)[:, face_model.template.landmarks], atol=1e-10)


def test_aligned_vertex_rmse_removes_a_similarity_only():
    from cariface.fit.table3 import aligned_vertex_rmse
    from cariface.geometry.camera import euler_to_matrix

    rng = np.random.default_rng(5)
    true = rng.normal(size=(2, 50, 3))
    ang = torch.tensor([[0.3, -1.0], [0.2, 0.4], [-0.1, 2.0]], dtype=torch.float64)
    rot = euler_to_matrix(*ang).numpy()
    moved = 1.7 * np.einsum("bij,bvj->bvi", rot, true) + np.array([1.0, -2.0, 3.0])
    assert aligned_vertex_rmse(moved, true).max() < 1e-10
    bent = moved.copy()
    bent[:, 0] += 5.0  # a non-rigid change stays
    assert aligned_vertex_rmse(bent, true).min() > 0.1
