"""The facade: files that read back, the posed mesh on the landmarks, batches, crops from the checkpoint's rule."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from cariface.data.crop import make_crop, square_from_box, square_from_landmarks

from .conftest import face_picture, tiny_checkpoint


@pytest.fixture(scope="module")
def predictor(tiny_ckpt):
    """The network's own mesh and landmarks: these tests check crops, passes and files; the mesh
    consistency step (the default) has its own tests below."""
    from cariface import Predictor

    return Predictor.from_checkpoint(tiny_ckpt, mesh_fit="network")


def test_posed_in_image_follows_camera_and_crop():
    from cariface.inference.prediction import posed_in_image

    # s = 2, no rotation, t = (10, 20) crop px; crop origin (5, 7), 0.5 crop px per image px
    v = np.array([[1.0, 1.0, 1.0], [0.0, 0.0, 0.0]])
    got = posed_in_image(v, np.array([2.0, 0, 0, 0, 10, 20]), np.array([5.0, 7.0, 100.0, 0.5]))
    # u = 10 + 2 = 12, v = 20 - 2 = 18 -> x = 5 + 12.5 / 0.5, y = 7 + 18.5 / 0.5; z = -2 / 0.5
    np.testing.assert_allclose(got, [[30.0, 44.0, -4.0], [26.0, 48.0, 0.0]], atol=1e-12)
    # a half turn about y mirrors x and z
    got = posed_in_image(v, np.array([2.0, 0, np.pi, 0, 10, 20]), np.array([5.0, 7.0, 100.0, 0.5]))
    np.testing.assert_allclose(got[0], [5 + 8.5 / 0.5, 44.0, 4.0], atol=1e-9)


def test_prediction_files_read_back(predictor, tmp_path):
    import trimesh

    from cariface.data.formats import read_landmarks
    from cariface.data.transforms import to_tensor  # noqa: F401  (the normalisation the spec checks)

    img = face_picture()
    pred = predictor.predict(img, box=(25, 10, 95, 80))
    # the posed mesh's landmark vertices are the written 2D landmarks
    np.testing.assert_allclose(pred.vertices_image[pred.landmark_ids, :2], pred.landmarks, atol=1e-3)
    files = pred.save(tmp_path, "face", img)
    assert set(files) == {".txt", ".obj", "_canonical.obj", "_overlay.jpg", ".json"}
    np.testing.assert_allclose(read_landmarks(files[".txt"]), pred.landmarks, atol=1e-5)
    nf = len(predictor.faces)
    for key, verts in ((".obj", pred.vertices_image), ("_canonical.obj", pred.vertices)):
        mesh = trimesh.load(files[key], process=False)
        assert len(mesh.faces) == nf and len(mesh.vertices) == len(pred.vertices)
        np.testing.assert_allclose(mesh.vertices, verts, rtol=1e-6, atol=1e-6)
    meta = json.loads(files[".json"].read_text())
    assert meta["box_source"] == "box" and meta["face_found"] and meta["face_box"] == [25, 10, 95, 80]
    assert set(meta["pose"]) >= {"yaw_deg", "pitch_deg", "roll_deg", "scale_px_per_unit", "translation_px"}
    assert meta["checkpoint"] and meta["cariface_version"] and meta["input"]["image_size"] == 32
    import cv2

    assert cv2.imread(str(files["_overlay.jpg"])).shape == (90, 120, 3)


def test_crop_follows_checkpoint_rule_and_refines(predictor):
    img = face_picture(100, 140, seed=1)
    box = np.array([30.0, 20.0, 100.0, 90.0])
    once = predictor.predict(img, box=box, refine_passes=0)
    assert once.passes == 1 and predictor.image_size == 32
    np.testing.assert_allclose(once.crop, make_crop(*square_from_box(box, 1.2), 32))
    twice = predictor.predict(img, box=box, refine_passes=1)
    # the second pass crops around the first pass's landmarks with the training rule
    assert twice.passes == 2
    np.testing.assert_allclose(twice.crop, make_crop(*square_from_landmarks(once.landmarks, 1.2), 32), rtol=1e-9)
    # given landmarks are the training crop itself: no refinement
    lm = predictor.predict(img, landmarks=once.landmarks)
    assert lm.passes == 1 and lm.box_source == "landmarks"


def test_batch_matches_single_and_image_kinds(predictor, tmp_path):
    from PIL import Image

    a, b = face_picture(seed=2), face_picture(70, 50, seed=3)
    Image.fromarray(a[..., 0]).save(tmp_path / "grey.png")
    Image.fromarray(np.dstack([b, np.full(b.shape[:2], 200, np.uint8)])).save(tmp_path / "rgba.png")
    Image.fromarray(a).save(tmp_path / "a.webp", lossless=True)
    batch = predictor.predict_batch([a, tmp_path / "grey.png", tmp_path / "rgba.png", tmp_path / "a.webp"],
                                    boxes=[(20, 10, 100, 80), None, None, None])
    single = predictor.predict(a, box=(20, 10, 100, 80))
    np.testing.assert_allclose(batch[0].landmarks, single.landmarks, atol=1e-3)
    assert batch[2].image_shape == (70, 50) and batch[2].box_source == "whole_image"
    np.testing.assert_allclose(batch[3].landmarks, predictor.predict(a).landmarks, atol=1e-3)  # lossless webp
    with pytest.raises(ValueError, match="box"):
        predictor.predict(a, box=(50, 10, 20, 80))


def test_network_batch_chunks_give_each_face_its_own_numbers(tiny_ckpt):
    """Seven faces in chunks of 3 (3 + 3 + 1, refinement passes included) or all at once: the same predictions."""
    from cariface import Predictor

    images = [face_picture(seed=s) for s in range(7)]
    whole = Predictor.from_checkpoint(tiny_ckpt, network_batch=None, refine_passes=1)
    chunked = Predictor.from_checkpoint(tiny_ckpt, network_batch=3, refine_passes=1)
    assert whole.network_batch is None and chunked.network_batch == 3
    assert Predictor.from_checkpoint(tiny_ckpt).network_batch == 4  # "auto" on the CPU
    for a, b in zip(whole.predict_batch(images), chunked.predict_batch(images)):
        # float32 round-off only: convolutions and the decoder's product take other paths at other batch sizes
        np.testing.assert_allclose(b.landmarks, a.landmarks, atol=1e-3)
        np.testing.assert_allclose(b.vertices, a.vertices, atol=1e-4)
        np.testing.assert_array_equal(b.landmark_ids, a.landmark_ids)
        assert b.passes == a.passes == 2
    for bad in (0, -2, 2.5, "four", True):
        with pytest.raises(ValueError, match="network_batch"):
            Predictor.from_checkpoint(tiny_ckpt, network_batch=bad)
    from cariface.model.chunks import faces_per_pass

    assert faces_per_pass("auto", "cuda") is None and faces_per_pass("auto", "cpu") == 4
    assert faces_per_pass(7.0, "cpu") == 7


def test_head_model_decodes_only_each_images_last_pass(tmp_path):
    """A head that gives every point: refinement passes skip the mesh and the last pass's is decoded at the
    end. Each prediction's mesh, pose, ids and landmarks are those of a full pass on its last crop."""
    from cariface import Predictor
    from cariface.inference.faces import crop_tensor

    from .conftest import IMAGE_SIZE, tiny_checkpoint

    ckpt = tiny_checkpoint(tmp_path / "head.ckpt", image_size=IMAGE_SIZE, steps=1, eval_flip=True,
                           landmark_head={"enabled": True, "points": "all", "width": 8})
    # no context mask, so a pass's input is the plain crop of its square (Prediction.crop for the last pass)
    rec = Predictor.from_checkpoint(ckpt, refine_passes=3, refine_context=None, refine_tol=0.05, mesh_fit="network")
    assert rec.model.landmarks_need_no_mesh
    images = [face_picture(100, 140, seed=s) for s in range(3)]
    preds = rec.predict_batch(images, boxes=[(30, 20, 100, 90)] * 3)
    assert all(p.passes > 1 for p in preds)
    for img, p in zip(images, preds):
        full = rec.model.infer(crop_tensor(img, p.crop, IMAGE_SIZE)[None])  # the last crop, mesh included
        np.testing.assert_allclose(p.landmarks_crop, full.landmarks[0].double().numpy(), atol=1e-4)
        np.testing.assert_allclose(p.vertices, full.vertices[0].double().numpy(), atol=1e-5)
        np.testing.assert_allclose(p.pose, full.pose[0].double().numpy(), atol=1e-5)
        np.testing.assert_array_equal(p.landmark_ids, full.landmark_ids[0].numpy())
    x0 = crop_tensor(images[0], preds[0].crop, IMAGE_SIZE)[None]
    quick = rec.model.infer(x0, mesh=False)
    assert {k for k, v in quick._asdict().items() if v is not None} == {"code", "landmarks"}
    np.testing.assert_allclose(rec.model.infer(quick).vertices.numpy(), rec.model.infer(x0).vertices.numpy(),
                               atol=1e-5)


