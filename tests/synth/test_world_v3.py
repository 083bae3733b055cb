"""synth-3 knobs: open mouths come from the expression basis, ears and wide hair are drawn,
and with the knobs off the random streams (so synth-2's samples) are unchanged."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from cariface.synth.shapes import DEFAULT_EXAGGERATION, ShapeSampler, mouth_components

SYNTH2_HEAD = {"hair_volume": [1.0, 1.15], "hair_height": [0.9, 1.1], "ears": 0.0, "ear_size": [0.7, 1.0]}  # no ears


def _params(sampler, seed=7, domain="artist"):
    return sampler.sample_params(np.random.default_rng(seed), domain)


def _sampler(toy_model, **artist):
    ex = dict(DEFAULT_EXAGGERATION)
    ex["artist"] = dataclasses.replace(ex["artist"], **artist)
    return ShapeSampler(toy_model, ex, encode="exact")


def test_mouth_components_pick_the_opening_and_widening_directions(toy_model):
    k_open, s_open, k_wide, s_wide = mouth_components(toy_model)
    lm = np.asarray(toy_model.template.landmarks)
    d = toy_model.exp_std[:, None, None] * toy_model.exp_basis[:, lm]
    assert k_open != k_wide
    # the chosen sign opens the lips (62 up, 66 down, y up) and widens the mouth
    assert s_open * (d[k_open, 62, 1] - d[k_open, 66, 1]) >= 0
    assert s_wide * (d[k_wide, 54, 0] - d[k_wide, 48, 0]) >= 0
    assert abs(d[k_open, 62, 1] - d[k_open, 66, 1]) == pytest.approx(np.abs(d[:, 62, 1] - d[:, 66, 1]).max())


def test_open_mouth_only_adds_to_the_expression_and_off_draws_nothing(toy_model):
    off_a = _params(_sampler(toy_model, mouth_open=0.0, mouth_open_sd=(0.5, 2.5)))
    off_b = _params(_sampler(toy_model, mouth_open=0.0, mouth_open_sd=(3.0, 4.0)))
    on = _params(_sampler(toy_model, mouth_open=1.0, mouth_open_sd=(2.0, 2.0), grin_sd=(1.0, 1.0)))
    for f in dataclasses.fields(off_a):
        np.testing.assert_array_equal(getattr(off_a, f.name), getattr(off_b, f.name))
        if f.name != "exp_coef":  # the mouth draws come last: every other number is synth-2's
            np.testing.assert_array_equal(getattr(off_a, f.name), getattr(on, f.name))
    k_open, s_open, k_wide, s_wide = mouth_components(toy_model)
    delta = on.exp_coef - off_a.exp_coef
    assert delta[k_open] == pytest.approx(2.0 * s_open)
    assert delta[k_wide] == pytest.approx(1.0 * s_wide)


def test_ears_and_wide_hair_paint_outside_the_face(toy_model):
    from cariface.geometry import camera
    from cariface.synth.head_extras import head_extras
    from cariface.synth.looks import sample_look

    import torch

    verts = np.asarray(toy_model.template.vertices)
    size = 96
    span = np.ptp(verts[:, :2], axis=0).max()
    pose = np.array([0.5 * size / span, 0.0, 0.0, 0.0, size / 2, size / 2])
    R = camera.pose_rotation(torch.as_tensor(pose)).numpy()
    look = sample_look(np.random.default_rng(0), "painted")

    def painted(head):
        img = np.zeros((size, size, 3), np.uint8)
        # seed 1: the hair (p 0.8) and the shoulders (p 0.85) are both drawn
        head_extras(img, np.random.default_rng(1), verts, pose, dataclasses.replace(look, has_hair=True), "painted",
                    R, head)
        return img.any(axis=2)

    base = painted(SYNTH2_HEAD)
    ears = painted({**SYNTH2_HEAD, "ears": 1.0})
    wide = painted({**SYNTH2_HEAD, "hair_volume": [1.6, 1.6]})
    assert ears.sum() > base.sum() and (ears >= base).all()  # ears add paint, remove none
    assert wide.sum() > base.sum()


def _posed(toy_model, size=96):
    from cariface.geometry import camera

    import torch

    verts = np.asarray(toy_model.template.vertices)
    span = np.ptp(verts[:, :2], axis=0).max()
    pose = np.array([0.4 * size / span, 0.0, 0.0, 0.0, size / 2, 0.4 * size])
    return verts, pose, camera.pose_rotation(torch.as_tensor(pose)).numpy()


def _extras(toy_model, body, seed=1, size=96):
    from cariface.synth.head_extras import head_extras
    from cariface.synth.looks import sample_look

    verts, pose, R = _posed(toy_model, size)
    look = dataclasses.replace(sample_look(np.random.default_rng(0), "painted"), has_hair=False)
    img = np.zeros((size, size, 3), np.uint8)
    rng = np.random.default_rng(seed)
    head_extras(img, rng, verts, pose, look, "painted", R, SYNTH2_HEAD, body)
    return img, rng.uniform()  # the next number tells how many the extras drew


def test_body_knobs_off_reproduce_synth3_and_short_necks_raise_the_shoulders(toy_model):
    from cariface.synth.head_extras import BODY_PLAIN

    # seed 1 draws the shoulders (p 0.85); the default knobs and no knobs are the same picture and stream
    base, nxt = _extras(toy_model, None)
    same, nxt2 = _extras(toy_model, dict(BODY_PLAIN))
    np.testing.assert_array_equal(base, same)
    assert nxt == nxt2
    # a collar and a suit draw more numbers only when they are on
    dressed, nxt3 = _extras(toy_model, {**BODY_PLAIN, "collar": 1.0, "suit": 1.0})
    assert nxt3 != nxt

    long_neck, _ = _extras(toy_model, {**BODY_PLAIN, "neck_length": [0.7, 0.7], "shoulder_width": [1.6, 1.6]})
    short_neck, _ = _extras(toy_model, {**BODY_PLAIN, "neck_length": [-0.1, -0.1], "shoulder_width": [1.6, 1.6]})
    cols = slice(0, 20)  # beside the neck: only the shoulders paint there
    rows_long = np.flatnonzero(long_neck[:, cols].any(axis=(1, 2)))
    rows_short = np.flatnonzero(short_neck[:, cols].any(axis=(1, 2)))
    assert rows_short.min() < rows_long.min()
    # the shirt's V is light and lies under the neck, on the body's midline
    suit = dressed[:, 40:56].reshape(-1, 3)
    assert (suit.min(axis=1) > 190).any()


def test_body_settings_are_validated_and_leave_old_cache_keys(toy_model):
    from cariface.synth.dataset import dataset_key
    from cariface.synth.head_extras import BODY_PLAIN
    from cariface.synth.world import merge_settings

    plain = dataset_key({"num_samples": 8}, toy_model)
    assert dataset_key({"num_samples": 8, "body": dict(BODY_PLAIN)}, toy_model) == plain
    assert dataset_key({"num_samples": 8, "body": {"collar": 0.5}}, toy_model) != plain
    with pytest.raises(ValueError, match="body.neck_length"):
        merge_settings({"body": {"neck_length": [0.5, 0.1]}})
    with pytest.raises(ValueError, match="body.suit"):
        merge_settings({"body": {"suit": 1.5}})
    with pytest.raises(ValueError, match="unknown synth setting"):
        merge_settings({"body": {"tie": 1.0}})


def _head_extras(toy_model, head, has_hair, seed=1, size=96):
    from cariface.synth.head_extras import head_extras
    from cariface.synth.looks import sample_look

    verts, pose, R = _posed(toy_model, size)
    look = dataclasses.replace(sample_look(np.random.default_rng(0), "painted"), has_hair=has_hair)
    img = np.zeros((size, size, 3), np.uint8)
    rng = np.random.default_rng(seed)
    head_extras(img, rng, verts, pose, look, "painted", R, head)
    return img, rng.uniform(), look


def test_forehead_off_reproduces_synth3_and_on_paints_skin_above_the_mesh(toy_model):
    from cariface.geometry.camera import project_points
    from cariface.synth.head_extras import FOREHEAD_OFF

    base, nxt, _ = _head_extras(toy_model, SYNTH2_HEAD, has_hair=False)
    same, nxt2, _ = _head_extras(toy_model, {**SYNTH2_HEAD, **FOREHEAD_OFF}, has_hair=False)
    np.testing.assert_array_equal(base, same)
    assert nxt == nxt2

    tall = {**SYNTH2_HEAD, "forehead": 1.0, "forehead_height": [0.3, 0.3], "forehead_width": [0.7, 0.7]}
    fore, nxt3, look = _head_extras(toy_model, tall, has_hair=False)
    assert nxt3 != nxt
    verts, pose, R = _posed(toy_model)
    pix, _, _ = project_points(verts, pose, R)
    top, bottom = pix[:, 1].min(), pix[:, 1].max()
    cx = int(round(pix[:, 0].mean()))
    column = fore[:, cx]
    # skin (a shade of the look's skin) reaches about 0.3 face heights above the mesh's top
    painted = np.flatnonzero(column.any(axis=1))
    assert painted.min() == pytest.approx(top - 0.3 * (bottom - top), abs=2.0)
    px = column[int(top) - 3].astype(float)
    ratio = px / np.maximum(np.asarray(look.skin, float), 1.0)
    assert 0.6 <= ratio.min() and ratio.max() <= 1.0 and np.ptp(ratio) < 0.05

    # the hair's top rises with the forehead, and the forehead is painted over it
    hair0, _, _ = _head_extras(toy_model, SYNTH2_HEAD, has_hair=True)
    hair1, _, look = _head_extras(toy_model, tall, has_hair=True)
    top0, top1 = (np.flatnonzero(im[:, cx].any(axis=1)).min() for im in (hair0, hair1))
    assert top1 < top0
    np.testing.assert_array_equal(hair1[top1 + 1, cx], np.asarray(look.hair, np.uint8))  # hair above the skin
    assert not np.array_equal(hair1[int(top) - 3, cx], np.asarray(look.hair, np.uint8))


def test_forehead_settings_are_validated_and_leave_old_cache_keys(toy_model):
    from cariface.synth.dataset import dataset_key
    from cariface.synth.world import merge_settings

    plain = dataset_key({"num_samples": 8}, toy_model)
    assert dataset_key({"num_samples": 8, "head": {"forehead": 0.0, "forehead_height": [0.1, 0.4]}}, toy_model) == plain
    assert dataset_key({"num_samples": 8, "head": {"forehead": 0.5}}, toy_model) != plain
    with pytest.raises(ValueError, match="head.forehead_height"):
        merge_settings({"head": {"forehead_height": [0.4, 0.1]}})
    with pytest.raises(ValueError, match="head.forehead is a probability"):
        merge_settings({"head": {"forehead": -0.1}})
