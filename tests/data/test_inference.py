"""The inference helper: one image + a box or landmarks -> the network input and its crop."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from PIL import Image

from cariface.data import prepare_image, read_vertices, uncrop_landmarks
from cariface.data.transforms import to_image


def test_prepare_image_from_box_landmarks_and_path(tmp_path):
    rng = np.random.default_rng(0)
    img = rng.integers(0, 255, (300, 400, 3), dtype=np.uint8)
    out = prepare_image(img, box_xyxy=[100, 50, 220, 200])
    assert out["image"].shape == (1, 3, 224, 224) and out["image"].dtype == torch.float32
    # square of side 1.2 * 150 centred on the box centre (160, 125)
    np.testing.assert_allclose(out["crop"][0].numpy(), [160 - 90, 125 - 90, 180, 224 / 180], rtol=1e-6)
    # the crop centre maps back to the box centre
    back = uncrop_landmarks(torch.full((1, 1, 2), 111.5), out["crop"])
    torch.testing.assert_close(back[0, 0], torch.tensor([160.0, 125.0]))
    np.testing.assert_array_equal(to_image(out["image"][0]), out["crop_image"])
    lm = rng.uniform([150, 100], [250, 220], (68, 2))
    by_lm = prepare_image(img, landmarks=lm, image_size=128)
    assert by_lm["image"].shape == (1, 3, 128, 128)
    Image.fromarray(img[..., 0]).save(tmp_path / "g.png")
    whole = prepare_image(tmp_path / "g.png")
    assert whole["crop_image"].shape == (224, 224, 3)
    np.testing.assert_allclose(whole["crop"][0].numpy(), [-0.5, -50.5, 400, 224 / 400], rtol=1e-6)
    with pytest.raises(ValueError, match="image"):
        prepare_image(np.zeros((5, 5, 4), np.float32))


def test_obj_vertex_files(tmp_path):
    from cariface.geometry.template import write_obj

    v = np.random.default_rng(0).normal(size=(7, 3))
    write_obj(tmp_path / "m.obj", v, np.array([[0, 1, 2], [2, 3, 4]]))
    np.testing.assert_allclose(read_vertices(tmp_path / "m.obj", 7), v, atol=1e-6)
    with pytest.raises(ValueError, match="m.obj"):
        read_vertices(tmp_path / "m.obj", 8)


def test_crop_change_is_the_centre_shift_or_the_log_size_change():
    from cariface.data.crop import crop_change, make_crop

    a = make_crop(100.0, 50.0, 80.0, 64)
    assert crop_change(a, a) == 0.0
    np.testing.assert_allclose(crop_change(a, make_crop(104.0, 50.0, 80.0, 64)), 4 / 80)
    np.testing.assert_allclose(crop_change(a, make_crop(100.0, 49.0, 88.0, 64)), np.log(1.1))
    both = crop_change(np.stack([a, a]), np.stack([make_crop(100.0, 58.0, 80.0, 64), a]))
    np.testing.assert_allclose(both, [0.1, 0.0])


def test_refine_stops_an_image_once_its_crop_stops_moving():
    """Three pictures: one whose model is exact (its crop is still after one refinement), one whose
    model always puts the face 5 % of the crop off-centre (it never settles), one without refinement."""
    from cariface.data.crop import crop_landmarks, make_crop
    from cariface.data.inference import refine
    from cariface.data.transforms import IMAGENET_MEAN, IMAGENET_STD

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
        return {"landmarks": torch.as_tensor(np.stack(out))}

    net = run(torch.stack([torch.zeros(3, S, S) + (v - IMAGENET_MEAN[0] * 255) / (IMAGENET_STD[0] * 255)
                           for v in (0.0, 120.0, 240.0)]))
    seen = []
    crops, net, used = refine(images, crops, net, [6, 6, 1], run, S, 1.2, "replicate", None, tol=0.01,
                              on_pass=lambda p, ids, cs: seen.append((p, list(ids))))
    assert used == [2, 6, 1]
    assert seen == [(1, [0, 1]), (2, [1]), (3, [1]), (4, [1]), (5, [1])]
    # the exact picture's crop is the training rule around its true landmarks
    from cariface.data.crop import square_from_landmarks

    np.testing.assert_allclose(crops[0], make_crop(*square_from_landmarks(truth, 1.2), S))
    assert calls == [3, 2, 1, 1, 1, 1]
    # without a tolerance every allowed pass runs
    crops2 = [make_crop(80.0, 110.0, 70.0, S) for _ in images]
    crops[:] = crops2  # `run` reads the list refine updates
    calls.clear()
    _, _, used = refine(images, crops, {k: v.clone() for k, v in net.items()}, [6, 6, 1], run, S, 1.2,
                        "replicate", None, tol=None)
    assert used == [6, 6, 1]
