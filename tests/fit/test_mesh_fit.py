"""The mesh consistency step: a known shape move and pose come back from the projected landmarks."""

import numpy as np
import pytest
import torch

from cariface.geometry.camera import pose_rotation, project
from cariface.model.silhouette import update_landmark_ids

from .conftest import known_pose


@pytest.fixture(scope="module")
def decoder_weight(face_model, bfm_dm):
    """A (9V, 12) 'PCA layer': 12 reference meshes' DRs about their mean, as a decoder would hold them."""
    from cariface.space.reference_set import builtin_reference_set

    ref = builtin_reference_set(face_model, dm=bfm_dm)
    dr = torch.as_tensor(np.asarray(ref.dr[list(range(0, 80, 8)) + [80, 90]]), dtype=torch.float64)
    return (dr - dr.mean(0)).reshape(len(dr), -1).T.contiguous() * 0.5


def test_directions_are_the_weights_leading_singular_vectors(decoder_weight):
    from cariface.fit.mesh_fit import decoder_directions

    d = decoder_directions(decoder_weight, 5).reshape(5, -1)
    u, s, _ = torch.linalg.svd(decoder_weight, full_matrices=False)
    assert torch.allclose(d.norm(dim=1), s[:5], rtol=1e-8)
    # each direction is +- sigma_p u_p
    cos = (d / d.norm(dim=1, keepdim=True) * u[:, :5].T).sum(1).abs()
    assert torch.allclose(cos, torch.ones(5, dtype=cos.dtype), atol=1e-8)
    with pytest.raises(ValueError, match="directions"):
        decoder_directions(decoder_weight, 13)


def _targets(fit, dr, pose, tpl, contour: str = "visibility"):
    """Landmarks of the mesh decoded from ``dr`` under ``pose``: contour by the label-free rule, or fixed ids."""
    verts = fit.dm.decode(dr)
    ids = torch.as_tensor(np.asarray(tpl.landmarks)).expand(len(dr), 68)
    if contour == "visibility":
        ids = update_landmark_ids(verts, pose, ids[0], torch.as_tensor(np.asarray(tpl.contour_candidates)),
                                  mode="visibility", faces=torch.as_tensor(np.asarray(tpl.faces)))
    return project(torch.gather(verts, 1, ids[..., None].expand(-1, -1, 3)), pose), verts


def _caricature_start(tpl, directions, g):
    """Two DRs away from the template (the network's answer the fit starts from)."""
    start = torch.zeros(2, tpl.num_vertices, 9, dtype=torch.float64)
    start[..., [3, 6, 8]] = 1.0
    return start + torch.einsum("bp,pvc->bvc", 0.3 * torch.randn(2, len(directions), generator=g,
                                                                 dtype=torch.float64), directions)


def _off(pose):
    """The pose the fit starts from: 8 % too large, 0.1 rad of yaw and 6 px off."""
    pose0 = pose.clone()
    pose0[:, 0] *= 1.08
    pose0[:, 2] += 0.1
    pose0[:, 4:] += 6.0
    return pose0


@pytest.mark.parametrize("jacobian", ["template", "start"])
def test_a_known_shape_move_and_pose_are_recovered(face_model, bfm_dm, decoder_weight, jacobian):
    from cariface.fit.mesh_fit import MeshFit, decoder_directions

    tpl = face_model.template
    fit = MeshFit(bfm_dm, tpl, decoder_weight, directions=8, regulariser=1e-10, iterations=12, silhouette=False,
                  jacobian=jacobian)
    g = torch.Generator().manual_seed(3)
    d = decoder_directions(decoder_weight, 8)
    start = _caricature_start(tpl, d, g)
    theta = 0.6 * torch.randn(2, 8, generator=g, dtype=torch.float64)
    pose = known_pose()
    y, verts = _targets(fit, start + torch.einsum("bp,pvc->bvc", theta, d), pose, tpl, contour="fixed")
    pose0 = _off(pose)
    before = (project(fit.dm.decode(start)[:, np.asarray(tpl.landmarks)], pose0) - y).norm(dim=-1).mean()
    res = fit(start.float(), pose0.float(), y.float())
    assert float(before) > 5.0  # the start is far off
    assert float(res.rmse_px.max()) < 0.05
    assert torch.allclose(res.theta.double(), theta, atol=5e-3)
    assert torch.allclose(res.pose[:, 0].double(), pose[:, 0], rtol=1e-4)
    rel = pose_rotation(res.pose.double()).transpose(1, 2) @ pose_rotation(pose)
    angle = torch.arccos(((rel.diagonal(dim1=1, dim2=2).sum(-1) - 1) / 2).clamp(-1, 1))
    assert float(angle.max()) < 1e-3
    assert float((res.vertices.double() - verts).norm(dim=-1).max()) < 2e-3
    # the landmarks it returns are its mesh's projections, at its ids
    lm = project(torch.gather(res.vertices, 1, res.landmark_ids[..., None].expand(-1, -1, 3)), res.pose)
    assert torch.allclose(lm, res.landmarks, atol=1e-3)