def test_custom_detector_calibration_and_fallback(tiny_ckpt):
    from cariface import Predictor
    from cariface.detect import BoxCalibration

    class Fixed:
        name = "fixed"
        calibration = BoxCalibration(dx=0.1, dy=0.2, scale=1.5)

        def __init__(self, boxes):
            self.boxes = np.asarray(boxes, float).reshape(-1, 5)

        def detect(self, rgb):
            return self.boxes

    img = face_picture()
    p = Predictor.from_checkpoint(tiny_ckpt, detector=Fixed([[20, 10, 60, 50, 1.0]]), refine_passes=0)
    out = p.predict(img)
    # box size 40: centre (40, 30) + (4, 8); landmark box side 60; crop side 1.2 x 60
    np.testing.assert_allclose(out.box, [14, 8, 74, 68])
    np.testing.assert_allclose(out.crop, make_crop(44, 38, 72, 32))
    assert out.box_source == "detector:fixed" and out.face_found and out.info["detections"] == 1
    none = Predictor.from_checkpoint(tiny_ckpt, detector=Fixed(np.zeros((0, 5))), refine_passes=0).predict(img)
    assert none.box_source == "whole_image" and not none.face_found
    np.testing.assert_allclose(none.crop, make_crop(59.5, 44.5, 120, 32))


