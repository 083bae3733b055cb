"""Painting the picture around a face flat (cariface.data.context) and its training augmentation."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from cariface.data.context import FILL, mask_outside_landmarks, mask_outside_square, random_context_mask


def test_mask_keeps_exactly_the_pixels_whose_centres_lie_in_the_square():
    img = np.arange(10 * 12 * 3, dtype=np.uint8).reshape(10, 12, 3)
    out = mask_outside_square(img, cx=5.0, cy=4.5, side=5.0)  # x in [2.5, 7.5] -> 3..7; y in [2, 7] -> 2..7
    keep = np.zeros((10, 12), bool)
    keep[2:8, 3:8] = True
    np.testing.assert_array_equal(out[keep], img[keep])
    assert (out[~keep] == np.asarray(FILL, np.uint8)).all()
    assert img[0, 0].tolist() == [0, 1, 2]  # the input is left alone
    # a square covering the image changes nothing; one beside it paints everything
    assert mask_outside_square(img, 5.5, 4.5, 40.0) is img
    assert (mask_outside_square(img, 100.0, 100.0, 4.0) == np.asarray(FILL, np.uint8)).all()


def test_fill_is_the_imagenet_mean_so_the_network_sees_zeros():
    from cariface.data.transforms import to_tensor

    flat = np.empty((4, 4, 3), np.uint8)
    flat[:] = FILL
    assert torch.abs(to_tensor(flat)).max() < 0.01


def test_mask_from_landmarks_uses_the_crop_rule_square():
    lm = np.array([[20.0, 30.0], [40.0, 50.0]])  # box 20 x 20 centred (30, 40); keep 1.5 -> side 30
    img = np.full((80, 80, 3), 255, np.uint8)
    out = mask_outside_landmarks(img, lm, 1.5)
    rows = np.flatnonzero((out == 255).all(axis=2).any(axis=1))
    cols = np.flatnonzero((out == 255).all(axis=2).any(axis=0))
    assert (rows.min(), rows.max(), cols.min(), cols.max()) == (25, 55, 15, 45)


def test_bad_inputs_are_named():
    with pytest.raises(ValueError, match=r"\(H, W, 3\) image"):
        mask_outside_square(np.zeros((4, 4), np.uint8), 1, 1, 2)
    with pytest.raises(ValueError, match="side > 0"):
        mask_outside_square(np.zeros((4, 4, 3), np.uint8), 1, np.nan, 2)


def test_random_mask_is_seeded_and_never_hides_the_face_at_keep_one_or_more():
    lm = np.array([[30.0, 30.0], [60.0, 70.0]])
    img = np.full((100, 100, 3), 200, np.uint8)
    a = random_context_mask(img, lm, np.random.default_rng(3), (1.05, 1.3), 0.0)
    b = random_context_mask(img, lm, np.random.default_rng(3), (1.05, 1.3), 0.0)
    np.testing.assert_array_equal(a, b)
    assert (a[30:71, 30:61] == 200).all() and (a == np.asarray(FILL, np.uint8)).all(axis=2).any()


def test_augment_config_checks_the_context_options():
    from cariface.data.transforms import AugmentConfig

    cfg = AugmentConfig.from_dict({"context_p": 0.5, "context_keep": [1.0, 1.2]})
    assert cfg.context_keep == (1.0, 1.2)
    with pytest.raises(ValueError, match="context_keep"):
        AugmentConfig.from_dict({"context_keep": [1.3, 1.0]})
    with pytest.raises(ValueError, match="context_p"):
        AugmentConfig.from_dict({"context_p": 2.0})


def test_training_crops_get_the_flat_frame_and_the_other_augmentations_are_unchanged(tmp_path):
    from .helpers import write_release
    from .test_datamodule import make_dm

    root = write_release(tmp_path / "rel", num_vertices=25)
    plain = dict(enabled=True, affine_p=0.0, color_p=0.0, blur_p=0.0, jpeg_p=0.0, gray_p=0.0)

    def item(**ctx):
        dm = make_dm(root, image_size=64, crop_scale=1.6, crop_jitter=0.0, flip_prob=0.0, augment={**plain, **ctx})
        dm.setup("fit")
        return dm.train_set.load(0, seed=11)

    base, off, on = item(), item(context_p=0.0), item(context_p=1.0, context_keep=[1.0, 1.0], context_shift=0.0)
    torch.testing.assert_close(base["image"], off["image"])
    torch.testing.assert_close(base["landmarks"], on["landmarks"])
    from cariface.data.crop import square_from_landmarks

    cx, cy, side = square_from_landmarks(on["landmarks"].double().numpy(), 1.0)
    yy, xx = np.mgrid[0:64, 0:64]
    kept = (np.abs(xx - cx) <= side / 2) & (np.abs(yy - cy) <= side / 2)
    assert 0.2 < kept.mean() < 0.8  # the 1.6 crop has a margin to paint
    flat = (on["image"].abs().amax(0) < 0.01).numpy()  # the ImageNet mean
    assert flat[~kept].all()
    torch.testing.assert_close(on["image"][:, torch.from_numpy(kept)], base["image"][:, torch.from_numpy(kept)])
