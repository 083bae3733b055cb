"""Bad inputs are rejected by name or left out and counted, never served as something else."""

from __future__ import annotations

import json
import logging
import os

import numpy as np
import pytest

from .helpers import write_caricature_data, write_release


def _dm(root, **kw):
    from cariface.data.datamodule import CariDataModule

    base = dict(source="release", root=str(root), template=None, image_size=32, batch_size=2, crop_jitter=0.0,
                val_fraction=0.0, on_bad_sample="skip")
    return CariDataModule(**{**base, **kw})


def _names_and_skips(loader):
    names, skipped = [], []
    for batch in loader:
        names += list(batch.get("name", []))
        skipped += batch.get("skipped", [])
    return names, skipped


def test_eval_skip_drops_and_counts_instead_of_scoring_a_neighbour_twice(tmp_path):
    root = write_release(tmp_path / "ds", n_test=4, sizes=((64, 80), (120, 100), (300, 220), (90, 90), (200, 150)))
    (root / "images" / "000002.png").write_bytes(b"not a png")  # a test image (the last 4 are test)
    dm = _dm(root)
    names, skipped = _names_and_skips(dm.test_dataloader())
    assert sorted(names) == ["images/000001.png", "images/000003.png", "images/000004.png"]
    assert len(set(names)) == len(names)
    assert [(s["name"], s["reason"]) for s in skipped] == [("images/000002.png", "unreadable")]
    # the good samples are the very ones a clean run serves
    clean = _dm(root, on_bad_sample="error")
    clean.setup("test")
    by_name = {r.name: i for i, r in enumerate(clean.test_set.records)}
    for batch in dm.test_dataloader():
        for name, img in zip(batch["name"], batch["image"]):
            ref = clean.test_set.load(by_name[name])["image"]
            assert np.array_equal(img.numpy(), ref.numpy())


def test_landmarks_wholly_outside_the_image_are_rejected_or_counted(tmp_path):
    from cariface.data.formats import FaceOutsideImageError

    root = write_release(tmp_path / "ds", n_test=3, sizes=((64, 80), (120, 100), (300, 220), (90, 90), (200, 150)))
    lm_file = root / "landmarks" / "000003.npy"
    good = np.load(lm_file)
    np.save(lm_file, good + 5000.0)  # shifted off the image
    with pytest.raises(FaceOutsideImageError, match=r"000003.*wholly outside the 90x90 image"):
        _names_and_skips(_dm(root, on_bad_sample="error").test_dataloader())
    np.save(lm_file, good * 1e6)  # scaled off the image
    names, skipped = _names_and_skips(_dm(root).test_dataloader())
    assert "images/000003.png" not in names and len(names) == 2
    assert [(s["name"], s["reason"]) for s in skipped] == [("images/000003.png", "outside_image")]
    # training substitutes (batches keep their size) but still leaves the sample out
    np.save(root / "landmarks" / "000000.npy", np.load(root / "landmarks" / "000000.npy") - 5000.0)
    dm = _dm(root)
    dm.setup("fit")
    items = [dm.train_set[i]["name"] for i in range(len(dm.train_set))]
    assert items == ["images/000001.png", "images/000001.png"]
    assert "wholly outside" in dm.train_set.bad_images[0]


def test_mostly_outside_crop_warns(tmp_path, caplog):
    root = write_release(tmp_path / "ds", n_test=1, sizes=((64, 80), (120, 100)))
    lm_file = root / "landmarks" / "000001.npy"
    lm = np.load(lm_file)
    np.save(lm_file, lm - lm.min(0) + [110.0, 90.0])  # the face pokes in at the bottom-right corner
    with caplog.at_level(logging.WARNING, logger="cariface.data.dataset"):
        names, skipped = _names_and_skips(_dm(root, on_bad_sample="error").test_dataloader())
    assert names == ["images/000001.png"] and not skipped
    assert "000001" in caplog.text and "lies inside the 120x100 image" in caplog.text