def test_chain_stage_and_calibration_reach_the_prediction(tiny_ckpt):
    from cariface import Predictor
    from cariface.detect import BoxCalibration, DetectorChain

    class Fixed:
        def __init__(self, name, boxes, calibration):
            self.name, self.calibration = name, calibration
            self.boxes = np.asarray(boxes, float).reshape(-1, 5)

        def detect(self, rgb):
            return self.boxes

    img = face_picture()
    chain = DetectorChain([Fixed("first", [], BoxCalibration()),
                           Fixed("second", [[20, 10, 60, 50, 0.5]], BoxCalibration(dx=0.1, dy=0.2, scale=1.5))],
                          skipped={"third": "weights absent"})
    out = Predictor.from_checkpoint(tiny_ckpt, detector=chain, refine_passes=0).predict(img)
    # the second stage's box through the second stage's calibration (not the chain's first one)
    np.testing.assert_allclose(out.box, [14, 8, 74, 68])
    assert out.box_source == "detector:second" and out.face_found
    info = out.to_json()
    assert info["detector"] == "auto"
    assert info["detector_stage"] == "second" and [t["stage"] for t in info["detector_stages"]] == ["first", "second"]
    assert info["detector_stages_skipped"] == {"third": "weights absent"}
    json.dumps(info)  # plain types
    # a face-less picture through a chain where nobody finds a face: whole image, every stage tried
    none = DetectorChain([Fixed("first", [], BoxCalibration()), Fixed("second", [], BoxCalibration())])
    out = Predictor.from_checkpoint(tiny_ckpt, detector=none, refine_passes=0).predict(img)
    assert out.box_source == "whole_image" and not out.face_found and out.info["detector_stage"] is None
    assert [t["stage"] for t in out.info["detector_stages"]] == ["first", "second"]


