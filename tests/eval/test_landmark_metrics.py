"""Landmark/mesh metrics against hand-computed values and the CaricatureFace reference figures."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from tests.conftest import reference_dir
from cariface.eval.metrics import (
    auc,
    ced,
    failure_rate,
    landmark_errors,
    normalisers,
    summarize,
    vertex_rmse,
)

def _reference_dir() -> Path:
    return reference_dir() / "testset"


def _toy_face(n: int = 3, seed: int = 0) -> np.ndarray:
    """(n, 68, 2) random landmark sets with eye corners placed on purpose."""
    rng = np.random.default_rng(seed)
    lm = rng.uniform(20, 180, size=(n, 68, 2))
    lm[:, 36] = [60.0, 100.0]
    lm[:, 45] = [140.0, 100.0]  # inter-ocular distance 80
    return lm


def test_offset_prediction_gives_hand_computed_errors():
    gt = _toy_face()
    pred = gt + np.array([3.0, 4.0])
    out = landmark_errors(pred, gt)
    assert set(out) == {"mean_px", "nme_ipn", "nme_iod", "nme_diag"}
    np.testing.assert_allclose(out["mean_px"], 5.0)
    np.testing.assert_allclose(out["nme_iod"], 5.0 / 80.0)
    norms = normalisers(gt)
    ipn = np.linalg.norm(gt[:, 36:42].mean(1) - gt[:, 42:48].mean(1), axis=1)
    diag = np.hypot(*(gt.max(1) - gt.min(1)).T)
    np.testing.assert_allclose(norms["ipn"], ipn)
    np.testing.assert_allclose(out["nme_ipn"], 5.0 / ipn)
    np.testing.assert_allclose(out["nme_diag"], 5.0 / diag)
    assert all(v.dtype == np.float64 and v.shape == (3,) for v in out.values())


def test_unit_box_diagonal_and_pupils_by_hand():
    # every point at the box corners/eye centroids chosen so the normalisers are exact
    gt = np.zeros((1, 68, 2))
    gt[0, :, :] = [10.0, 10.0]
    gt[0, 0] = [40.0, 50.0]  # box 30 x 40 -> diagonal 50
    gt[0, 36:42] = [12.0, 10.0]
    gt[0, 42:48] = [24.0, 15.0]  # pupil distance 13; 36-45 distance also 13
    pred = gt.copy()
    pred[0, 0] += [6.8, 0.0]  # one point off by 6.8 -> mean 0.1
    out = landmark_errors(pred, gt)
    np.testing.assert_allclose(out["mean_px"], [0.1])
    np.testing.assert_allclose(out["nme_diag"], [0.1 / 50.0])
    np.testing.assert_allclose(out["nme_ipn"], [0.1 / 13.0])
    np.testing.assert_allclose(out["nme_iod"], [0.1 / 13.0])


def test_torch_float32_input_gives_numpy_float64():
    gt = _toy_face()
    out = landmark_errors(torch.tensor(gt + 1.0, dtype=torch.float32), torch.tensor(gt, dtype=torch.float32))
    assert isinstance(out["mean_px"], np.ndarray) and out["mean_px"].dtype == np.float64
    np.testing.assert_allclose(out["mean_px"], np.sqrt(2.0), rtol=1e-6)
    half = landmark_errors(torch.tensor(gt + 1.0, dtype=torch.bfloat16), torch.tensor(gt, dtype=torch.bfloat16))
    assert half["mean_px"].shape == (3,) and np.isfinite(half["mean_px"]).all()


@pytest.mark.parametrize("shape", [(68, 2), (2, 67, 2), (2, 68, 3), (136,)])
def test_bad_shapes_are_named(shape):
    with pytest.raises(ValueError, match=r"\(N, 68, 2\)"):
        landmark_errors(np.zeros(shape), np.zeros(shape))


def test_mismatched_batch_nan_and_zero_normaliser_raise():
    gt = _toy_face(3)
    with pytest.raises(ValueError, match="same number"):
        landmark_errors(gt[:2], gt)
    bad = gt.copy()
    bad[1, 5, 0] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        landmark_errors(gt, bad)
    collapsed = gt.copy()
    collapsed[2, 45] = collapsed[2, 36]
    with pytest.raises(ValueError, match="image index 2"):
        landmark_errors(gt, collapsed)


def test_nan_prediction_propagates_and_counts_as_failure():
    gt = _toy_face(2)
    pred = gt.copy()
    pred[1, 0] = np.nan
    out = landmark_errors(pred, gt)
    assert out["mean_px"][0] == 0.0 and np.isnan(out["mean_px"][1])
    assert failure_rate(out["nme_iod"], 0.08) == 0.5
    assert auc(out["nme_iod"], 0.08) == 0.5


def test_reference_figures_of_the_caricatureface_release():
    ref = _reference_dir()
    if not (ref / "test.txt").is_file():
        pytest.skip(f"shared reference data not found at {ref}")
    names = (ref / "test.txt").read_text().split()
    assert len(names) == 5
    pred = np.stack([np.load(ref / "landmarks" / f"{n}_l.npy") for n in names])
    gt = np.stack([np.load(ref / "landmarks_gt" / f"{n}.jpg.npy") for n in names])
    s = summarize(landmark_errors(pred, gt))
    assert round(s["test/mean_px"], 3) == 6.429
    assert round(s["test/nme_ipn"], 5) == 0.11258
    assert round(s["test/nme_iod"], 5) == 0.07395
    assert round(s["test/nme_diag"], 5) == 0.02643
    assert s["test/num_images"] == 5


def test_vertex_rmse_by_hand_mask_and_centering():
    rng = np.random.default_rng(1)
    gt = rng.normal(size=(2, 10, 3))
    pred = gt.copy()
    pred[0, 0] += [3.0, 0.0, 4.0]  # one vertex 5 away: rmse sqrt(25/10)
    pred[1] += [1.0, 2.0, 2.0]  # a global offset of length 3
    np.testing.assert_allclose(vertex_rmse(pred, gt), [np.sqrt(2.5), 3.0])
    np.testing.assert_allclose(vertex_rmse(pred, gt, center=True)[1], 0.0, atol=1e-12)
    mask = np.zeros(10, bool)
    mask[:2] = True  # vertex 0 and 1: sqrt(25/2)
    np.testing.assert_allclose(vertex_rmse(pred, gt, mask=mask)[0], np.sqrt(12.5))
    np.testing.assert_allclose(vertex_rmse(torch.tensor(pred), torch.tensor(gt)), [np.sqrt(2.5), 3.0])
    with pytest.raises(ValueError, match=r"\(N, V, 3\)"):
        vertex_rmse(pred[..., :2], gt[..., :2])
    with pytest.raises(ValueError, match="mask"):
        vertex_rmse(pred, gt, mask=np.ones(9, bool))
    with pytest.raises(ValueError, match="no vertex"):
        vertex_rmse(pred, gt, mask=np.zeros(10, bool))


def test_ced_auc_and_failure_rate_on_hand_made_errors():
    errors = np.array([0.0, 0.02, 0.04, 0.06, 0.12])
    x, y = ced(errors, thresholds=[0.0, 0.02, 0.03, 0.06, 0.1, 0.2])
    np.testing.assert_allclose(y, [0.2, 0.4, 0.4, 0.8, 0.8, 1.0])
    # AUC@0.08 = mean(max(0, 1 - e/0.08)) = (1 + 0.75 + 0.5 + 0.25 + 0) / 5
    assert auc(errors, 0.08) == pytest.approx(0.5)
    assert failure_rate(errors, 0.08) == pytest.approx(0.2)
    assert failure_rate(errors, 0.06) == pytest.approx(0.2)  # "failed" means strictly above
    assert failure_rate(errors, 0.05) == pytest.approx(0.4)
    # the sampled curve's trapezoid area agrees with the exact AUC
    xs, ys = ced(errors, max_error=0.08, steps=80001)
    trapezoid = getattr(np, "trapezoid", None) or np.trapz  # numpy < 2 names it trapz
    assert trapezoid(ys, xs) / 0.08 == pytest.approx(auc(errors, 0.08), abs=1e-3)
    assert xs[0] == 0.0 and xs[-1] == pytest.approx(0.08)
    assert auc([0.0, 0.0], 0.1) == 1.0 and auc([0.5], 0.1) == 0.0
    with pytest.raises(ValueError, match="threshold"):
        auc(errors, 0.0)
    with pytest.raises(ValueError, match="1-D"):
        failure_rate(errors[None], 0.1)
    with pytest.raises(ValueError, match="non-negative"):
        ced([-1.0, 0.2])


def test_summarize_key_names_and_values():
    errs = {
        "mean_px": np.array([2.0, 4.0]),
        "nme_iod": np.array([0.05, 0.09]),
        "nme_ipn": np.array([0.07, 0.12]),
        "nme_diag": np.array([0.02, 0.04]),
        "vertex_rmse": np.array([0.1, 0.3]),
    }
    s = summarize(errs)
    assert s["test/mean_px"] == 3.0 and s["test/vertex_rmse"] == pytest.approx(0.2)
    assert s["test/nme_iod"] == pytest.approx(0.07)
    assert s["test/fr_nme_iod@0.08"] == 0.5 and s["test/fr_nme_iod@0.1"] == 0.0
    assert s["test/auc_nme_iod@0.1"] == pytest.approx((0.5 + 0.1) / 2)
    assert s["test/fr_nme_diag@0.03"] == 0.5
    assert "test/auc_mean_px@0.08" not in s and "test/fr_vertex_rmse@0.1" not in s
    expected = {"test/num_images"} | {f"test/{k}" for k in errs}
    expected |= {f"test/{m}_{k}@{t}" for m in ("auc", "fr") for k, ts in
                 (("nme_iod", ("0.08", "0.1")), ("nme_ipn", ("0.08", "0.1")), ("nme_diag", ("0.03", "0.05")))
                 for t in ts}
    assert set(s) == expected
    v = summarize(errs, prefix="val/", auc_threshold={"mean_px": 5}, failure_threshold=0.1)
    assert v["val/auc_mean_px@5"] == pytest.approx(np.mean([0.6, 0.2]))
    assert v["val/fr_nme_ipn@0.1"] == 0.5 and "val/fr_mean_px@0.1" not in v
    assert not any(k.startswith("val/auc_nme") for k in v)
    with pytest.raises(ValueError, match="non-empty"):
        summarize({})
