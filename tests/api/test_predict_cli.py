"""The predict command: a folder with a corrupt and a face-less image, exit status, resuming after an interruption."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import numpy as np
import pytest
from PIL import Image

from .conftest import face_picture


def _folder(path, n_good: int = 2):
    path.mkdir()
    for i in range(n_good):
        Image.fromarray(face_picture(80 + 10 * i, 100, seed=i)).save(path / f"good{i}.png")
    Image.fromarray(np.full((60, 60, 3), 128, np.uint8)).save(path / "blank.jpg")  # no face to find
    (path / "corrupt.jpg").write_bytes(b"\xff\xd8 not really a jpeg")
    return path


def test_folder_reports_corrupt_and_faceless_and_exit_status(tiny_ckpt, tmp_path):
    src = _folder(tmp_path / "in")
    env = {**os.environ, "WANDB_MODE": "disabled"}
    cmd = [sys.executable, "-m", "cariface.predict", f"ckpt_path={tiny_ckpt}", f"input={src}",
           f"out={tmp_path / 'out'}", "detector=auto", "progress=false"]
    res = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stderr[-3000:]
    summary = json.loads((tmp_path / "out/summary.json").read_text())
    assert summary["images"] == 4 and summary["done"] == 3
    assert list(summary["skipped"]) == ["corrupt.jpg"] and "corrupt.jpg" in summary["skipped"]["corrupt.jpg"]
    assert "blank.jpg" in summary["face_not_found"]
    blank = json.loads((tmp_path / "out/blank.json").read_text())
    assert blank["box_source"] == "whole_image" and blank["detector"] == "auto" and blank["detector_stage"] is None
    # the face-less image went through the whole chain, in order (BlazeFace and the CNN stage where installed)
    stages = [t["stage"] for t in blank["detector_stages"]]
    skipped = blank.get("detector_stages_skipped", {})
    first = [] if "blazeface" in skipped else ["blazeface"]
    assert stages[:len(first) + 2] == first + ["dlib_hog", "dlib_hog_retry"]
    assert stages[len(first) + 2:] == ([] if "dlib_mmod" in skipped else ["dlib_mmod"])
    # every processed image is listed under how its box was found
    assert sorted(sum(summary["found_by"].values(), [])) == ["blank.jpg", "good0.png", "good1.png"]
    assert "blank.jpg" in summary["found_by"]["whole_image"]
    for stem in ("good0", "good1", "blank"):
        for suffix in (".txt", ".obj", "_canonical.obj", "_overlay.jpg", ".json"):
            assert (tmp_path / "out" / f"{stem}{suffix}").stat().st_size > 0, stem + suffix
    # nothing processable: non-zero exit
    bad = tmp_path / "bad"
    bad.mkdir()
    (bad / "x.png").write_bytes(b"nope")
    cmd = [sys.executable, "-m", "cariface.predict", f"ckpt_path={tiny_ckpt}", f"input={bad}",
           f"out={tmp_path / 'out2'}", "detector=none", "progress=false"]
    res = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=600)
    assert res.returncode == 1 and "no image could be processed" in res.stderr + res.stdout


def test_interrupted_run_resumes(tiny_ckpt, tmp_path):
    from cariface import Predictor
    from cariface.detect import BoxCalibration

    class StopsAtThird:  # a detector that is interrupted (Ctrl-C) on the third image
        name, calibration, calls = "stops", BoxCalibration(), 0

        def detect(self, rgb):
            StopsAtThird.calls += 1
            if StopsAtThird.calls == 3:
                raise KeyboardInterrupt
            return np.zeros((0, 5))

    src = _folder(tmp_path / "in", n_good=3)
    out = tmp_path / "out"
    p = Predictor.from_checkpoint(tiny_ckpt, detector=StopsAtThird(), refine_passes=0)
    with pytest.raises(KeyboardInterrupt):
        p.save_folder(src, out, batch_size=1, progress=False)
    done = sorted(f.name for f in out.glob("*.json"))
    # sorted order: blank, corrupt (not decodable, no detection), good0, then good1 is interrupted
    assert done == ["blank.json", "good0.json"]
    assert not (out / "good1.txt").exists()
    assert not [f for f in out.iterdir() if ".tmp" in f.name]  # no half-written file
    first = {f.name: f.stat().st_mtime_ns for f in out.iterdir()}
    summary = Predictor.from_checkpoint(tiny_ckpt, refine_passes=0).save_folder(src, out, progress=False)
    assert summary["already_done"] == 2 and summary["done"] == 2 and list(summary["skipped"]) == ["corrupt.jpg"]
    assert all((out / n).stat().st_mtime_ns == t for n, t in first.items())  # finished files untouched
    again = Predictor.from_checkpoint(tiny_ckpt, refine_passes=0).save_folder(src, out, redo=True, progress=False)
    assert again["already_done"] == 0 and again["done"] == 4
