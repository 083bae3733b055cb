"""Preview grid for docs/sim2real.md: synthetic samples (top rows) beside real dev caricatures (bottom row).

    python benchmarks/sim2real_preview.py [--out docs/img/sim2real_preview.png] [--real ../shared/reference/caricature_data_dev]
                                          [--experiment transfer]

The synthetic rows are samples 0-11 of the current generator's default mix (seed 0), or
of the world an experiment config sets (its ``data.synthetic`` settings, e.g. the
``transfer`` recipe's caricature proportions); the real row is the first six dev images
by number, letterboxed to the same tiles.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import cv2
import numpy as np


def tile(img: np.ndarray, size: int) -> np.ndarray:
    h, w = img.shape[:2]
    s = size / max(h, w)
    im = cv2.resize(img, (max(1, int(w * s)), max(1, int(h * s))), interpolation=cv2.INTER_AREA)
    out = np.full((size, size, 3), 255, np.uint8)
    y, x = (size - im.shape[0]) // 2, (size - im.shape[1]) // 2
    out[y:y + im.shape[0], x:x + im.shape[1]] = im
    return out


def main() -> None:
    from cariface.synth.world import SynthWorld, experiment_settings, merge_settings

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", default="docs/img/sim2real_preview.png")
    ap.add_argument("--real", type=Path, default=Path("../shared/reference/caricature_data_dev"))
    ap.add_argument("--size", type=int, default=160)
    ap.add_argument("--experiment", default=None, help="an experiment config whose data.synthetic world to draw")
    a = ap.parse_args()
    settings = experiment_settings(a.experiment) if a.experiment else {}
    settings["image_size"] = a.size
    syn = [s.image for s in SynthWorld(merge_settings(settings), 0).make(list(range(12)))]
    files = sorted(a.real.glob("*.jpg"), key=lambda p: int(p.stem) if p.stem.isdigit() else 0)[:6]
    real = [tile(cv2.cvtColor(cv2.imread(str(f)), cv2.COLOR_BGR2RGB), a.size) for f in files]
    grid = np.vstack([np.hstack(syn[:6]), np.hstack(syn[6:12]), np.hstack(real)])
    cv2.imwrite(a.out, cv2.cvtColor(grid, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_PNG_COMPRESSION, 9])
    print(f"written {a.out}")


if __name__ == "__main__":
    main()
