"""BlazeFace: anchors, box decoding and merging against hand-computed values; the real model on
synthetic caricatures under known transforms; bad weights; the development caricatures."""

from __future__ import annotations

import numpy as np
import pytest

from cariface.detect.blazeface import anchor_centres, decode_boxes, weighted_nms


def test_anchor_layout():
    a = anchor_centres()
    assert a.shape == (896, 2)
    # 16 x 16 cells x 2 slots, then 8 x 8 cells x 6 slots; row-major cells, slots repeated
    np.testing.assert_allclose(a[0], a[1])
    np.testing.assert_allclose(a[0], [1 / 32, 1 / 32])
    np.testing.assert_allclose(a[2], [3 / 32, 1 / 32])  # the next cell is to the right
    np.testing.assert_allclose(a[32], [1 / 32, 3 / 32])  # a row of 16 cells later, one row down
    np.testing.assert_allclose(a[512:518], np.tile([1 / 16, 1 / 16], (6, 1)))
    np.testing.assert_allclose(a[-1], [15 / 16, 15 / 16])


def test_decode_and_weighted_merge_by_hand():
    anchors = np.array([[0.5, 0.5], [0.25, 0.75]])
    reg = np.zeros((2, 16))
    reg[0, :4] = [12.8, -6.4, 32.0, 64.0]  # centre moved by (0.1, -0.05) of the side; 0.25 x 0.5 of it
    reg[1, 2:4] = [25.6, 25.6]
    np.testing.assert_allclose(decode_boxes(reg, anchors), [[0.475, 0.2, 0.725, 0.7], [0.15, 0.65, 0.35, 0.85]])
    boxes = np.array([[0, 0, 10, 10], [1, 0, 11, 10], [50, 50, 60, 60], [0, 0, 10, 10.0]])
    scores = np.array([0.6, 0.9, 0.7, 0.2])
    got = weighted_nms(boxes, scores, threshold=0.5, iou=0.3)
    # best box (score 0.9) takes the one overlapping it (IoU 9/11); the far box stays alone; 0.2 is below threshold
    merged_x0 = (0.9 * 1 + 0.6 * 0) / 1.5
    np.testing.assert_allclose(got, [[merged_x0, 0, merged_x0 + 10, 10, 0.9], [50, 50, 60, 60, 0.7]])
    assert weighted_nms(boxes, scores, threshold=0.95).shape == (0, 5)


@pytest.fixture(scope="module")
def blazeface():
    pytest.importorskip("ai_edge_litert")
    from cariface.detect import make_detector

    return make_detector("blazeface")


@pytest.fixture(scope="module")
def synthetic_set(face_model, tmp_path_factory):
    """A release-layout folder of 8 labelled 128 px synthetic caricatures."""
    from cariface.synth.dataset import generate_dataset

    return generate_dataset(tmp_path_factory.mktemp("bf") / "syn", 8, seed=0, progress=False, face_model=face_model,
                            image_size=128, test_fraction=0.0)


@pytest.fixture(scope="module")
def synthetic_faces(synthetic_set):
    """The synthetic caricatures as (rgb, landmarks) pairs."""
    from cariface.data.formats import read_image, read_release

    recs, _ = read_release(synthetic_set, "train")
    return [(read_image(r.image_path), np.asarray(r.landmarks, float)) for r in recs]


def _centre_size(box):
    return np.array([(box[0] + box[2]) / 2, (box[1] + box[3]) / 2]), max(box[2] - box[0], box[3] - box[1])


def test_blazeface_finds_synthetic_faces_and_follows_known_transforms(blazeface, synthetic_faces):
    import cv2

    found = 0
    for rgb, lm in synthetic_faces:
        boxes = blazeface.detect(rgb)
        if not len(boxes):
            continue
        found += 1
        assert boxes.shape[1] == 5 and (np.diff(boxes[:, 4]) <= 0).all()  # best first
        c, s = _centre_size(boxes[0])
        lm_box = blazeface.calibration.landmark_box(boxes[0, :4])
        lc, ls = _centre_size(np.r_[lm.min(0), lm.max(0)])
        assert np.abs(_centre_size(lm_box)[0] - lc).max() < 0.25 * ls and 0.7 < _centre_size(lm_box)[1] / ls < 1.4
        # mirrored picture: the box is mirrored (the network is not exactly symmetric: a few % of the box)
        w = rgb.shape[1]
        m = blazeface.detect(np.ascontiguousarray(rgb[:, ::-1]))
        assert len(m)
        mc, ms = _centre_size(m[0])
        assert abs(mc[0] - (w - 1 - c[0])) < 0.06 * s and abs(mc[1] - c[1]) < 0.06 * s and abs(ms / s - 1) < 0.15
        # the same picture twice as large: the same box in twice the pixels (pixel centres at integers)
        big = blazeface.detect(cv2.resize(rgb, None, fx=2, fy=2, interpolation=cv2.INTER_CUBIC))
        assert len(big)
        bc, bs = _centre_size(big[0])
        np.testing.assert_allclose(bc, 2 * c + 0.5, atol=0.06 * s * 2)
        assert abs(bs / (2 * s) - 1) < 0.12
        # placed into a wider, darker canvas: the letterbox is undone, the box moves with the picture
        canvas = np.full((rgb.shape[0], w + 48, 3), 40, np.uint8)
        canvas[:, 32:32 + w] = rgb
        moved = blazeface.detect(canvas)
        assert len(moved)
        vc, vs = _centre_size(moved[0])
        np.testing.assert_allclose(vc, c + [32, 0], atol=0.1 * s)
        assert abs(vs / s - 1) < 0.25
    assert found >= 6  # 8 of 8 here; 278 of 300 in the calibration run (docs/predict.md)


