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