def test_spec_from_checkpoint_changes_the_crop(tiny_ckpt, tmp_path):
    from cariface import Predictor
    from cariface.model.input_spec import INPUT_KEY

    ck = torch.load(tiny_ckpt, map_location="cpu", weights_only=True)
    assert ck[INPUT_KEY]["image_size"] == 32 and ck[INPUT_KEY]["crop_scale"] == 1.2
    ck[INPUT_KEY]["crop_scale"] = 1.5
    torch.save(ck, tmp_path / "wide.ckpt")
    p = Predictor.from_checkpoint(tmp_path / "wide.ckpt", refine_passes=0)
    out = p.predict(face_picture(), box=(20, 10, 60, 50))
    assert out.crop[2] == pytest.approx(1.5 * 40)
    old = {k: v for k, v in ck.items() if k != INPUT_KEY}  # a checkpoint from before the entry existed
    torch.save(old, tmp_path / "old.ckpt")
    spec = Predictor.from_checkpoint(tmp_path / "old.ckpt").spec
    assert (spec.image_size, spec.crop_scale, spec.crop_mode) == (32, 1.2, "landmarks")
    ck[INPUT_KEY]["mean"] = [0.5, 0.5, 0.5]
    torch.save(ck, tmp_path / "odd.ckpt")
    with pytest.raises(ValueError, match="normalises"):
        Predictor.from_checkpoint(tmp_path / "odd.ckpt")


def test_top_level_import():
    import cariface
    from cariface import Prediction, Predictor

    assert cariface.api.Predictor is Predictor and cariface.api.Prediction is Prediction
    with pytest.raises(AttributeError):
        cariface.NoSuchThing  # noqa: B018


def test_refinement_with_context_paints_outside_the_predicted_face(predictor, tiny_ckpt):
    from cariface import Predictor
    from cariface.data.crop import crop_landmarks
    from cariface.inference.refinement import refinement_crop

    img = face_picture(100, 140, seed=1)
    box = np.array([30.0, 20.0, 100.0, 90.0])
    once = predictor.predict(img, box=box, refine_passes=0)
    plain = predictor.predict(img, box=box, refine_passes=1)
    ctx = Predictor.from_checkpoint(tiny_ckpt, refine_context=1.0)
    masked = ctx.predict(img, box=box, refine_passes=1)
    # the same second crop, but a different picture in it, so other landmarks
    np.testing.assert_allclose(masked.crop, plain.crop)
    assert np.abs(masked.landmarks - plain.landmarks).max() > 1e-4
    assert masked.info["refine_context"] == 1.0 and "refine_context" not in plain.info
    # the network input is flat (zero) outside the square of the first pass's landmarks, the picture inside
    x, crop = refinement_crop(img, once.landmarks, 32, 1.2, "replicate", 1.0)
    bare, _ = refinement_crop(img, once.landmarks, 32, 1.2, "replicate", None)
    np.testing.assert_allclose(crop, masked.crop)
    cx, cy, side = square_from_landmarks(crop_landmarks(once.landmarks, crop), 1.0)
    yy, xx = np.mgrid[0:32, 0:32]
    kept = torch.from_numpy((np.abs(xx - cx) <= side / 2) & (np.abs(yy - cy) <= side / 2))
    assert 0 < kept.float().mean() < 1
    assert x.abs().amax(0)[~kept].max() < 0.01  # FILL is the ImageNet mean
    torch.testing.assert_close(x[:, kept], bare[:, kept])
    with pytest.raises(ValueError, match="refine_context"):
        Predictor.from_checkpoint(tiny_ckpt, refine_context=0.0)


