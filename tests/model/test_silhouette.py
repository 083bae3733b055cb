"""Silhouette update: the chosen contour vertex is the candidate nearest the label."""

import math

import pytest
import torch

from cariface.geometry.camera import project
from cariface.model.silhouette import gather_landmarks, update_landmark_ids
from cariface.utils.testing import tiny_template


def _setup(yaw=0.0):
    tpl = tiny_template()
    verts = torch.as_tensor(tpl.vertices, dtype=torch.float32)[None].repeat(2, 1, 1)
    pose = torch.tensor([[50.0, 0.0, yaw, 0.0, 32.0, 32.0]] * 2)
    return tpl, verts, pose


def test_label_mode_picks_candidate_nearest_label():
    tpl, verts, pose = _setup(yaw=0.4)
    cand = torch.as_tensor(tpl.contour_candidates)
    ids = torch.as_tensor(tpl.landmarks)
    target = project(gather_landmarks(verts, ids), pose)
    # put the label of contour point j exactly on its candidate (j % 4)
    want = cand[torch.arange(17), torch.arange(17) % 4]
    target[:, :17] = project(verts[:, want], pose)
    out = update_landmark_ids(verts, pose, ids, cand, target, "label")
    assert out.shape == (2, 68)
    assert torch.equal(out[0, :17], want)
    assert torch.equal(out[:, 17:], ids[17:].expand(2, -1))


def test_outline_mode_prefers_outermost_candidate():
    tpl, verts, pose = _setup()
    cand = torch.as_tensor(tpl.contour_candidates)
    out = update_landmark_ids(verts, pose, torch.as_tensor(tpl.landmarks), cand, mode="outline")
    # tiny_template's candidate 0 is one grid column outside the landmark: the outermost
    side = [j for j in range(17) if j not in (7, 8, 9)]
    assert torch.equal(out[0, side], cand[side, 0])


def test_update_carries_no_gradient_and_validates():
    tpl, verts, pose = _setup()
    verts.requires_grad_(True)
    ids = update_landmark_ids(verts, pose, torch.as_tensor(tpl.landmarks), torch.as_tensor(tpl.contour_candidates),
                              torch.zeros(2, 68, 2))
    assert not ids.requires_grad and ids.dtype == torch.long
    with pytest.raises(ValueError, match="17, K"):
        update_landmark_ids(verts, pose, torch.as_tensor(tpl.landmarks), torch.zeros(5, 2, dtype=torch.long),
                            torch.zeros(2, 68, 2))
    with pytest.raises(ValueError, match="target"):
        update_landmark_ids(verts, pose, torch.as_tensor(tpl.landmarks), torch.as_tensor(tpl.contour_candidates))
    assert math.isfinite(float(pose.sum()))