def test_predictor_input_box_or_landmarks_outside_the_image_is_a_clear_error():
    from cariface.inference.faces import find_face

    img = np.zeros((100, 120, 3), np.uint8)
    with pytest.raises(ValueError, match="box for the 120x100 image.*wholly outside"):
        find_face(img, 32, 1.2, box=[5000, 5000, 5100, 5100])
    lm = np.random.default_rng(0).uniform(20, 80, (68, 2))
    with pytest.raises(ValueError, match="landmarks .*wholly outside"):
        find_face(img, 32, 1.2, landmarks=lm * 1e6)
    assert find_face(img, 32, 1.2, box=[10, 10, 60, 70]).source == "box"


def test_dangling_links_and_unreadable_entries_are_counted(tmp_path):
    from cariface.data.formats import read_caricature_data

    root = write_caricature_data(tmp_path / "cd", n=6)
    os.symlink(tmp_path / "gone.jpg", root / "dangling.jpg")
    (root / "dangling.txt").write_text("1 2\n" * 68)
    locked = root / "sub"
    locked.mkdir()
    (locked / "x.jpg").write_bytes(b"")
    recs, skipped = read_caricature_data(root, "all", on_bad_sample="skip")
    assert len(recs) == 6
    assert any(s.startswith("dangling.jpg: ") and "dangling symbolic link" in s for s in skipped)
    if os.geteuid() != 0:  # root reads anything: the permission case needs an ordinary user
        locked.chmod(0)
        try:
            recs, skipped = read_caricature_data(root, "all", on_bad_sample="skip")
        finally:
            locked.chmod(0o755)
        assert any(s.startswith("sub/: ") and "cannot be listed" in s for s in skipped)
    with pytest.raises(FileNotFoundError, match="dangling"):
        read_caricature_data(root, "all", on_bad_sample="error")


def test_skipped_test_images_reach_metrics_json_and_the_summary(tmp_path):
    """A real Lightning test: the bad image is left out, counted by reason, and the others' figures do not move."""
    import lightning as L
    import torch

    from cariface.callbacks.test_report import TestReport
    from cariface.model.module import CariFaceModule
    from cariface.eval.report import run_summary
    from cariface.utils.testing import tiny_template

    sizes = ((64, 80), (120, 100), (300, 220), (90, 90), (200, 150), (150, 120), (100, 100))
    tpl = tiny_template()
    root = write_release(tmp_path / "ds", sizes=sizes, n_test=6, num_vertices=tpl.num_vertices)
    torch.manual_seed(0)
    model = CariFaceModule(template="tiny", image_size=32, encoder={"arch": "resnet18"}, shape_dim=8,
                           decoder_hidden=[8, 8], template_obj=tpl, test_keep_images=0)

    def run(folder, out):
        trainer = L.Trainer(accelerator="cpu", logger=False, enable_progress_bar=False, enable_model_summary=False,
                            callbacks=[TestReport(str(out), grid_images=0)])
        trainer.test(model, datamodule=_dm(folder, template=tpl, num_workers=0))
        return json.loads((out / "metrics.json").read_text())

    clean = run(root, tmp_path / "clean")
    assert clean["test/num_scored"] == 6 and clean["test/num_skipped"] == 0
    (root / "images" / "000003.png").write_bytes(b"")  # one test image now unreadable
    got = run(root, tmp_path / "bad")
    assert got["test/num_scored"] == 5 and got["test/num_skipped"] == 1 and got["test/skipped/unreadable"] == 1
    rows = (tmp_path / "bad" / "test_per_image.csv").read_text().splitlines()
    assert len(rows) == 1 + 5 and not any("000003" in r for r in rows)
    assert "000003" in (tmp_path / "bad" / "test_skipped.csv").read_text()
    # the mean over the 5 good images equals the clean run's per-image errors averaged over the same 5
    import csv

    per = {r["name"]: float(r["nme_iod"]) for r in csv.DictReader(open(tmp_path / "clean" / "test_per_image.csv"))}
    good = [v for k, v in per.items() if "000003" not in k]
    assert got["test/nme_iod"] == pytest.approx(np.mean(good), rel=1e-6)  # float32 convs vary with the batch mix
    assert "test images: 5 scored, 1 skipped (unreadable: 1)" in run_summary(got, tmp_path)
