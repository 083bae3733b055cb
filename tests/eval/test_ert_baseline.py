"""dlib ERT baseline on tiny synthetic images: it must beat the box-fitted mean shape."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("dlib")

from cariface.eval.baselines import landmark_boxes, mean_landmarks_baseline  # noqa: E402
from cariface.model.baselines.ert_predictor import ERTBaseline  # noqa: E402
from cariface.eval.metrics import landmark_errors  # noqa: E402


def _world(n: int, seed: int):
    """Images of 68 bright dots; the 'mouth' (48-67) slides up or down inside a fixed outline."""
    rng = np.random.default_rng(seed)
    t = np.linspace(0, 2 * np.pi, 48, endpoint=False)
    outline = np.stack([0.5 + 0.45 * np.cos(t), 0.5 + 0.45 * np.sin(t)], 1)
    mouth = np.stack([0.5 + 0.2 * np.cos(t[:20] * 2.4), 0.45 + 0.05 * np.sin(t[:20] * 2.4)], 1)
    yy, xx = np.mgrid[0:96, 0:96]
    images, lms = [], []
    for _ in range(n):
        shift = rng.uniform(-0.25, 0.25)
        unit = np.concatenate([outline, mouth + [0.0, shift]])
        scale, off = rng.uniform(50, 70), rng.uniform(8, 30, size=2)
        lm = unit * scale + off
        img = rng.uniform(0, 40, size=(96, 96))
        for x, y in lm[48:]:
            img += 200 * np.exp(-((xx - x) ** 2 + (yy - y) ** 2) / 4.0)
        for x, y in lm[:48]:
            img += 120 * np.exp(-((xx - x) ** 2 + (yy - y) ** 2) / 4.0)
        images.append(np.repeat(np.clip(img, 0, 255).astype(np.uint8)[..., None], 3, axis=2))
        lms.append(lm)
    return np.stack(images), np.stack(lms)


def test_ert_beats_the_mean_shape_and_round_trips(tmp_path):
    train_img, train_lm = _world(40, seed=0)
    test_img, test_lm = _world(10, seed=1)
    ert = ERTBaseline.train(train_img, train_lm, cascade_depth=6, num_trees_per_cascade_level=40,
                            tree_depth=3, oversampling_amount=5, feature_pool_size=200, num_test_splits=10)
    pred = ert.predict(test_img, landmark_boxes(test_lm))
    assert pred.shape == (10, 68, 2)
    ert_err = landmark_errors(pred, test_lm)["mean_px"].mean()
    base_err = landmark_errors(mean_landmarks_baseline(train_lm, test_lm), test_lm)["mean_px"].mean()
    assert ert_err < 0.6 * base_err, (ert_err, base_err)

    path = ert.save(tmp_path / "ert.dat")
    again = ERTBaseline.load(path)
    np.testing.assert_array_equal(again.predict(test_img, landmark_boxes(test_lm)), pred)


def test_ert_rejects_bad_input(tmp_path):
    img, lm = _world(2, seed=2)
    with pytest.raises(ValueError, match=r"landmarks must have shape \(2, 68, 2\)"):
        ERTBaseline.train(img, lm[:, :60])
    with pytest.raises(ValueError, match="uint8"):
        ERTBaseline.train(img.astype(np.float32), lm)
    with pytest.raises(FileNotFoundError):
        ERTBaseline.load(tmp_path / "none.dat")
    (tmp_path / "junk.dat").write_bytes(b"not a model")
    with pytest.raises(ValueError, match="junk.dat"):
        ERTBaseline.load(tmp_path / "junk.dat")
