"""generate_dataset / ensure_dataset / the CLI write the release layout, reproducibly and resumably."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from cariface.synth import LIST_FILES, assignment, ensure_dataset, generate_dataset, merge_settings
from cariface.synth.shapes import flipped_triangles

SMALL = {"image_size": 64, "batch_size": 4, "paint_size": 128, "basis_cache": False}


def _lines(path: Path) -> list[str]:
    return path.read_text().splitlines()


@pytest.fixture(scope="module")
def dataset(tmp_path_factory, toy_model):
    out = tmp_path_factory.mktemp("synth") / "ds"
    generate_dataset(out, 10, seed=3, progress=False, face_model=toy_model, test_fraction=0.3, **SMALL)
    return out


def test_layout_and_lists(dataset, toy_model):
    names = {p.name for p in dataset.iterdir()}
    for files in LIST_FILES.values():
        assert set(files) <= names
    assert {"images", "landmarks", "vertices", "meta", "template", "dataset.json"} <= names
    assert {"mean_face.obj", "best_68.txt", "parallel.txt"} <= {p.name for p in (dataset / "template").iterdir()}
    train = _lines(dataset / "train_images.txt")
    test = _lines(dataset / "test_images.txt")
    assert len(train) + len(test) == 10 and len(test) >= 1
    for split in ("train", "test"):
        imgs, lms, verts = (_lines(dataset / f) for f in LIST_FILES[split])
        assert [Path(p).stem for p in imgs] == [Path(p).stem for p in lms] == [Path(p).stem for p in verts]
        for p in imgs + lms + verts:
            assert not Path(p).is_absolute() and (dataset / p).is_file()
    info = json.loads((dataset / "dataset.json").read_text())
    assert info["complete"] and info["num_samples"] == 10 and info["counts"]["test"] == len(test)


def test_sample_files(dataset, toy_model):
    import cv2

    V = toy_model.num_vertices
    for stem in ("000000", "000007"):
        img = cv2.imread(str(dataset / "images" / f"{stem}.jpg"))
        assert img.shape == (64, 64, 3)
        lm = np.load(dataset / "landmarks" / f"{stem}.npy")
        assert lm.shape == (68, 2) and lm.dtype == np.float64 and np.isfinite(lm).all()
        v = np.load(dataset / "vertices" / f"{stem}.npy")
        assert v.shape == (3, V) and v.dtype == np.float64
        np.testing.assert_allclose(v.mean(axis=1), 0.0, atol=1e-9)
        assert flipped_triangles(v.T, toy_model.template) == 0
        meta = json.loads((dataset / "meta" / f"{stem}.json").read_text())
        assert meta["domain"] in ("artist", "augmented") and meta["look"] in ("painted", "cel", "ink", "photo")
        assert len(meta["pose"]) == 6 and abs(meta["yaw"]) <= 60 and abs(meta["pitch"]) <= 25 and abs(meta["roll"]) <= 20
        # the labels are the projection of the saved mesh with the saved pose (inner points)
        from cariface.geometry.camera import project_points

        pix, _, _ = project_points(v.T[toy_model.template.landmarks], np.array(meta["pose"]))
        np.testing.assert_allclose(lm[17:], pix[17:], atol=1e-9)


def test_same_seed_same_labels_any_worker_count(dataset, tmp_path, toy_model):
    out = tmp_path / "again"
    generate_dataset(out, 10, seed=3, progress=False, face_model=toy_model, test_fraction=0.3, workers=2, **SMALL)
    for i in range(10):
        for sub in ("landmarks", "vertices"):
            a = np.load(dataset / sub / f"{i:06d}.npy")
            b = np.load(out / sub / f"{i:06d}.npy")
            np.testing.assert_array_equal(a, b)
    assert _lines(dataset / "train_images.txt") == _lines(out / "train_images.txt")


def test_resume_recreates_only_the_missing_sample(tmp_path, toy_model):
    out = tmp_path / "ds"
    generate_dataset(out, 6, seed=1, progress=False, face_model=toy_model, **SMALL)
    ref = np.load(out / "landmarks" / "000004.npy")
    (out / "meta" / "000004.json").unlink()  # as if killed before the commit marker
    # a half-written sample is not listed
    from cariface.synth.dataset import write_lists

    write_lists(out, 6, 1, merge_settings(SMALL))
    listed = _lines(out / "train_images.txt") + _lines(out / "test_images.txt")
    assert "images/000004.jpg" not in listed and len(listed) == 5
    before = {p.name: p.stat().st_mtime_ns for p in (out / "images").iterdir()}
    generate_dataset(out, 6, seed=1, progress=False, face_model=toy_model, **SMALL)
    after = {p.name: p.stat().st_mtime_ns for p in (out / "images").iterdir()}
    changed = [k for k in after if after[k] != before.get(k)]
    assert changed == ["000004.jpg"]
    np.testing.assert_array_equal(np.load(out / "landmarks" / "000004.npy"), ref)
    assert len(_lines(out / "train_images.txt")) + len(_lines(out / "test_images.txt")) == 6
    with pytest.raises(ValueError, match="other settings"):
        generate_dataset(out, 6, seed=2, progress=False, face_model=toy_model, **SMALL)


def test_split_and_domain_assignment():
    s = merge_settings({"test_fraction": 0.25, "artist_fraction": 0.75})
    a = [assignment(i, 0, s) for i in range(400)]
    test = [d for sp, d in a if sp == "test"]
    train = [d for sp, d in a if sp == "train"]
    assert abs(len(test) / 400 - 0.25) < 0.02
    assert abs(sum(d == "artist" for _, d in a) / 400 - 0.75) < 0.02
    for part in (test, train):
        assert {"artist", "augmented"} <= set(part)
    assert a == [assignment(i, 0, s) for i in range(400)]


def test_ensure_dataset_caches(tmp_path, toy_model):
    settings = {"num_samples": 3, "seed": 0, **SMALL}
    a = ensure_dataset(settings, cache_root=tmp_path, progress=False, face_model=toy_model)
    stamp = (a / "dataset.json").stat().st_mtime_ns
    b = ensure_dataset(settings, cache_root=tmp_path, progress=False, face_model=toy_model)
    assert a == b and (b / "dataset.json").stat().st_mtime_ns == stamp
    c = ensure_dataset({**settings, "seed": 1}, cache_root=tmp_path, progress=False, face_model=toy_model)
    assert c != a


def test_bad_settings_raise(tmp_path, toy_model):
    with pytest.raises(ValueError, match="unknown synth setting"):
        generate_dataset(tmp_path / "x", 2, face_model=toy_model, image_sise=64)
    with pytest.raises(ValueError, match="test_fraction"):
        merge_settings({"test_fraction": 1.5})
    with pytest.raises(ValueError, match="num_samples"):
        generate_dataset(tmp_path / "x", 0, face_model=toy_model)
    with pytest.raises(FileNotFoundError, match="face_model"):
        generate_dataset(tmp_path / "x", 2, face_model=str(tmp_path / "missing.npz"))


def test_cli_writes_the_layout_and_nothing_in_cwd(tmp_path, toy_npz):
    cwd = tmp_path / "cwd"
    cwd.mkdir()
    out = tmp_path / "cli"
    cmd = [sys.executable, "-m", "cariface.synth", f"out={out}", "num_samples=3", "seed=0", "image_size=64",
           "batch_size=4", "paint_size=128", f"face_model={toy_npz}", "progress=false", "basis_cache=false"]
    env = {**os.environ, "PYTHONWARNINGS": "ignore"}
    r = subprocess.run(cmd, cwd=cwd, capture_output=True, text=True, timeout=240, env=env)
    assert r.returncode == 0, r.stderr[-2000:]
    assert list(cwd.iterdir()) == []
    n = len(_lines(out / "train_images.txt")) + len(_lines(out / "test_images.txt"))
    assert n == 3
    assert json.loads((out / "dataset.json").read_text())["settings"]["image_size"] == 64


def test_config_file_matches_the_python_defaults():
    from hydra import compose, initialize_config_module
    from omegaconf import OmegaConf

    with initialize_config_module(config_module="cariface.conf", version_base="1.3"):
        cfg = compose(config_name="synth")
    c = OmegaConf.to_container(cfg, resolve=True)
    for k in ("out", "num_samples", "seed", "progress", "force", "hydra"):
        c.pop(k, None)
    assert merge_settings(c) == merge_settings({})


def test_ensure_dataset_with_a_named_face_model(tmp_path, toy_npz):
    settings = {"num_samples": 2, "seed": 0, "face_model": str(toy_npz), **SMALL}
    a = ensure_dataset(settings, cache_root=tmp_path, progress=False)
    assert json.loads((a / "dataset.json").read_text())["settings"]["face_model"] == str(toy_npz)
    assert ensure_dataset(settings, cache_root=tmp_path, progress=False) == a


def test_png_format_is_lossless_and_listed(tmp_path, toy_model):
    import cv2

    from cariface.synth.world import SynthWorld

    out = tmp_path / "png"
    generate_dataset(out, 2, seed=5, progress=False, face_model=toy_model, image_format="png", **SMALL)
    listed = _lines(out / "train_images.txt") + _lines(out / "test_images.txt")
    assert sorted(listed) == ["images/000000.png", "images/000001.png"]
    world = SynthWorld(merge_settings({**SMALL, "image_format": "png"}), 5, toy_model)
    ref = world.make([0, 1])[0].image
    np.testing.assert_array_equal(cv2.imread(str(out / "images" / "000000.png"))[..., ::-1], ref)
    with pytest.raises(ValueError, match="image_format"):
        merge_settings({"image_format": "gif"})


def test_foreign_non_empty_folder_is_refused_unless_forced(tmp_path, toy_model):
    out = tmp_path / "mine"
    out.mkdir()
    (out / "train_images.txt").write_text("my/own/list.jpg\n")
    (out / "notes.md").write_text("keep me")
    with pytest.raises(ValueError, match=r"not a cariface synthetic set .*force=true"):
        generate_dataset(out, 2, seed=0, progress=False, face_model=toy_model, **SMALL)
    assert (out / "train_images.txt").read_text() == "my/own/list.jpg\n"
    assert sorted(p.name for p in out.iterdir()) == ["notes.md", "train_images.txt"]  # nothing written
    # an empty folder, or the empty sub-folders of a run killed before dataset.json, are fine
    (tmp_path / "empty" / "images").mkdir(parents=True)
    generate_dataset(tmp_path / "empty", 2, seed=0, progress=False, face_model=toy_model, **SMALL)
    generate_dataset(out, 2, seed=0, progress=False, face_model=toy_model, force=True, **SMALL)
    assert (out / "notes.md").read_text() == "keep me" and (out / "dataset.json").is_file()


def test_contour_top_setting_labels_and_template(tmp_path):
    """contour_top=eye_corner writes the moved template with the set and labels points 0-2 / 14-16 on it;
    at its default the cache key is the one the sets made before the setting have."""
    import dataclasses

    from cariface.assets.conventions import eye_corner_contour
    from cariface.geometry.template import read_template
    from cariface.synth.dataset import dataset_key
    from tests.assets.test_conventions import _toy_with_grid

    fm = _toy_with_grid()
    base = {"num_samples": 4, "seed": 1, **SMALL}
    assert dataset_key({**base, "contour_top": "template"}, fm) == dataset_key(base, fm)
    assert dataset_key({**base, "contour_top": "eye_corner"}, fm) != dataset_key(base, fm)
    out = tmp_path / "ds"
    generate_dataset(out, 4, seed=1, progress=False, face_model=fm, contour_top="eye_corner", **SMALL)
    moved = eye_corner_contour(fm.template)
    written = read_template(out / "template")
    np.testing.assert_array_equal(written.landmarks, moved.landmarks)
    np.testing.assert_array_equal(written.contour_candidates, moved.contour_candidates)
    # the same samples with the template's convention: only the moved contour points differ
    ref = tmp_path / "ref"
    generate_dataset(ref, 4, seed=1, progress=False, face_model=dataclasses.replace(fm), **SMALL)
    names = sorted(p.name for p in (out / "landmarks").iterdir())
    assert len(names) == 4
    a = np.stack([np.load(out / "landmarks" / n) for n in names])
    b = np.stack([np.load(ref / "landmarks" / n) for n in names])
    moved_ids = [0, 1, 2, 14, 15, 16]
    keep = [k for k in range(68) if k not in moved_ids]
    np.testing.assert_allclose(a[:, keep], b[:, keep])
    up = (a[:, moved_ids, 1] - b[:, moved_ids, 1]).mean()  # image y grows downwards
    assert up < -0.1  # pixels: the contour's top moved up towards the eye corners