def test_the_contour_follows_its_targets(face_model, bfm_dm, decoder_weight):
    """Targets whose jaw line sits on silhouette vertices: re-assigning the contour fits them far better."""
    from cariface.fit.mesh_fit import MeshFit, decoder_directions

    tpl = face_model.template
    g = torch.Generator().manual_seed(4)
    d = decoder_directions(decoder_weight, 8)
    start = _caricature_start(tpl, d, g)
    pose = known_pose()
    kw = {"directions": 8, "regulariser": 1e-6, "iterations": 10}
    y, _ = _targets(MeshFit(bfm_dm, tpl, decoder_weight, **kw), start, pose, tpl)
    on = MeshFit(bfm_dm, tpl, decoder_weight, silhouette=True, **kw)(start.float(), _off(pose).float(), y.float())
    off = MeshFit(bfm_dm, tpl, decoder_weight, silhouette=False, **kw)(start.float(), _off(pose).float(), y.float())
    assert float(on.rmse_px.max()) < 0.5
    assert float(on.rmse_px.mean()) < 0.5 * float(off.rmse_px.mean())
    cand = torch.as_tensor(np.asarray(tpl.contour_candidates))
    assert bool((on.landmark_ids[:, :17, None] == cand[None]).any(-1).all())  # each on one of its candidates


def test_the_regulariser_keeps_the_shape_near_the_network(face_model, bfm_dm, decoder_weight):
    """With a strong prior the shape hardly moves; the pose alone takes up what it can."""
    from cariface.fit.mesh_fit import MeshFit

    tpl = face_model.template
    V = tpl.num_vertices
    start = torch.zeros(1, V, 9)
    start[..., [3, 6, 8]] = 1.0
    pose = known_pose(1)
    y, _ = _targets(MeshFit(bfm_dm, tpl, decoder_weight, directions=4), start.double(), pose, tpl)
    y = y + torch.randn(1, 68, 2, generator=torch.Generator().manual_seed(0), dtype=y.dtype) * 2.0
    loose = MeshFit(bfm_dm, tpl, decoder_weight, directions=4, regulariser=1e-8)(start, pose.float(), y.float())
    tight = MeshFit(bfm_dm, tpl, decoder_weight, directions=4, regulariser=1e4)(start, pose.float(), y.float())
    assert float(tight.theta.abs().max()) < 0.05 * float(loose.theta.abs().max())
    assert float(loose.rmse_px[0]) <= float(tight.rmse_px[0])


def test_bad_input_is_refused(face_model, bfm_dm, decoder_weight):
    from cariface.fit.mesh_fit import MeshFit

    fit = MeshFit(bfm_dm, face_model.template, decoder_weight, directions=4)
    V = face_model.template.num_vertices
    with pytest.raises(ValueError, match="dr must be"):
        fit(torch.zeros(1, V - 1, 9), torch.zeros(1, 6), torch.zeros(1, 68, 2))
    with pytest.raises(ValueError, match="target"):
        fit(torch.zeros(1, V, 9), torch.zeros(1, 6), torch.zeros(1, 67, 2))
    bad = torch.zeros(1, 68, 2)
    bad[0, 3, 0] = float("nan")
    with pytest.raises(ValueError, match="finite"):
        fit(torch.zeros(1, V, 9), torch.ones(1, 6), bad)
    with pytest.raises(ValueError, match="regulariser"):
        MeshFit(bfm_dm, face_model.template, decoder_weight, regulariser=-1.0)
