"""Glasses and hats (cariface.synth.accessories): drawn where they belong, off by default
without a random number drawn, validated, and the labels never move."""

from __future__ import annotations

import numpy as np
import pytest

from cariface.geometry import camera
from cariface.synth.accessories import draw_accessories, draw_glasses, draw_hat

from .posing import posed_template

SIZE = 128


def _posed(toy_model, yaw=0.0):
    return posed_template(toy_model, SIZE, yaw)


def _white():
    return np.full((SIZE, SIZE, 3), 255, np.uint8)


def test_knobs_off_draw_nothing_and_take_no_random_number(toy_model):
    verts, pose, R = _posed(toy_model)
    img = _white()
    rng = np.random.default_rng(3)
    worn = draw_accessories(img, rng, verts, toy_model.template.landmarks, pose, R, "painted", None)
    assert worn == []
    assert (img == 255).all()
    assert rng.uniform() == np.random.default_rng(3).uniform()


@pytest.mark.parametrize("dark", [False, True])
def test_glasses_ring_the_eyes_and_dark_lenses_hide_them(toy_model, dark):
    verts, pose, R = _posed(toy_model)
    lm = np.asarray(toy_model.template.landmarks)
    pix = camera.project_points(verts[lm], pose, R)[0]
    img = _white()
    assert draw_glasses(img, np.random.default_rng(0), verts, lm, pose, R, False, 1.0 if dark else 0.0) is dark
    drawn = (img < 250).any(axis=2)
    for eye in (pix[36:42], pix[42:48]):
        c = eye.mean(axis=0)
        half = 0.5 * np.linalg.norm(eye[3] - eye[0])
        x0, x1 = int(c[0] - 3 * half), int(c[0] + 3 * half) + 1
        y0, y1 = int(c[1] - 2 * half), int(c[1] + 2 * half) + 1
        assert drawn[y0:y1, x0:x1].any()        # a frame around each eye
        centre = img[int(round(c[1])), int(round(c[0]))]
        if dark:
            assert centre.max() < 130           # the eye is behind a dark lens
        else:
            assert (centre == 255).all()        # a clear lens shows the eye
    # nothing near the mouth or the chin: glasses stay on the upper face
    assert not drawn[int(pix[48:68, 1].min()):].any()


def test_a_hat_sits_above_the_brows_and_covers_the_top_of_the_head(toy_model):
    verts, pose, R = _posed(toy_model)
    lm = np.asarray(toy_model.template.landmarks)
    pix = camera.project_points(verts, pose, R)[0]
    brows = pix[lm[17:27], 1].min()             # image y grows downwards
    top = pix[:, 1].min()
    cx = int(round(pix[:, 0].mean()))
    for seed in range(6):                       # both kinds (brimmed, cap) among the seeds
        img = _white()
        draw_hat(img, np.random.default_rng(seed), verts, lm, pose, R, False)
        drawn = np.flatnonzero((img[:, cx] < 250).any(axis=1))
        assert drawn.size and drawn.min() < top and drawn.max() < brows
        assert (img[int(round(top)) + 1, cx] < 250).any()  # the mesh's top is under the hat


def test_turned_heads_show_the_near_temple_only(toy_model):
    lm = np.asarray(toy_model.template.landmarks)

    def beyond_lenses(yaw):
        """Per side (-1, +1 in template x): is anything drawn between the lens and the face's edge?"""
        verts, pose, R = _posed(toy_model, yaw)
        img = _white()
        draw_glasses(img, np.random.default_rng(1), verts, lm, pose, R, False, 0.0)
        drawn = (img < 250).any(axis=2)
        pix = camera.project_points(verts, pose, R)[0]
        out = {}
        for eye in (lm[36:42], lm[42:48]):
            side = float(np.sign(verts[eye, 0].mean() - verts[:, 0].mean()))
            e = pix[eye]
            c, half = e[:, 0].mean(), 0.5 * np.ptp(e[:, 0])
            edge = pix[:, 0].max() if side > 0 else pix[:, 0].min()
            lo, hi = sorted((c + side * 2.2 * half, edge))
            out[side] = bool(drawn[:, int(np.ceil(lo)):int(hi) + 1].any())
        return out, float(np.sign(R[2, 0]))

    front, _ = beyond_lenses(0.0)
    assert front == {-1.0: False, 1.0: False}   # a frontal face shows no arm running to an ear
    turned, near = beyond_lenses(0.6)
    assert turned[near] and not turned[-near]


def test_settings_validate_keep_old_cache_keys_and_labels_do_not_move(toy_model):
    from cariface.synth.dataset import dataset_key
    from cariface.synth.world import SynthWorld, merge_settings

    plain = dataset_key({"num_samples": 8}, toy_model)
    assert dataset_key({"num_samples": 8, "accessories": {"glasses": 0.0, "hat": 0.0}}, toy_model) == plain
    assert dataset_key({"num_samples": 8, "accessories": {"glasses": 0.5}}, toy_model) != plain
    with pytest.raises(ValueError, match="accessories.hat is a probability"):
        merge_settings({"accessories": {"hat": 1.5}})
    with pytest.raises(ValueError, match="unknown synth setting"):
        merge_settings({"accessories": {"monocle": 1.0}})

    small = {"image_size": 64, "batch_size": 4, "paint_size": 128, "basis_cache": False}
    off = SynthWorld(merge_settings(small), 5, toy_model).make([0, 1, 2, 3])
    on = SynthWorld(merge_settings({**small, "accessories": {"glasses": 1.0, "hat": 1.0}}), 5, toy_model).make([0, 1, 2, 3])
    for a, b in zip(off, on):
        np.testing.assert_array_equal(a.landmarks, b.landmarks)
        np.testing.assert_array_equal(a.vertices, b.vertices)
        assert "accessories" not in a.meta
        assert b.meta["accessories"][0] == "hat" and b.meta["accessories"][1] in ("glasses", "sunglasses")
        assert not np.array_equal(a.image, b.image)