def test_the_calibration_command_refits_the_shipped_blazeface_calibration(blazeface, synthetic_set, tmp_path):
    import json

    from hydra import compose, initialize_config_module
    from hydra.core.global_hydra import GlobalHydra

    from cariface.detect.blazeface import BLAZEFACE_CALIBRATION
    from cariface.detect.calibrate_on_synthetic import run

    GlobalHydra.instance().clear()
    with initialize_config_module("cariface.conf", version_base="1.3"):
        cfg = compose("calibrate_on_synthetic", overrides=[f"root={synthetic_set}", "detector=blazeface", "num=8",
                                                           "upscale=2", f"out={tmp_path / 'cal.json'}"])
    got = run(cfg)
    assert got["images"] == 8 and got["found"] >= 6 and json.loads((tmp_path / "cal.json").read_text()) == got
    # the shipped numbers come from 278 such faces of another set (same renderer, same 2x enlargement)
    cal = got["calibration"]
    assert abs(cal["dx"] - BLAZEFACE_CALIBRATION.dx) < 0.05 and abs(cal["dy"] - BLAZEFACE_CALIBRATION.dy) < 0.06
    assert abs(cal["scale"] / BLAZEFACE_CALIBRATION.scale - 1) < 0.1 and cal["fitted_on"] == got["found"]


def test_blazeface_on_blank_bad_input_and_bad_weights(blazeface, tmp_path, monkeypatch):
    from cariface.detect import make_detector

    assert blazeface.detect(np.full((100, 140, 3), 128, np.uint8)).shape == (0, 5)
    with pytest.raises(ValueError, match="uint8"):
        blazeface.detect(np.zeros((10, 10, 3), np.float32))
    bad = tmp_path / "bad.tflite"
    bad.write_bytes(b"not a flatbuffer")
    with pytest.raises(ValueError, match="bad.tflite"):
        make_detector("blazeface", model=bad)
    with pytest.raises(FileNotFoundError, match="absent.tflite"):
        make_detector("blazeface", model=tmp_path / "absent.tflite")
    with pytest.raises(ValueError, match="threshold"):
        make_detector("blazeface", threshold=1.5)
    # a chain whose BlazeFace weights are missing runs without that stage and says why
    monkeypatch.setenv("CARIFACE_BLAZEFACE_MODEL", str(tmp_path / "gone.tflite"))
    monkeypatch.setenv("CARIFACE_MMOD_MODEL", str(tmp_path / "absent.dat"))
    pytest.importorskip("dlib")
    chain = make_detector("accurate")
    assert [s.name for s in chain.stages] == ["dlib_hog", "dlib_hog_retry"]
    assert "gone.tflite" in chain.skipped["blazeface"] and "absent.dat" in chain.skipped["dlib_mmod"]


def test_blazeface_puts_a_box_on_every_development_caricature(blazeface):
    """The measured claim of docs/predict.md: all 25 faces found, each best box holding the landmarks' centre."""
    from tests.conftest import shared_dir

    from cariface.data.formats import read_caricature_data, read_image

    ref = shared_dir() / "reference/caricature_data_dev"
    if not (ref / "24.jpg").is_file():
        pytest.skip("../shared reference caricatures absent")
    recs, _ = read_caricature_data(ref, "all")
    assert len(recs) == 25
    for r in recs:
        boxes = blazeface.detect(read_image(r.image_path))
        assert len(boxes), r.image_path
        lm = np.asarray(r.landmarks, float)
        c = (lm.min(0) + lm.max(0)) / 2
        x0, y0, x1, y1 = boxes[0, :4]
        assert x0 < c[0] < x1 and y0 < c[1] < y1, r.image_path