def test_checkpoint_recommends_the_refinement(predictor, tmp_path):
    """model.predict_refine travels in the checkpoint; the Predictor takes it unless told otherwise."""
    from cariface import Predictor
    from cariface.model.input_spec import check_refine

    from .conftest import IMAGE_SIZE, tiny_checkpoint

    ckpt = tiny_checkpoint(tmp_path / "rec.ckpt", image_size=IMAGE_SIZE, steps=1,
                           predict_refine={"passes": 2, "context": 1.0})
    rec = Predictor.from_checkpoint(ckpt)
    assert (rec.refine_passes, rec.refine_context) == (2, 1.0)
    img = face_picture(100, 140, seed=2)
    box = np.array([30.0, 20.0, 100.0, 90.0])
    out = rec.predict(img, box=box)
    assert out.passes == 3 and out.info["refine_context"] == 1.0
    # the same two masked passes asked for by hand give the same landmarks
    by_hand = Predictor.from_checkpoint(ckpt, refine_passes=2, refine_context=1.0).predict(img, box=box)
    np.testing.assert_allclose(out.landmarks, by_hand.landmarks)
    # explicit settings win; a checkpoint without a recommendation does not refine
    plain = Predictor.from_checkpoint(ckpt, refine_passes=1, refine_context=None)
    assert (plain.refine_passes, plain.refine_context) == (1, None)
    assert "refine_context" not in plain.predict(img, box=box).info
    assert (predictor.refine_passes, predictor.refine_context) == (0, None)
    assert Predictor.from_checkpoint(ckpt, refine_passes=0).predict(img, box=box).passes == 1
    with pytest.raises(ValueError, match="'checkpoint'"):
        Predictor.from_checkpoint(ckpt, refine_context="auto")
    for bad, match in (({"passes": -1}, "passes"), ({"passes": 1.5}, "passes"), ({"context": 0}, "context"),
                       ({"context": float("nan")}, "context"), ({"steps": 1}, "unknown"), ({"tol": 0}, "tol"),
                       ({"tol": 1.5}, "tol")):
        with pytest.raises(ValueError, match=match):
            check_refine(bad)
    assert check_refine(None) == {"passes": 0, "context": None, "tol": None}


def test_refinement_until_the_crop_settles(tmp_path):
    """predict_refine.tol: a huge tolerance stops after one refinement, none runs every allowed pass."""
    from cariface import Predictor

    from .conftest import IMAGE_SIZE, tiny_checkpoint

    ckpt = tiny_checkpoint(tmp_path / "tol.ckpt", image_size=IMAGE_SIZE, steps=1,
                           predict_refine={"passes": 4, "context": 1.0, "tol": 0.9})
    rec = Predictor.from_checkpoint(ckpt)
    assert (rec.refine_passes, rec.refine_context, rec.refine_tol) == (4, 1.0, 0.9)
    img = face_picture(100, 140, seed=3)
    box = np.array([30.0, 20.0, 100.0, 90.0])
    out = rec.predict(img, box=box)
    assert out.passes == 2 and out.info["refine_tol"] == 0.9
    once = Predictor.from_checkpoint(ckpt, refine_passes=1, refine_tol=None).predict(img, box=box)
    np.testing.assert_allclose(out.landmarks, once.landmarks)
    every = Predictor.from_checkpoint(ckpt, refine_tol=None).predict(img, box=box)
    assert every.passes == 5 and "refine_tol" not in every.info
    with pytest.raises(ValueError, match="refine_tol"):
        Predictor.from_checkpoint(ckpt, refine_tol=-0.1)


def test_blazeface_in_folder_workers_matches_this_process(tiny_ckpt, face_model, tmp_path):
    """Detection in forked DataLoader workers (each builds its own TensorFlow Lite interpreter) gives the
    boxes it gives in this process, and the chain's first stage finds the synthetic faces."""
    pytest.importorskip("ai_edge_litert")
    from cariface import Predictor
    from cariface.data.formats import read_release
    from cariface.synth.dataset import generate_dataset

    syn = generate_dataset(tmp_path / "syn", 4, seed=0, progress=False, face_model=face_model, image_size=128,
                           test_fraction=0.0)
    paths = [r.image_path for r in read_release(syn, "train")[0]]
    pred = Predictor.from_checkpoint(tiny_ckpt, detector="accurate")
    here = {p: r for p, r, _ in pred.predict_folder(paths, batch_size=2, num_workers=0)}
    there = {p: r for p, r, _ in pred.predict_folder(paths, batch_size=2, num_workers=2)}
    assert sorted(map(str, here)) == sorted(map(str, there)) == sorted(map(str, paths))
    found = [p for p, r in here.items() if r.face_found]
    assert len(found) >= 3 and all(here[p].info["detector_stage"] == "blazeface" for p in found)
    for p in paths:
        assert here[p].box_source == there[p].box_source
        if here[p].face_found:
            np.testing.assert_allclose(there[p].info["detector_box"], here[p].info["detector_box"], atol=1e-4)


