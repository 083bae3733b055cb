"""Crop arithmetic checked by hand (pixel centres at integers)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from cariface.data.crop import (
    crop_from_box,
    crop_from_landmarks,
    crop_full_image,
    crop_landmarks,
    crop_matrix,
    make_crop,
    square_from_landmarks,
    uncrop_landmarks,
    warp_crop,
)


def box_landmarks(x0, y0, x1, y1):
    """68 points whose bounding box is [x0, x1] x [y0, y1]."""
    rng = np.random.default_rng(0)
    lm = rng.uniform([x0, y0], [x1, y1], (68, 2))
    lm[0], lm[1] = (x0, y0), (x1, y1)
    return lm


def test_square_and_origin_by_hand():
    # Box 100..200 x 50..130: larger side 100 -> side 120, centre (150, 90).
    lm = box_landmarks(100, 50, 200, 130)
    cx, cy, side = square_from_landmarks(lm, 1.2)
    assert (cx, cy, side) == pytest.approx((150.0, 90.0, 120.0))
    crop = make_crop(cx, cy, side, 224)
    np.testing.assert_allclose(crop, [90.0, 30.0, 120.0, 224 / 120])
    # The box centre lands on the crop centre (223 / 2), the square's edge on -0.5.
    pts = np.array([[150.0, 90.0], [90.0, 30.0], [210.0, 150.0], [100.0, 50.0]])
    out = crop_landmarks(pts, crop)
    np.testing.assert_allclose(out[0], [111.5, 111.5])
    np.testing.assert_allclose(out[1], [-0.5, -0.5])
    np.testing.assert_allclose(out[2], [223.5, 223.5])
    np.testing.assert_allclose(out[3], [10 * 224 / 120 - 0.5, 20 * 224 / 120 - 0.5])
    np.testing.assert_allclose(uncrop_landmarks(out, crop), pts, atol=1e-12)
    m = crop_matrix(crop)
    np.testing.assert_allclose(m @ np.array([150.0, 90.0, 1.0]), [111.5, 111.5])


def test_warp_pixels_follow_the_convention():
    # A ramp image whose value is the column index: with scale 1 and x0 = 9.5 the
    # crop pixel u sits exactly on original pixel 10 + u.
    img = np.tile(np.arange(100, dtype=np.uint8)[None, :, None], (80, 1, 3))
    img[..., 1] = np.arange(80, dtype=np.uint8)[:, None]  # green = row index
    crop = np.array([9.5, 4.5, 64.0, 1.0])
    out = warp_crop(img, crop, 64)
    np.testing.assert_array_equal(out[0, :, 0], np.arange(10, 74))
    np.testing.assert_array_equal(out[:, 0, 1], np.arange(5, 69))


def test_downscaled_crop_keeps_the_convention():
    # Linear ramp value = x / 4 on a 1000-px wide image; shrinking 1000 -> 224 uses
    # the pyramid path. Interior crop pixels must read the ramp at their original x.
    w, h = 1000, 600
    ramp = np.tile((np.arange(w) / 4.0)[None, :], (h, 1))
    img = np.repeat(np.round(ramp).astype(np.uint8)[..., None], 3, axis=2)
    crop = make_crop(499.5, 299.5, 800.0, 224)
    out = warp_crop(img, crop, 224).astype(float)
    u = np.arange(224)
    x = crop[0] + (u + 0.5) / crop[3]
    inner = slice(10, 214)
    np.testing.assert_allclose(out[112, inner, 0], (x / 4.0)[inner], atol=1.0)


def test_crop_from_landmarks_maps_landmarks_and_inverse():
    rng = np.random.default_rng(1)
    img = rng.integers(0, 255, (300, 400, 3), dtype=np.uint8)
    lm = box_landmarks(120, 80, 260, 240)
    crop_img, lm_c, crop = crop_from_landmarks(img, lm, 1.2, 224, jitter=0.05, rng=rng)
    assert crop_img.shape == (224, 224, 3)
    side = 1.2 * 160
    assert crop[2] == pytest.approx(side)
    # jitter at most 5% of the side from the box centre (190, 160)
    assert abs(crop[0] + side / 2 - 190) <= 0.05 * side + 1e-9
    assert abs(crop[1] + side / 2 - 160) <= 0.05 * side + 1e-9
    np.testing.assert_allclose(uncrop_landmarks(lm_c, crop), lm, atol=1e-9)
    # without jitter every landmark is well inside the crop (margin 0.1 / 1.2 of the side)
    _, lm_c0, _ = crop_from_landmarks(img, lm, 1.2, 224)
    assert lm_c0.min() > 224 * 0.08 - 0.5 and lm_c0.max() < 224 * 0.92


def test_uncrop_torch_batched():
    crop = torch.tensor([[90.0, 30.0, 120.0, 224 / 120], [0.0, 0.0, 224.0, 1.0]])
    lm = torch.full((2, 68, 2), 111.5)
    back = uncrop_landmarks(lm, crop)
    assert back.shape == (2, 68, 2)
    torch.testing.assert_close(back[0, 0], torch.tensor([150.0, 90.0]))
    torch.testing.assert_close(back[1, 0], torch.tensor([112.0, 112.0]))
    torch.testing.assert_close(crop_landmarks(back, crop), lm)


def test_crop_from_box_and_full_image():
    img = np.random.default_rng(0).integers(0, 255, (224, 224, 3), dtype=np.uint8)
    same, crop = crop_full_image(img)
    np.testing.assert_array_equal(same, img)
    np.testing.assert_allclose(crop, [-0.5, -0.5, 224, 1.0])
    out, crop = crop_from_box(img, [50, 60, 150, 140], scale=1.0, out_size=100)
    np.testing.assert_allclose(crop, [50.0, 50.0, 100.0, 1.0])
    assert out.shape == (100, 100, 3)
    with pytest.raises(ValueError, match="box_xyxy"):
        crop_from_box(img, [1, 2, 3])
    with pytest.raises(ValueError, match="side"):
        crop_from_box(img, [5, 5, 5, 5])


def _whole_image_pyramid_crop(image, crop, out_size, border):
    """The crop with every pyramid level of the whole image (how warp_crop worked before it cut a window)."""
    import cv2

    from cariface.data.crop import border_flag, crop_matrix

    m, src, factor = crop_matrix(crop), image, 1.0
    while float(crop[3]) * factor < 0.5 and min(src.shape[:2]) >= 4:
        src, factor = cv2.pyrDown(src), factor * 2.0
    m[:, :2] *= factor
    return cv2.warpAffine(src, m, (out_size, out_size), flags=cv2.INTER_LINEAR, borderMode=border_flag(border),
                          borderValue=(0, 0, 0))


@pytest.mark.parametrize("border", ["replicate", "constant", "reflect"])
def test_shrinking_crops_read_the_same_pixels_from_a_window_of_the_image(border):
    """warp_crop takes only the window of the image the crop needs down the Gaussian pyramid: same output."""
    import cv2

    rng = np.random.default_rng(7)
    for trial in range(40):
        h, w = (int(v) for v in rng.integers(24, 700, 2))
        img = rng.integers(0, 256, (h, w, 3), dtype=np.uint8)
        if trial % 2:
            img = cv2.GaussianBlur(img, (0, 0), 2)
        side = float(rng.uniform(8, 1.5 * max(h, w)))
        x0, y0 = float(rng.uniform(-0.5 * side, w - 0.5 * side)), float(rng.uniform(-0.5 * side, h - 0.5 * side))
        S = int(rng.choice([32, 64]))
        crop = np.array([x0, y0, side, S / side])
        np.testing.assert_array_equal(warp_crop(img, crop, S, border), _whole_image_pyramid_crop(img, crop, S, border),
                                      err_msg=f"{(h, w)} {crop}")
