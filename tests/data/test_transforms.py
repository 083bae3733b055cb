"""Landmarks stay on the pixels they label through every transform; flip and mirror maps."""

from __future__ import annotations

import albumentations as A
import numpy as np
import pytest
import torch

from cariface.data.crop import crop_from_landmarks
from cariface.data.transforms import (
    AugmentConfig,
    apply_augmentation,
    build_augmentation,
    hflip_sample,
    mirror_vertices,
    to_image,
    to_tensor,
)
from cariface.geometry.landmarks import IBUG68_FLIP, LEFT_EYE, RIGHT_EYE

from .helpers import PALETTE, dot_centroids, dot_image, dot_landmarks, sym_template

KP = A.KeypointParams(format="xy", remove_invisible=False)
# single pixel-level ops have no keypoint work to do; albumentations says so
pytestmark = pytest.mark.filterwarnings("ignore:Got processor for keypoints")


@pytest.fixture(scope="module")
def dots():
    lm = dot_landmarks()
    return dot_image(lm), lm


def assert_on_dots(img, lm, colours=PALETTE, tol=0.6, margin=6):
    """Each landmark is within ``tol`` px of the centroid of its dot (dots cut by the border are left out)."""
    h, w = img.shape[:2]
    inside = (lm[:, 0] > margin) & (lm[:, 0] < w - 1 - margin) & (lm[:, 1] > margin) & (lm[:, 1] < h - 1 - margin)
    assert inside.sum() >= 50, f"only {inside.sum()} landmarks inside the image"
    c = dot_centroids(img, lm, colours)[inside]
    assert not np.isnan(c).any(), f"no dot of the right colour near landmark(s) {np.isnan(c[:, 0]).nonzero()[0]}"
    err = np.linalg.norm(c - lm[inside], axis=1)
    assert err.max() < tol, f"landmark off its dot by {err.max():.2f} px (landmark {err.argmax()})"


def test_dot_fixture_is_exact(dots):
    assert_on_dots(*dots, tol=1e-9)


def test_crop_keeps_dots(dots):
    img, lm = dots
    rng = np.random.default_rng(0)
    for _ in range(3):
        out, lm_c, _ = crop_from_landmarks(img, lm, 1.2, 224, jitter=0.05, scale_jitter=0.1, rng=rng)
        assert_on_dots(out, lm_c)


@pytest.mark.parametrize(
    "op",
    [
        A.Affine(rotate=(-5, 5), p=1.0),
        A.Affine(rotate=(12, 12), p=1.0),
        A.Affine(rotate=(-5, 5), scale=(0.9, 1.1), translate_percent=(-0.05, 0.05), p=1.0),
    ],
    ids=["rotate5", "rotate12", "affine"],
)
def test_affine_keeps_dots(dots, op):
    img, lm = dots
    aug = A.Compose([op], keypoint_params=KP, seed=0)
    for seed in range(3):
        out, kp = apply_augmentation(aug, img, lm, seed)
        assert not np.allclose(kp, lm)
        assert_on_dots(out, kp)


def test_albumentations_flip_convention_matches_ours(dots):
    img, lm = dots
    out = A.Compose([A.HorizontalFlip(p=1.0)], keypoint_params=KP)(image=img, keypoints=lm)
    kp = np.asarray(out["keypoints"])[:, :2]
    np.testing.assert_allclose(kp[:, 0], img.shape[1] - 1 - lm[:, 0])
    assert_on_dots(out["image"], kp, tol=1e-6)


def test_our_flip_reorders_and_keeps_dots(dots):
    img, lm = dots
    out, lm_f, _ = hflip_sample(img, lm)
    # landmark k of the flipped sample sits on the dot of original landmark FLIP[k]
    assert_on_dots(out, lm_f, colours=PALETTE[IBUG68_FLIP], tol=1e-6)


@pytest.mark.parametrize(
    "op",
    [
        A.ColorJitter(0.3, 0.3, 0.3, 0.05, p=1.0),
        A.ToGray(num_output_channels=3, p=1.0),
        A.GaussianBlur(blur_limit=0, sigma_limit=(1.0, 1.5), p=1.0),
        A.ImageCompression(quality_range=(30, 40), p=1.0),
    ],
    ids=["color", "gray", "blur", "jpeg"],
)
def test_pixel_ops_do_not_move_landmarks(dots, op):
    img, lm = dots
    aug = A.Compose([op], keypoint_params=KP, seed=0)
    out, kp = apply_augmentation(aug, img, lm, 3)
    assert out.shape == img.shape and out.dtype == np.uint8
    assert not np.array_equal(out, img)
    np.testing.assert_allclose(kp, lm, atol=1e-4)


def test_full_pipeline_is_seeded_and_keeps_dots(dots):
    img, lm = dots
    cfg = AugmentConfig(color_p=0, gray_p=0, blur_p=0, jpeg_p=0, affine_p=1.0, rotate=8)
    aug = build_augmentation(cfg)
    a = apply_augmentation(aug, img, lm, 7)
    b = apply_augmentation(aug, img, lm, 7)
    c = apply_augmentation(aug, img, lm, 8)
    np.testing.assert_array_equal(a[0], b[0])
    np.testing.assert_array_equal(a[1], b[1])
    assert not np.allclose(a[1], c[1])
    assert_on_dots(*a)
    # the default (photometric + geometric) pipeline runs and keeps the point count
    out, kp = apply_augmentation(build_augmentation(AugmentConfig()), img, lm, 1)
    assert kp.shape == (68, 2) and out.shape == img.shape


