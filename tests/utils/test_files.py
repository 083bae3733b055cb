"""Atomic writes leave either the old file or the new one, never a partial one."""

from __future__ import annotations

import numpy as np
import pytest

from cariface.utils.files import atomic_path, atomic_save_npz, atomic_write_text, cache_root


def test_failed_write_keeps_the_old_file_and_leaves_no_temp(tmp_path):
    target = tmp_path / "sub" / "report.json"
    atomic_write_text(target, "old")
    with pytest.raises(RuntimeError):
        with atomic_path(target) as tmp:
            tmp.write_text("half")
            raise RuntimeError("killed")
    assert target.read_text() == "old"
    assert [p.name for p in target.parent.iterdir()] == ["report.json"]


def test_temp_name_keeps_the_suffix_for_format_by_extension_writers(tmp_path):
    import cv2

    target = tmp_path / "img.png"
    with atomic_path(target) as tmp:
        assert tmp.suffix == ".png" and tmp.parent == tmp_path
        assert cv2.imwrite(str(tmp), np.full((4, 5, 3), 7, np.uint8))
    assert cv2.imread(str(target)).shape == (4, 5, 3)


def test_npz_round_trip_and_cache_root_from_environment(tmp_path, monkeypatch):
    atomic_save_npz(tmp_path / "a.npz", x=np.arange(3))
    with np.load(tmp_path / "a.npz") as z:
        assert z["x"].tolist() == [0, 1, 2]
    monkeypatch.setenv("CARIFACE_CACHE", str(tmp_path / "c"))
    assert cache_root() == tmp_path / "c"
