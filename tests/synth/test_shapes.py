"""Exaggerated shapes: valid meshes, reproducible, actually exaggerated."""

from __future__ import annotations

import numpy as np
import pytest

from cariface.synth.regions import REGION_NAMES, region_weights
from cariface.synth.shapes import ShapeSampler, exaggeration_from_dict, flipped_triangles


@pytest.fixture(scope="module")
def sampler(toy_model):
    return ShapeSampler(toy_model)


def test_decoded_meshes_are_valid(sampler, toy_model):
    rng = np.random.default_rng(3)
    params = [sampler.sample_params(rng, d) for d in ["artist"] * 6 + ["augmented"] * 2]
    verts = sampler.decode(params)
    assert verts.shape == (8, toy_model.num_vertices, 3)
    assert np.isfinite(verts).all()
    np.testing.assert_allclose(verts.mean(axis=1), 0.0, atol=1e-9)
    assert all(flipped_triangles(v, toy_model.template) == 0 for v in verts)
    dev = np.linalg.norm(verts - toy_model.template.vertices[None], axis=-1).mean(axis=1)
    assert (dev > 1e-3).all()  # not the template


def test_same_random_numbers_same_shape(sampler):
    a = sampler.decode([sampler.sample_params(np.random.default_rng(5), "artist")])
    b = sampler.decode([sampler.sample_params(np.random.default_rng(5), "artist")])
    np.testing.assert_array_equal(a, b)


def test_artist_exaggerates_more_than_augmented(sampler, toy_model):
    rng = np.random.default_rng(0)
    def spread(domain):
        v = sampler.decode([sampler.sample_params(rng, domain) for _ in range(12)])
        return np.linalg.norm(v - toy_model.template.vertices[None], axis=-1).mean()
    assert spread("artist") > spread("augmented")


def test_degenerate_shapes_are_redrawn_milder(toy_model):
    wild = exaggeration_from_dict({"artist": {"bumps": [6, 6], "bump_stretch": 3.0, "bump_rotation": 3.0}})
    s = ShapeSampler(toy_model, wild, max_rotation=3.1, max_log_stretch=4.0)
    params = [s.sample_params(np.random.default_rng(i), "artist") for i in range(4)]
    verts = s.decode(params)
    assert np.isfinite(verts).all()
    assert all(flipped_triangles(v, toy_model.template) == 0 for v in verts)
    assert any(p.strength < 1.0 for p in params)


def test_region_weights(toy_model):
    w = region_weights(toy_model.template)
    assert set(w) == set(REGION_NAMES)
    lm = toy_model.template.landmarks
    for name, arr in w.items():
        assert arr.shape == (toy_model.num_vertices,) and arr.min() >= 0 and arr.max() <= 1
    assert w["nose"][lm[30]] > 0.9 and w["nose"][lm[8]] < 0.1
    assert w["eye_l"][lm[36]] > 0.9 and w["eye_l"][lm[45]] < 0.1


def test_bad_settings_raise(toy_model):
    with pytest.raises(ValueError, match="domain"):
        exaggeration_from_dict({"cartoon": {}})
    with pytest.raises(ValueError, match="field"):
        exaggeration_from_dict({"artist": {"gain": 2}})
    with pytest.raises(ValueError, match="encode"):
        ShapeSampler(toy_model, encode="magic")


def test_basis_cache_gives_the_same_shapes(tmp_path, toy_model):
    a = ShapeSampler(toy_model, basis_cache=tmp_path)
    assert len(list(tmp_path.glob("basis-*.npz"))) == 1
    b = ShapeSampler(toy_model, basis_cache=tmp_path)  # loads the file
    p = [a.sample_params(np.random.default_rng(1), "artist")]
    q = [b.sample_params(np.random.default_rng(1), "artist")]
    np.testing.assert_array_equal(a.decode(p), b.decode(q))