def test_augment_config_rejects_unknown_keys():
    with pytest.raises(ValueError, match="rotation"):
        AugmentConfig.from_dict({"rotation": 5})
    assert build_augmentation(AugmentConfig(enabled=False)) is None


def test_flip_permutation_is_an_involution_swapping_the_eyes():
    np.testing.assert_array_equal(IBUG68_FLIP[IBUG68_FLIP], np.arange(68))
    assert set(IBUG68_FLIP[LEFT_EYE]) == set(RIGHT_EYE)
    assert set(IBUG68_FLIP[RIGHT_EYE]) == set(LEFT_EYE)
    assert IBUG68_FLIP[0] == 16 and IBUG68_FLIP[8] == 8 and IBUG68_FLIP[30] == 30


def test_vertex_mirror_twice_is_identity_and_maps_symmetric_shape():
    tpl = sym_template()
    v = np.random.default_rng(0).normal(size=tpl.vertices.shape)
    np.testing.assert_allclose(mirror_vertices(mirror_vertices(v, tpl.mirror), tpl.mirror), v)
    # a symmetric shape (the template itself) is its own mirror image
    np.testing.assert_allclose(mirror_vertices(tpl.vertices, tpl.mirror), tpl.vertices, atol=1e-12)
    # one vertex by hand: v'_0 = (-x, y, z) of v[mirror[0]]
    m = mirror_vertices(v, tpl.mirror)
    np.testing.assert_allclose(m[0], v[tpl.mirror[0]] * [-1, 1, 1])


def test_flip_sample_needs_a_mirror_for_meshes(dots):
    img, lm = dots
    with pytest.raises(ValueError, match="mirror"):
        hflip_sample(img, lm, np.zeros((25, 3)), None)
    tpl = sym_template()
    v = np.random.default_rng(1).normal(size=(25, 3))
    out, lm2, v2 = hflip_sample(*hflip_sample(img, lm, v, tpl.mirror), tpl.mirror)
    np.testing.assert_array_equal(out, img)
    np.testing.assert_allclose(lm2, lm)
    np.testing.assert_allclose(v2, v)


def test_tensor_round_trip():
    img = np.random.default_rng(0).integers(0, 255, (10, 12, 3), dtype=np.uint8)
    t = to_tensor(img)
    assert t.shape == (3, 10, 12) and t.dtype == torch.float32
    assert abs(float(t.mean())) < 1.0
    np.testing.assert_array_equal(to_image(t), img)
    mean, std = np.array([0.485, 0.456, 0.406]), np.array([0.229, 0.224, 0.225])  # ImageNet's, by hand
    want = ((img / 255.0 - mean) / std).transpose(2, 0, 1)
    np.testing.assert_allclose(t.numpy(), want, atol=1e-5, rtol=0)
    np.testing.assert_allclose(to_tensor(img[:, ::-1]).numpy(), want[:, :, ::-1], atol=1e-5, rtol=0)  # a view
    with pytest.raises(ValueError, match=r"\(H, W, 3\)"):
        to_tensor(np.zeros((4, 4, 4), np.uint8))


def test_occluders_are_seeded_flat_rectangles_that_keep_the_labels():
    """augment.erase_p: 1-3 rectangles of one colour each, sides within the range; labels untouched."""
    size = 100
    img = np.full((size, size, 3), 128, np.uint8)
    lm = np.stack(np.meshgrid(np.linspace(10, 90, 17), np.linspace(20, 80, 4)), -1).reshape(-1, 2)[:68]
    cfg = AugmentConfig.from_dict({"affine_p": 0, "color_p": 0, "gray_p": 0, "blur_p": 0, "jpeg_p": 0,
                                   "erase_p": 1.0, "erase_holes": [1, 3], "erase_size": [0.1, 0.3]})
    aug = build_augmentation(cfg)
    seen = set()
    for seed in range(12):
        out, kp = apply_augmentation(aug, img, lm, seed)
        np.testing.assert_array_equal(kp, lm)
        np.testing.assert_array_equal(out, apply_augmentation(aug, img, lm, seed)[0])
        changed = (out != 128).any(axis=2)
        assert changed.any()
        ys, xs = np.nonzero(changed)
        # the union's bounding box is at most 3 holes wide, each at most 30 % of the side
        assert 0.1 * size - 1 <= np.ptp(ys) + 1 and 0.1 * size - 1 <= np.ptp(xs) + 1
        assert changed.mean() <= 3 * 0.3 ** 2 + 1e-9
        colours = {tuple(c) for c in out[changed]}
        assert 1 <= len(colours) <= 3  # one flat colour per hole
        seen.add(changed.sum())
    assert len(seen) > 3  # the holes vary from seed to seed


@pytest.mark.parametrize("bad", [{"erase_p": 1.5}, {"erase_holes": [0, 2]}, {"erase_holes": [3, 1]}, {"erase_holes": [1.5, 3]}, {"erase_holes": [1, float("nan")]},
                                 {"erase_size": [0.0, 0.2]}, {"erase_size": [0.2, 1.0]}])
def test_occluder_settings_are_checked(bad):
    with pytest.raises(ValueError, match="erase"):
        AugmentConfig.from_dict(bad)