def test_mesh_fit_hook_sees_each_pictures_last_pass_and_what_it_returns_is_written(tiny_ckpt, tmp_path):
    """Predictor(mesh_fit=f): f(network, crops, output) runs once per batch on every picture's last pass (the
    crops it saw, the output with its mesh); its output is what the Prediction holds and NAME.json names it."""
    from cariface import Predictor
    from cariface.inference.faces import crop_tensor

    calls = []

    def shift(network, crops, out):
        calls.append((network, crops.clone(), out))
        return out._replace(vertices=out.vertices + 1.0)

    shift.mesh_source = "shifted"
    plain = Predictor.from_checkpoint(tiny_ckpt, refine_passes=1, mesh_fit=None)
    hooked = Predictor.from_checkpoint(tiny_ckpt, refine_passes=1, mesh_fit=shift)
    images = [face_picture(seed=s) for s in range(3)]
    boxes = [(20, 10, 100, 80), (25, 15, 95, 75), None]
    ref, got = plain.predict_batch(images, boxes), hooked.predict_batch(images, boxes)
    assert len(calls) == 1
    network, crops, out = calls[0]
    assert network is hooked.model and crops.shape == (3, 3, 32, 32) and out.vertices.shape[0] == 3
    for img, p, q, c in zip(images, ref, got, crops):
        assert p.passes == q.passes == 2
        # no context mask: the last pass saw the plain crop of the prediction's last square
        torch.testing.assert_close(c, crop_tensor(img, q.crop, 32))
        np.testing.assert_allclose(q.vertices, p.vertices + 1.0, atol=1e-5)
        np.testing.assert_allclose(q.landmarks, p.landmarks)
        assert (p.mesh_source, q.mesh_source) == ("network", "shifted")
    for pred, want in ((ref[0], "network"), (got[0], "shifted")):
        files = pred.save(tmp_path / want, "face")
        assert json.loads(files[".json"].read_text())["mesh_source"] == want
    with pytest.raises(ValueError, match="mesh_fit"):
        Predictor.from_checkpoint(tiny_ckpt, mesh_fit=3)


@pytest.fixture(scope="module")
def head_ckpt(tmp_path_factory):
    """A tiny checkpoint whose written points are not its mesh's: the 2D head gives the inner ones, with the flip."""
    return tiny_checkpoint(tmp_path_factory.mktemp("head") / "head.ckpt", image_size=32, steps=6,
                           landmark_head={"enabled": True, "points": "inner", "width": 8}, eval_flip=True)


def test_by_default_the_written_landmarks_are_the_written_meshs_projections(head_ckpt, tmp_path):
    """The mesh consistency step: NAME.txt is the projection of NAME.obj's landmark vertices; without it
    (mesh_fit="network") the head's points and the mesh disagree."""
    from cariface import Predictor
    from cariface.data.formats import read_landmarks

    images = [face_picture(seed=s) for s in range(3)]
    boxes = [(20, 10, 100, 80), (25, 15, 95, 75), (10, 5, 110, 85)]
    fitted = Predictor.from_checkpoint(head_ckpt).predict_batch(images, boxes)
    raw = Predictor.from_checkpoint(head_ckpt, mesh_fit="network").predict_batch(images, boxes)
    for f, r, img in zip(fitted, raw, images):
        assert (f.mesh_source, r.mesh_source) == ("fit", "network")
        apart = lambda p: np.linalg.norm(p.landmarks - p.vertices_image[p.landmark_ids, :2], axis=1).mean()  # noqa: E731
        assert apart(f) < 1e-3
        assert apart(r) > 0.05
        files = f.save(tmp_path, "face", img)
        np.testing.assert_allclose(read_landmarks(files[".txt"]), f.vertices_image[f.landmark_ids, :2], atol=1e-3)
        assert json.loads(files[".json"].read_text())["mesh_source"] == "fit"
    with pytest.raises(ValueError, match="mesh_fit"):
        Predictor.from_checkpoint(head_ckpt, mesh_fit="nearest")


