"""Caricature proportions: mesh warps that move the landmark ratios they are named after, and nothing when off."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from cariface.synth.dataset import dataset_key
from cariface.synth.shapes import PROPORTION_WARPS, ShapeSampler, exaggeration_from_dict, flipped_triangles


@pytest.fixture(scope="module")
def sampler(toy_model):
    return ShapeSampler(toy_model)


def _warped(sampler, toy_model, warps, strength=1.0):
    """Template vertices through the warps alone, and the template's landmark ids."""
    params = sampler.sample_params(np.random.default_rng(0), "augmented")
    params.warps, params.strength = dict(warps), strength
    v = torch.as_tensor(toy_model.template.vertices[None].copy())
    return sampler._warp(v, [params])[0].numpy(), np.asarray(toy_model.template.landmarks)


def _width(v, lm, a, b):
    return abs(v[lm[a], 0] - v[lm[b], 0])


def test_nose_and_mouth_widths_scale_by_the_drawn_factor(sampler, toy_model):
    t = toy_model.template.vertices
    v, lm = _warped(sampler, toy_model, {"nose_width": 0.5})
    iod = np.linalg.norm(t[lm[36]] - t[lm[45]])
    # the landmarks are the fields' anchors (weight 1) on both sides of the centre
    assert _width(v, lm, 31, 35) == pytest.approx(math.exp(0.5) * _width(t, lm, 31, 35), rel=3e-3)
    # the eyes hardly move (the nose field is the lower nose's)
    assert np.abs(v[lm[36:48]] - t[lm[36:48]]).max() < 0.05 * iod
    v, lm = _warped(sampler, toy_model, {"mouth_width": 0.3})
    assert _width(v, lm, 48, 54) == pytest.approx(math.exp(0.3) * _width(t, lm, 48, 54), rel=3e-3)
    assert flipped_triangles(v, toy_model.template) == 0


def test_eyes_grow_about_their_centres_and_strength_softens(sampler, toy_model):
    t = toy_model.template.vertices
    v, lm = _warped(sampler, toy_model, {"eye_size": 0.4})
    # each eye grows by the factor, less a little where the other eye's field reaches its inner corner
    for a, b in ((36, 39), (42, 45)):
        assert 0.95 < _width(v, lm, a, b) / (math.exp(0.4) * _width(t, lm, a, b)) < 1.001
    np.testing.assert_allclose(v[lm[36:48]].mean(0)[:2], t[lm[36:48]].mean(0)[:2], atol=1e-3)  # about their centres
    half, _ = _warped(sampler, toy_model, {"eye_size": 0.4}, strength=0.5)
    assert 0.95 < _width(half, lm, 36, 39) / (math.exp(0.2) * _width(t, lm, 36, 39)) < 1.001


def test_lower_face_and_chin_lengthen_below_the_eyes_only(sampler, toy_model):
    t = toy_model.template.vertices
    v, lm = _warped(sampler, toy_model, {"lower_face": 0.3, "chin_length": 0.2})
    eye_y = t[lm[36:48], 1].mean()
    before, after = eye_y - t[lm[8], 1], eye_y - v[lm[8], 1]
    assert after > math.exp(0.3) * before * 0.98  # the chin point moves down by both warps
    np.testing.assert_allclose(v[lm[17:27]], t[lm[17:27]], atol=0.02 * before)  # brows above the eye line stay
    assert flipped_triangles(v, toy_model.template) == 0


def test_off_draws_nothing_and_keeps_the_cache_keys(sampler, toy_model):
    on = ShapeSampler(toy_model, exaggeration_from_dict({"artist": {"proportions": 1.0}}))
    a = sampler.sample_params(np.random.default_rng(4), "artist")
    b = on.sample_params(np.random.default_rng(4), "artist")
    assert a.warps == {} and set(b.warps) == set(PROPORTION_WARPS)
    np.testing.assert_array_equal(a.id_coef, b.id_coef)  # drawn last: the rest of the stream is synth-3's
    np.testing.assert_array_equal(a.region_scale, b.region_scale)
    va, vb = sampler.decode([a]), on.decode([b])
    assert np.abs(va - vb).max() > 1e-3
    assert np.isfinite(vb).all() and flipped_triangles(vb[0], toy_model.template) == 0
    plain = dataset_key({"num_samples": 8}, toy_model)
    assert dataset_key({"num_samples": 8, "exaggeration": {"artist": {"proportions": 0.0}}}, toy_model) == plain
    assert dataset_key({"num_samples": 8, "exaggeration": {"artist": {"proportions": 0.8}}}, toy_model) != plain


def test_drawn_proportions_widen_noses_on_average(sampler, toy_model):
    on = ShapeSampler(toy_model, exaggeration_from_dict({"artist": {"proportions": 1.0}}))
    lm = np.asarray(toy_model.template.landmarks)

    def nose_ratio(s):
        v = s.decode([s.sample_params(np.random.default_rng(i), "artist") for i in range(10)])
        return np.median([_width(x, lm, 31, 35) / np.linalg.norm(x[lm[36]] - x[lm[45]]) for x in v])

    assert nose_ratio(on) > 1.1 * nose_ratio(sampler)
