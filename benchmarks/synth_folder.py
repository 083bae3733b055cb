"""Copy a cached synthetic set's test split into the Caricature-Data layout (image + 68-line .txt).

    python benchmarks/synth_folder.py SET_DIR OUT_DIR [--num 60]
    python -m cariface.eval.transfer CKPT --folder OUT_DIR --scales 1.0 1.2 1.4

``SET_DIR`` is a folder of the synthetic cache (``~/.cache/cariface/synth/synth-<key>``,
named in the training log). Scored through ``cariface.eval.transfer``, the synthetic
test images go through exactly the crop-scale sweep, regions and box ratio of the real
dev set, so the two can be read side by side: a model whose error is flat against the
crop scale on synthetic images but not on real ones reads the face's scale only in
its own world (docs/sim2real.md, "Clothes and short necks").
"""

from __future__ import annotations

import argparse
import shutil
from pathlib import Path

import numpy as np

from cariface.data.formats import write_landmarks


def export(set_dir: Path, out: Path, num: int) -> int:
    """Copy the first ``num`` test samples; returns how many were written."""
    images = (set_dir / "test_images.txt").read_text().split()
    marks = (set_dir / "test_landmarks.txt").read_text().split()
    if len(images) != len(marks):
        raise ValueError(f"{set_dir}: test_images.txt lists {len(images)} files, test_landmarks.txt {len(marks)}")
    out.mkdir(parents=True, exist_ok=True)
    for img, lm in list(zip(images, marks))[:num]:
        points = np.load(set_dir / lm)
        if points.shape != (68, 2):
            raise ValueError(f"{set_dir / lm}: expected (68, 2) landmarks, got {points.shape}")
        src = set_dir / img
        shutil.copy(src, out / src.name)
        write_landmarks(out / f"{src.stem}.txt", points)
    return min(num, len(images))


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("set_dir", type=Path)
    ap.add_argument("out", type=Path)
    ap.add_argument("--num", type=int, default=60)
    args = ap.parse_args(argv)
    n = export(args.set_dir, args.out, args.num)
    print(f"{n} synthetic test samples written to {args.out}")


if __name__ == "__main__":
    main()
