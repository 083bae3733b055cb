"""The pipeline's floors on their own: face finding and its crop, refinement passes, the folder's bookkeeping."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from PIL import Image

from cariface.data.crop import crop_change, crop_landmarks, make_crop, square_from_landmarks, uncrop_landmarks
from cariface.data.transforms import IMAGENET_MEAN, IMAGENET_STD, to_image
from cariface.inference.faces import crop_tensor, find_face
from cariface.inference.images import as_rgb
from cariface.inference.refinement import refine
from cariface.model.net_output import NetOutput


def test_face_from_box_landmarks_and_whole_picture(tmp_path):
    rng = np.random.default_rng(0)
    img = rng.integers(0, 255, (300, 400, 3), dtype=np.uint8)
    face = find_face(img, 224, 1.2, box=[100, 50, 220, 200])
    assert face.source == "box" and face.info == {}
    np.testing.assert_array_equal(face.box, [100, 50, 220, 200])
    # square of side 1.2 * 150 centred on the box centre (160, 125)
    np.testing.assert_allclose(face.crop, [160 - 90, 125 - 90, 180, 224 / 180], rtol=1e-12)
    # the crop centre maps back to the box centre
    np.testing.assert_allclose(uncrop_landmarks(np.full((1, 2), 111.5), face.crop), [[160.0, 125.0]])
    x = crop_tensor(img, face.crop, 224)
    assert x.shape == (3, 224, 224) and x.dtype == torch.float32
    lm = rng.uniform([150, 100], [250, 220], (68, 2))
    by_lm = find_face(img, 128, 1.2, box=[0, 0, 10, 10], landmarks=lm)  # landmarks win over a box
    assert by_lm.source == "landmarks"
    np.testing.assert_allclose(by_lm.crop, make_crop(*square_from_landmarks(lm, 1.2), 128))
    np.testing.assert_array_equal(by_lm.box, np.r_[lm.min(0), lm.max(0)])
    Image.fromarray(img[..., 0]).save(tmp_path / "g.png")
    grey = as_rgb(tmp_path / "g.png")
    whole = find_face(grey, 224, 1.2)
    assert whole.source == "whole_image" and whole.box is None
    np.testing.assert_allclose(whole.crop, [-0.5, -50.5, 400, 224 / 400], rtol=1e-12)
    with pytest.raises(ValueError, match="image"):
        as_rgb(np.zeros((5, 5, 5), np.float32))
    with pytest.raises(ValueError, match="box"):
        find_face(img, 224, 1.2, box=[50, 10, 20, 80])


def test_crop_tensor_is_the_normalised_crop():
    img = np.random.default_rng(1).integers(0, 255, (60, 80, 3), dtype=np.uint8)
    crop = make_crop(39.5, 29.5, 32.0, 32)  # one crop pixel per picture pixel
    x = crop_tensor(img, crop, 32)
    np.testing.assert_array_equal(to_image(x), img[14:46, 24:56])
    want = (img[14:46, 24:56] / 255.0 - IMAGENET_MEAN) / IMAGENET_STD
    np.testing.assert_allclose(x.permute(1, 2, 0).numpy(), want, atol=1e-5)


def test_detector_box_goes_through_its_calibration():
    from cariface.detect import BoxCalibration

    class Fixed:
        name = "fixed"
        calibration = BoxCalibration(dx=0.1, dy=0.2, scale=1.5)

        def detect(self, rgb):
            return np.array([[20, 10, 60, 50, 0.7]], float)

    img = np.zeros((90, 120, 3), np.uint8)
    face = find_face(img, 32, 1.2, detector=Fixed())
    # box size 40: centre (40, 30) + (4, 8); landmark box side 60; crop side 1.2 x 60
    np.testing.assert_allclose(face.box, [14, 8, 74, 68])
    np.testing.assert_allclose(face.crop, make_crop(44, 38, 72, 32))
    assert face.source == "detector:fixed" and face.info["detector_score"] == pytest.approx(0.7)
    assert find_face(img, 32, 1.2, detector=Fixed(), crop_mode="full").source == "whole_image"


def test_crop_change_is_the_centre_shift_or_the_log_size_change():
    a = make_crop(100.0, 50.0, 80.0, 64)
    assert crop_change(a, a) == 0.0
    np.testing.assert_allclose(crop_change(a, make_crop(104.0, 50.0, 80.0, 64)), 4 / 80)
    np.testing.assert_allclose(crop_change(a, make_crop(100.0, 49.0, 88.0, 64)), np.log(1.1))
    both = crop_change(np.stack([a, a]), np.stack([make_crop(100.0, 58.0, 80.0, 64), a]))
    np.testing.assert_allclose(both, [0.1, 0.0])


def test_refine_stops_an_image_once_its_crop_stops_moving():
    """Three pictures: one whose model is exact (its crop is still after one refinement), one whose
    model always puts the face 5 % of the crop off-centre (it never settles), one without refinement."""
    S = 32
    rng = np.random.default_rng(0)
    shape = rng.uniform(-20, 20, (68, 2))
    truth = shape + [100.0, 90.0]
    images = [np.full((200, 200, 3), v, np.uint8) for v in (0, 120, 240)]
    crops = [make_crop(80.0, 110.0, 70.0, S) for _ in images]
    calls = []

    def run(x):
        # which picture a crop shows, from its flat grey level (the images are constant)
        level = (x[:, 0].mean((1, 2)) * IMAGENET_STD[0] + IMAGENET_MEAN[0]) * 255
        out = []
        for v in level.tolist():
            i = int(round(v / 120))
            if i == 0:
                out.append(crop_landmarks(truth, crops[0]))
            else:
                centred = shape * crops[i][3] + S / 2 - 0.5
                out.append(centred + 0.05 * S)  # off by 5 % of the crop side, whatever the crop
        calls.append(len(out))
        lm = torch.as_tensor(np.stack(out))
        return NetOutput(landmarks=lm, code=lm.reshape(len(out), -1)[:, :3].clone())

    first = [torch.zeros(3, S, S) + (v - IMAGENET_MEAN[0] * 255) / (IMAGENET_STD[0] * 255) for v in (0.0, 120.0, 240.0)]
    net = run(torch.stack(first))
    seen, inputs = [], list(first)
    crops, out, used = refine(images, crops, net, [6, 6, 1], run, S, 1.2, "replicate", None, tol=0.01,
                              on_pass=lambda p, ids, cs: seen.append((p, list(ids))), inputs=inputs)
    assert used == [2, 6, 1]
    assert seen == [(1, [0, 1]), (2, [1]), (3, [1]), (4, [1]), (5, [1])]
    # the exact picture's crop is the training rule around its true landmarks
    np.testing.assert_allclose(crops[0], make_crop(*square_from_landmarks(truth, 1.2), S))
    assert calls == [3, 2, 1, 1, 1, 1]
    # every field follows its picture's last pass; the picture without refinement keeps its first input
    assert out.vertices is None and torch.equal(out.code, out.landmarks.reshape(3, -1)[:, :3])
    assert inputs[2] is first[2] and inputs[0] is not first[0] and inputs[0].shape == (3, S, S)
    # without a tolerance every allowed pass runs
    crops2 = [make_crop(80.0, 110.0, 70.0, S) for _ in images]
    crops[:] = crops2  # `run` reads the list refine updates
    calls.clear()
    _, _, used = refine(images, crops, net, [6, 6, 1], run, S, 1.2, "replicate", None, tol=None)
    assert used == [6, 6, 1]