def test_checkpoint_recommends_the_mesh_fit_settings(head_ckpt, tmp_path):
    """model.predict_mesh_fit travels in the checkpoint: its fit weighs the prior as told (a weaker prior
    follows the head's points more closely), explicit steps win, and bad settings are refused by name."""
    from cariface import Predictor
    from cariface.inference.consistency import MeshConsistency
    from cariface.model.input_spec import check_fit_settings, parse_fit_settings, recommended_fit

    from .conftest import tiny_checkpoint

    weak = tiny_checkpoint(tmp_path / "weak.ckpt", image_size=32, steps=6,
                           landmark_head={"enabled": True, "points": "inner", "width": 8}, eval_flip=True,
                           predict_mesh_fit={"regulariser": 0.01})
    rec = Predictor.from_checkpoint(weak)
    assert rec.mesh_fit.settings == {"regulariser": 0.01}
    assert Predictor.from_checkpoint(head_ckpt).mesh_fit.settings == {}
    images = [face_picture(seed=s) for s in range(3)]
    boxes = [(20, 10, 100, 80), (25, 15, 95, 75), (10, 5, 110, 85)]
    head = Predictor.from_checkpoint(weak, mesh_fit="network").predict_batch(images, boxes)
    strong = Predictor.from_checkpoint(weak, mesh_fit=MeshConsistency(regulariser=1e6)).predict_batch(images, boxes)
    fitted = rec.predict_batch(images, boxes)
    off = lambda ps: np.mean([np.linalg.norm(p.landmarks - h.landmarks, axis=1).mean()  # noqa: E731
                              for p, h in zip(ps, head)])
    assert off(fitted) < off(strong)
    for f in fitted:  # whatever the prior, the files agree
        assert np.linalg.norm(f.landmarks - f.vertices_image[f.landmark_ids, :2], axis=1).mean() < 1e-3
    assert recommended_fit({}) == {} and recommended_fit({"predict_mesh_fit": {"iterations": 3.0}}) == {"iterations": 3}
    for bad, match in (({"regulariser": -1}, "regulariser"), ({"regulariser": float("nan")}, "regulariser"),
                       ({"iterations": 0}, "iterations"), ({"directions": 2.5}, "directions"),
                       ({"jacobian": "end"}, "jacobian"), ({"silhouette": 1}, "silhouette"),
                       ({"lambda": 1.0}, "unknown")):
        with pytest.raises(ValueError, match=match):
            check_fit_settings(bad)
    with pytest.raises(ValueError, match="predict_mesh_fit"):
        tiny_checkpoint(tmp_path / "bad.ckpt", steps=1, predict_mesh_fit={"regulariser": -1.0})
    # the benchmarks' KEY=VALUE words, typed as the defaults and checked the same way
    assert parse_fit_settings(["regulariser=100", "directions=80", "silhouette=false", "jacobian=start"]) == {
        "regulariser": 100.0, "directions": 80, "silhouette": False, "jacobian": "start"}
    for bad, match in ((["regulariser"], "KEY=VALUE"), (["directions=many"], "not a int"),
                       (["silhouette=maybe"], "not a bool"), (["regulariser=-2"], "regulariser"),
                       (["lambda=1"], "unknown mesh fit settings")):
        with pytest.raises(ValueError, match=match):
            parse_fit_settings(bad)
    with pytest.raises(ValueError, match="unknown mesh fit settings"):
        MeshConsistency(lambda_=1.0)
