"""Box-fitted shape baselines: exact recovery when the ground truth is the shape itself."""

from __future__ import annotations

import numpy as np
import pytest

from cariface.eval.baselines import (
    fit_to_boxes,
    landmark_boxes,
    mean_landmarks_baseline,
    mean_shape_baseline,
    normalize_to_box,
)
from cariface.eval.metrics import landmark_errors


def _template_landmarks(seed: int = 0) -> np.ndarray:
    """(68, 3) toy 3D landmarks, y up: chin (8) lowest, brows (17-26) highest."""
    rng = np.random.default_rng(seed)
    lm = rng.uniform(-0.3, 0.3, size=(68, 3))
    lm[17:27, 1] = rng.uniform(0.35, 0.45, size=10)
    lm[8] = [0.0, -0.6, 0.2]
    return lm


def test_mean_shape_baseline_recovers_an_axis_scaled_frontal_view():
    lm3 = _template_landmarks()
    xy = np.stack([lm3[:, 0], -lm3[:, 1]], axis=1)  # image orientation: y down
    scales = np.array([[200.0, 260.0], [90.0, 90.0]])
    shifts = np.array([[112.0, 100.0], [40.0, 150.0]])
    gt = xy[None] * scales[:, None] + shifts[:, None]
    pred = mean_shape_baseline(lm3, gt)
    np.testing.assert_allclose(pred, gt, atol=1e-9)
    np.testing.assert_allclose(landmark_boxes(pred), landmark_boxes(gt), atol=1e-9)
    # the y flip: the chin is the lowest template point and must land at the bottom of the box
    assert np.argmax(pred[0, :, 1]) == 8
    assert landmark_errors(pred, gt)["mean_px"].max() < 1e-9


def test_mean_shape_baseline_fills_the_gt_box_for_any_gt():
    rng = np.random.default_rng(3)
    gt = rng.uniform(10, 200, size=(4, 68, 2))
    pred = mean_shape_baseline(_template_landmarks(), gt)
    assert pred.shape == (4, 68, 2)
    np.testing.assert_allclose(landmark_boxes(pred), landmark_boxes(gt), atol=1e-9)


def test_mean_landmarks_baseline_averages_box_normalised_training_shapes():
    rng = np.random.default_rng(4)
    unit_a = normalize_to_box(rng.uniform(0, 1, size=(1, 68, 2)))[0]
    unit_b = normalize_to_box(rng.uniform(0, 1, size=(1, 68, 2)))[0]
    boxes = np.array([[0, 0, 50, 80], [30, 20, 230, 120], [5, 5, 15, 25]], float)
    train = np.concatenate([fit_to_boxes(unit_a, boxes), fit_to_boxes(unit_b, boxes)])
    test_box = np.array([[10.0, 40.0, 110.0, 190.0]])
    gt = fit_to_boxes(rng.uniform(0, 1, size=(68, 2)), test_box)
    pred = mean_landmarks_baseline(train, gt)
    expected = fit_to_boxes((unit_a + unit_b) / 2, test_box)
    np.testing.assert_allclose(pred, expected, atol=1e-9)
    # a training set of one repeated shape is reproduced exactly in the test box
    same = mean_landmarks_baseline(fit_to_boxes(unit_a, boxes), fit_to_boxes(unit_a, test_box))
    np.testing.assert_allclose(same, fit_to_boxes(unit_a, test_box), atol=1e-9)


def test_baselines_reject_bad_input():
    with pytest.raises(ValueError, match=r"\(68, 3\)"):
        mean_shape_baseline(np.zeros((68, 2)), np.zeros((1, 68, 2)))
    with pytest.raises(ValueError, match=r"gt must have shape \(N, 68, 2\)"):
        mean_shape_baseline(_template_landmarks(), np.zeros((68, 2)))
    flat = np.zeros((2, 68, 2))
    flat[:, :, 0] = np.arange(68)  # zero height
    with pytest.raises(ValueError, match="zero width or height at index 0"):
        mean_landmarks_baseline(flat, flat)
    nan = np.ones((1, 68, 2))
    nan[0, 3, 1] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        mean_shape_baseline(_template_landmarks(), nan)
