"""benchmarks/refine_convergence.py: the pass-to-pass crop change table, on a tiny checkpoint and folder."""

from __future__ import annotations

import importlib.util
from pathlib import Path

from PIL import Image

BENCH = Path(__file__).resolve().parents[2] / "benchmarks" / "refine_convergence.py"


def test_convergence_table_has_a_row_per_scale_and_pass_pair(tiny_ckpt, tmp_path, capsys):
    from cariface.data.formats import write_landmarks
    from cariface.data.transforms import to_image
    from cariface.utils.testing import ToyFaceData

    toy = ToyFaceData(num_train=1, num_val=1, num_test=3, image_size=48, seed=4)
    toy.setup()
    root = tmp_path / "cari"
    root.mkdir()
    for i in range(3):
        s = toy.sets["test"][i]
        Image.fromarray(to_image(s["image"])).save(root / f"{i}.png")
        write_landmarks(root / f"{i}.txt", s["landmarks"].double().numpy())
    spec = importlib.util.spec_from_file_location("refine_convergence", BENCH)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    mod.main(["--ckpt", str(tiny_ckpt), "--root", str(root), "--passes", "3", "--scales", "1.0", "1.3"])
    out = capsys.readouterr().out
    rows = [line.split("|")[1:-1] for line in out.splitlines() if line.startswith("| 1")]
    assert [(r[0].strip(), r[1].strip()) for r in rows] == [("1", "2 vs 1"), ("1", "3 vs 2"),
                                                          ("1.3", "2 vs 1"), ("1.3", "3 vs 2")]
    for r in rows:
        med, p90, top, below1, below05, side = (float(x) for x in r[2:])
        assert 0 <= med <= p90 <= top and 0 <= below05 <= below1 <= 1 and side > 0
    assert "3 pictures per scale" in out
