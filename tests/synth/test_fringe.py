"""Fringes (cariface.synth.fringe): hair over the forehead, between the mesh's top and the brows;
off by default with old cache keys, validated, and with the knob on only the fringe's pixels change."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
import torch

from cariface.geometry import camera
from cariface.synth.fringe import FRINGE_OFF, FRINGE_STREAM, draw_fringe, fringe_outline

from .posing import posed_template

SIZE = 128


def _posed(toy_model, yaw=0.0):
    return posed_template(toy_model, SIZE, yaw)


@pytest.mark.parametrize("length", [(0.3, 0.5), (0.9, 1.1)])
def test_the_tips_hang_between_the_top_and_the_brows_as_set(toy_model, length):
    verts = np.asarray(toy_model.template.vertices, np.float64)
    lm = np.asarray(toy_model.template.landmarks)
    top, brows = verts[:, 1].max(), verts[lm[17:27], 1].max()
    span = top - brows
    lows = []
    for seed in range(10):
        knobs = {**FRINGE_OFF, "length": list(length), "swept": 0.0}
        outline, tips, roots = fringe_outline(np.random.default_rng(seed), verts, lm, knobs)
        assert outline.shape[1] == 3 and tips.shape[1] == 3 and roots.shape == tips.shape
        # reach r: tips at top - r (1 - 0.35 t^2) span, minus up to 0.08 span of jitter
        reach = (top - tips[:, 1]) / span
        assert reach.max() <= length[1] + 0.08 + 1e-9
        assert reach.min() >= length[0] * 0.65 - 1e-9
        assert (roots[:, 1] > top).all()  # strands start above the mesh's top
        assert (tips[:, 2] > verts[:, 2].min()).all()
        lows.append(reach.max())
    if length[1] > 1.0:
        assert max(lows) > 1.0  # long fringes reach over the brows' top


def test_drawn_over_the_forehead_only(toy_model):
    verts, pose, R = _posed(toy_model)
    lm = np.asarray(toy_model.template.landmarks)
    pix = camera.project_points(verts, pose, R)[0]
    eyes = pix[lm[36:48], 1].min()          # image y grows downwards
    cx = int(round(pix[lm[27], 0]))
    for seed in range(4):
        img = np.full((SIZE, SIZE, 3), 255, np.uint8)
        draw_fringe(img, np.random.default_rng(seed), verts, lm, pose, R, np.array([90.0, 60.0, 30.0]), False,
                    {**FRINGE_OFF, "length": [0.6, 0.9]})
        drawn = (img < 250).any(axis=2)
        assert drawn[:, cx].any()
        assert not drawn[int(np.ceil(eyes)):].any()   # nothing at or below the eyes
        assert drawn[int(round(pix[:, 1].min())) + 2, cx]  # the mesh's top is under the hair


def test_ink_draws_outlines_on_paper(toy_model):
    verts, pose, R = _posed(toy_model)
    lm = np.asarray(toy_model.template.landmarks)
    img = np.full((SIZE, SIZE, 3), 240, np.uint8)
    draw_fringe(img, np.random.default_rng(0), verts, lm, pose, R, np.array([200.0, 30.0, 30.0]), True, FRINGE_OFF)
    changed = (img != 240).any(axis=2)
    assert changed.any()
    assert (np.abs(img[changed].astype(int) - [200, 30, 30]).sum(axis=1) > 60).all()  # no hair-coloured fill


def test_off_keeps_old_keys_settings_validate_and_labels_do_not_move(toy_model):
    from cariface.synth.dataset import dataset_key
    from cariface.synth.world import SynthWorld, merge_settings

    plain = dataset_key({"num_samples": 8}, toy_model)
    assert dataset_key({"num_samples": 8, "fringe": {"p": 0.0}}, toy_model) == plain
    assert dataset_key({"num_samples": 8, "fringe": {"p": 0.5}}, toy_model) != plain
    with pytest.raises(ValueError, match="fringe.p is a probability"):
        merge_settings({"fringe": {"p": 1.5}})
    with pytest.raises(ValueError, match="fringe.length"):
        merge_settings({"fringe": {"length": [0.9, 0.5]}})

    small = {"image_size": 64, "batch_size": 4, "paint_size": 128, "basis_cache": False}
    idx = list(range(8))
    off = SynthWorld(merge_settings(small), 5, toy_model).make(idx)
    on_world = SynthWorld(merge_settings({**small, "fringe": {"p": 1.0}}), 5, toy_model)
    b_knobs = on_world.settings["fringe"]
    on = on_world.make(idx)
    drawn = 0
    for a, b in zip(off, on):
        np.testing.assert_array_equal(a.landmarks, b.landmarks)
        np.testing.assert_array_equal(a.vertices, b.vertices)
        assert "fringe" not in a.meta
        if not a.meta["style"]["has_hair"]:   # bald heads get none
            assert "fringe" not in b.meta and np.array_equal(a.image, b.image)
            continue
        assert b.meta["fringe"] is True
        changed = (a.image != b.image).any(axis=2)
        assert changed.any()
        # its own random stream: outside the fringe's outline the picture is the picture without it
        rng = np.random.default_rng([5, a.index, FRINGE_STREAM])
        rng.uniform()  # the draw against p
        outline = fringe_outline(rng, b.vertices, toy_model.template.landmarks, b_knobs)[0]
        R = camera.pose_rotation(torch.as_tensor(b.pose)).numpy()
        region = np.zeros(changed.shape, np.uint8)
        cv2.fillPoly(region, [np.round(camera.project_points(outline, b.pose, R)[0]).astype(np.int32)], 1)
        near = cv2.dilate(region, np.ones((7, 7), np.uint8)) > 0  # antialiased edges, wavy strand lines
        assert not changed[~near].any()
        assert changed[region > 0].mean() > 0.5
        drawn += 1
    assert drawn >= 4
