"""Readers: the reference test set, the release and Caricature-Data layouts, bad files."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest
from PIL import Image

from tests.conftest import reference_dir
from cariface.data.crop import crop_from_landmarks
from cariface.data.formats import (
    BadSampleError,
    hash_split,
    read_caricature_data,
    read_image,
    read_landmarks,
    read_release,
    read_vertices,
)

from .helpers import write_caricature_data, write_release


def reference_testset_dir() -> Path:
    return reference_dir() / "testset"


def test_reference_testset_reads_and_crops_inside():
    root = reference_testset_dir()
    if not (root / "test.txt").is_file():
        pytest.skip(f"reference test set not found at {root}")
    recs, skipped = read_release(root, "test")
    names = [ln.strip() for ln in (root / "test.txt").read_text().splitlines() if ln.strip()]
    assert [r.name for r in recs] == names and not skipped
    for r in recs:
        img = read_image(r.image_path)
        assert img.shape == (224, 224, 3) and img.dtype == np.uint8
        assert r.landmarks.shape == (68, 2) and r.vertex_path is None
        np.testing.assert_array_equal(r.landmarks, np.load(root / "landmarks_gt" / f"{r.name}.jpg.npy"))
        crop, lm, params = crop_from_landmarks(img, r.landmarks, 1.2, 224)
        assert crop.shape == (224, 224, 3)
        assert lm.min() >= 0 and lm.max() <= 223


def test_release_layout_reads_lists_and_vertices(tmp_path):
    root = write_release(tmp_path / "rel", num_vertices=25)
    train, _ = read_release(root, "train")
    test, _ = read_release(root, "test")
    assert len(train) == 4 and len(test) == 2
    assert train[0].name == "images/000000.png" and train[0].domain == "release"
    v = read_vertices(train[0].vertex_path, 25)
    assert v.shape == (25, 3)
    np.testing.assert_array_equal(v.T, np.load(train[0].vertex_path))
    # (V, 3) vertex files are accepted too
    root2 = write_release(tmp_path / "rel2", num_vertices=25, vertex_layout="V3")
    assert read_vertices(read_release(root2, "train")[0][0].vertex_path).shape == (25, 3)
    with pytest.raises(ValueError, match="expected 30 vertices"):
        read_release(root, "train", num_vertices=30)


def test_release_absolute_paths_and_mismatched_lists(tmp_path):
    root = write_release(tmp_path / "rel")
    lines = (root / "train_images.txt").read_text().split()
    (root / "train_images.txt").write_text("\n".join(str(root / ln) for ln in lines))
    assert len(read_release(root, "train")[0]) == 4
    (root / "train_landmarks.txt").write_text("landmarks/000000.npy\n")
    with pytest.raises(ValueError, match="train_landmarks.txt"):
        read_release(root, "train")
    with pytest.raises(FileNotFoundError, match="release layout"):
        read_release(tmp_path, "train")


def test_domain_from_meta(tmp_path):
    doms = ["artist", "augmented", "artist", "augmented", "artist", "augmented"]
    root = write_release(tmp_path / "syn", domains=doms)
    train, _ = read_release(root, "train")
    assert [r.domain for r in train] == doms[:4]


@pytest.mark.parametrize(
    "content, match",
    [
        (np.zeros((67, 2)), r"\(68, 2\).*\(67, 2\)"),
        (np.zeros((68, 3)), r"\(68, 2\)"),
        (np.full((68, 2), np.nan), "finite"),
        (np.full((68, 2), np.inf), "finite"),
        (np.full((68, 2), 5.0), "coincide"),
    ],
)
def test_bad_landmark_files_name_file_and_expectation(tmp_path, content, match):
    p = tmp_path / "lm.npy"
    np.save(p, content)
    with pytest.raises(ValueError, match=match) as err:
        read_landmarks(p)
    assert "lm.npy" in str(err.value)


def test_landmark_text_files(tmp_path):
    lm = np.random.default_rng(0).uniform(0, 100, (68, 2))
    np.savetxt(tmp_path / "a.txt", lm)
    np.testing.assert_allclose(read_landmarks(tmp_path / "a.txt"), lm)
    np.savetxt(tmp_path / "b.txt", lm[:67])
    with pytest.raises(ValueError, match="b.txt.*68"):
        read_landmarks(tmp_path / "b.txt")
    (tmp_path / "c.txt").write_text("1 2\nfoo bar\n")
    with pytest.raises(ValueError, match="c.txt"):
        read_landmarks(tmp_path / "c.txt")
    with pytest.raises(FileNotFoundError, match="missing.npy"):
        read_landmarks(tmp_path / "missing.npy")


def test_missing_and_corrupt_images(tmp_path):
    with pytest.raises(FileNotFoundError, match="nope.jpg"):
        read_image(tmp_path / "nope.jpg")
    bad = tmp_path / "bad.jpg"
    bad.write_bytes(b"\xff\xd8\xff\xe0 definitely not a jpeg" * 4)
    with pytest.raises(ValueError, match="bad.jpg"):
        read_image(bad)
    empty = tmp_path / "empty.png"
    empty.write_bytes(b"")
    with pytest.raises(BadSampleError, match="empty.png"):
        read_image(empty)


def test_image_modes_become_rgb8(tmp_path):
    rgb = np.random.default_rng(0).integers(0, 255, (20, 30, 3), dtype=np.uint8)
    # RGBA (alpha dropped)
    rgba = np.concatenate([rgb, np.full((20, 30, 1), 7, np.uint8)], axis=2)
    Image.fromarray(rgba, "RGBA").save(tmp_path / "rgba.png")
    np.testing.assert_array_equal(read_image(tmp_path / "rgba.png"), rgb)
    # plain RGB jpg-free check: PNG keeps values exactly, channel order RGB
    Image.fromarray(rgb).save(tmp_path / "rgb.png")
    np.testing.assert_array_equal(read_image(tmp_path / "rgb.png"), rgb)
    # grey
    Image.fromarray(rgb[..., 0], "L").save(tmp_path / "grey.png")
    g = read_image(tmp_path / "grey.png")
    assert g.shape == (20, 30, 3)
    np.testing.assert_array_equal(g[..., 2], rgb[..., 0])
    # 16-bit grey: 65535 -> 255, 32896 -> 128
    g16 = np.full((5, 6), 65535, np.uint16)
    g16[0, 0] = 32896
    cv2.imwrite(str(tmp_path / "g16.png"), g16)
    out = read_image(tmp_path / "g16.png")
    assert out.dtype == np.uint8 and out.shape == (5, 6, 3)
    assert out[1, 1, 0] == 255 and out[0, 0, 0] == 128
    # 16-bit colour
    c16 = (rgb.astype(np.uint16) * 257)[..., ::-1]  # BGR for cv2
    cv2.imwrite(str(tmp_path / "c16.png"), np.ascontiguousarray(c16))
    np.testing.assert_array_equal(read_image(tmp_path / "c16.png"), rgb)
    # palette
    pal = Image.fromarray(rgb).convert("P", palette=Image.Palette.ADAPTIVE, colors=16)
    pal.save(tmp_path / "pal.png")
    np.testing.assert_array_equal(read_image(tmp_path / "pal.png"), np.asarray(pal.convert("RGB")))


def test_skip_mode_counts_bad_samples(tmp_path):
    root = write_release(tmp_path / "rel")
    np.save(root / "landmarks" / "000001.npy", np.zeros((67, 2)))
    lm = np.load(root / "landmarks" / "000002.npy")
    lm[3, 0] = np.nan
    np.save(root / "landmarks" / "000002.npy", lm)
    with pytest.raises(ValueError, match="000001.npy"):
        read_release(root, "train")
    recs, skipped = read_release(root, "train", on_bad_sample="skip")
    assert len(recs) == 2 and len(skipped) == 2
    assert "000001" in skipped[0] and "finite" in skipped[1]


def test_caricature_data_layout_split_is_by_name(tmp_path):
    root = write_caricature_data(tmp_path / "cd", n=30)
    train, _ = read_caricature_data(root, "train")
    test, _ = read_caricature_data(root, "test")
    names = sorted(r.name for r in train + test)
    assert names == sorted(f"{i}.jpg" for i in range(30))
    assert not {r.name for r in train} & {r.name for r in test}
    assert 2 <= len(test) <= 12  # about 20% of 30
    assert all(r.vertex_path is None and r.domain == "caricature_data" for r in train)
    # the split depends on the names only: a second folder with more files keeps the assignments
    root2 = write_caricature_data(tmp_path / "cd2", n=40)
    test2 = {r.name for r in read_caricature_data(root2, "test")[0]}
    assert {r.name for r in test} <= test2
    np.testing.assert_array_equal(hash_split(["a", "b", "c"], 0.5), hash_split(["a", "b", "c"], 0.5))
    # an explicit test list and sub-folders
    (tmp_path / "list.txt").write_text("3\n5.jpg\n")
    listed = read_caricature_data(root, "test", test_list=tmp_path / "list.txt")[0]
    assert sorted(r.name for r in listed) == ["3.jpg", "5.jpg"]
    sub = write_caricature_data(tmp_path / "sub", n=6, subfolders=True)
    allr = read_caricature_data(sub, "all")[0]
    assert sorted(r.name for r in allr)[:2] == ["part0/0.jpg", "part0/2.jpg"]


def test_writers_round_trip(tmp_path):
    from cariface.data.formats import write_landmarks, write_release_lists, write_vertices

    rng = np.random.default_rng(0)
    lm = rng.uniform(0, 60, (68, 2))
    v = rng.normal(size=(25, 3))
    cv2.imwrite(str(tmp_path / "a.png"), rng.integers(0, 255, (64, 64, 3), dtype=np.uint8))
    write_landmarks(tmp_path / "a.npy", lm)
    write_landmarks(tmp_path / "a.txt", lm)
    write_vertices(tmp_path / "v.npy", v)
    assert np.load(tmp_path / "v.npy").shape == (3, 25)
    write_release_lists(tmp_path, "train", [tmp_path / "a.png"], ["a.npy"], [tmp_path / "v.npy"])
    assert (tmp_path / "train_images.txt").read_text() == "a.png\n"
    (rec,), _ = read_release(tmp_path, "train")
    np.testing.assert_array_equal(rec.landmarks, lm)
    np.testing.assert_allclose(read_landmarks(tmp_path / "a.txt"), lm, atol=1e-6)
    np.testing.assert_array_equal(read_vertices(rec.vertex_path), v)
    assert not list(tmp_path.glob(".*.tmp"))
    with pytest.raises(ValueError, match="equally long"):
        write_release_lists(tmp_path, "test", ["a.png"], [])
    with pytest.raises(ValueError, match=r"\(68, 2\)"):
        write_landmarks(tmp_path / "b.npy", lm[:10])
