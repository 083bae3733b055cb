"""Rows of teeth (cariface.synth.teeth): off by default with old keys and samples, on they change
only the open mouth's pixels, never a label, and the mouth patch reads texels no face triangle uses."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

SIZE = 96


MOUTH = {"exaggeration": {"artist": {"mouth_open": 1.0}, "augmented": {"mouth_open": 1.0}}}


def _settings(rows: float, **extra):
    from cariface.synth.world import merge_settings

    return merge_settings({"image_size": SIZE, "basis_cache": False, "teeth": {"rows": rows}, **extra})


@pytest.fixture(scope="module")
def world(face_model):
    """A world on the built-in face (its mouth is a hole the renderer caps; its paint map has free corners)."""
    from cariface.synth.world import SynthWorld

    return SynthWorld(_settings(1.0, **MOUTH), 5, face_model)


def test_off_leaves_the_cache_key(face_model):
    from cariface.synth.dataset import dataset_key
    from cariface.synth.world import merge_settings

    base = merge_settings({"image_size": SIZE, "basis_cache": False})
    assert _settings(0.0)["teeth"] == base["teeth"]
    assert dataset_key(_settings(0.0), face_model) == dataset_key(base, face_model)
    assert dataset_key(_settings(0.5), face_model) != dataset_key(base, face_model)


def test_teeth_change_only_the_open_mouth_and_no_label(world):
    idx = list(range(8))
    teeth = world.make(idx)
    knobs = dict(world.settings["teeth"])
    world.settings["teeth"] = {**knobs, "rows": 0.0}  # the same world and samples, the knob off
    try:
        plain = world.make(idx)
    finally:
        world.settings["teeth"] = knobs
    brighter = 0
    for p, t in zip(plain, teeth):
        np.testing.assert_array_equal(p.landmarks, t.landmarks)
        np.testing.assert_array_equal(p.vertices, t.vertices)
        assert "teeth" not in p.meta and set(t.meta["teeth"]) == {"lower", "tongue", "teeth"}
        changed = (p.image != t.image).any(axis=2)
        region = np.zeros(changed.shape, np.uint8)
        cv2.fillPoly(region, [np.round(p.landmarks[60:68]).astype(np.int32)], 1)
        near = cv2.dilate(region, np.ones((9, 9), np.uint8)) > 0  # the finish's blur and lines spread a few px
        assert not changed[~near].any()
        if p.meta["look"] != "ink" and region.sum() > 20:
            lum = lambda im: im[region > 0].astype(float).mean()  # noqa: E731
            brighter += lum(t.image) > lum(p.image) + 5
    assert brighter >= 3  # the teeth are lighter than the dark mouth they replace


def test_the_mouth_patch_reads_free_texels_and_copies_the_lips(world, face_model):
    from cariface.synth.teeth import uv_footprint

    patch = world.mouth_patch()
    S = int(world.settings["paint_size"])
    n_faces = len(world.mesh.faces) - sum(len(c) for c in world.mesh.caps)
    used = uv_footprint(world.uv, world.mesh.faces[:n_faces], S)
    yy, xx = np.mgrid[0:S, 0:S]
    disc = np.hypot(xx - patch.disc_centre[0], yy - patch.disc_centre[1]) <= patch.disc_radius + 2
    assert patch.disc_radius >= 6 and not (disc & used).any()
    # the rim's paint coordinates lie on the disc, the copies sit on their lip vertices with their normals
    rim_uv = patch.uv[-len(patch.loop):] * S
    np.testing.assert_allclose(np.hypot(*(rim_uv - patch.disc_centre).T), patch.disc_radius, atol=1e-9)
    v = np.asarray(face_model.template.vertices)
    ext = patch.extend(v)
    np.testing.assert_array_equal(ext[-len(patch.loop):], v[patch.loop])
    n = patch.vertex_normals(ext)
    np.testing.assert_array_equal(n[: len(n) - len(patch.loop)], world.mesh.vertex_normals(world.mesh.extend(v)))
    np.testing.assert_array_equal(n[-len(patch.loop):], n[patch.loop])
    # only the mouth cap's faces were moved onto the copies
    moved = (patch.faces != world.mesh.faces).any(axis=1)
    assert moved.sum() == len(patch.loop) and (patch.faces[moved] >= len(ext) - len(patch.loop) - 1).any()


def test_teeth_settings_are_validated(toy_model):
    from cariface.synth.teeth import MouthPatchMesh
    from cariface.synth.world import SynthWorld, merge_settings

    with pytest.raises(ValueError, match="teeth.rows"):
        merge_settings({"teeth": {"rows": 1.5}})
    with pytest.raises(ValueError, match="unknown synth setting"):
        merge_settings({"teeth": {"gums": 0.2}})
    world = SynthWorld(merge_settings({"image_size": SIZE, "basis_cache": False}), 0, toy_model)
    if not world.mesh.caps:  # the plain toy face has no mouth hole to paint
        with pytest.raises(ValueError, match="no capped holes"):
            MouthPatchMesh(world.mesh, toy_model.template.vertices, toy_model.template.landmarks[60:68],
                           world.uv, 256)
