"""Preview grids of the synthetic world (for docs/synthetic.md and for looking at it).

    python -m cariface.synth.preview --out docs/img --rows 4 --cols 6 --seed 0

Not a Hydra app: like the scripts in ``benchmarks/`` it redraws figures of a doc (a grid
size, a seed and an output folder), and its world is the default one.

writes ``synth_preview.png`` (the images) and ``synth_landmarks.png`` (the same
images with the 68 labels: contour points red where they moved to the
silhouette, yellow where they are the fixed vertex, the rest green).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import cv2
import numpy as np

from .world import SynthWorld, merge_settings


def draw_landmarks(image: np.ndarray, landmarks: np.ndarray, silhouette: list[int]) -> np.ndarray:
    """(H, W, 3) uint8 RGB image with dots at (68, 2) landmarks; returns a copy."""
    out = image.copy()
    r = max(1, image.shape[0] // 160)
    for k, (x, y) in enumerate(landmarks):
        col = (255, 40, 40) if k in silhouette else ((255, 220, 0) if k < 17 else (40, 230, 40))
        cv2.circle(out, (int(round(x)), int(round(y))), r, col, -1, lineType=cv2.LINE_AA)
    return out


def grid(images: list[np.ndarray], cols: int) -> np.ndarray:
    """Tile equally sized (H, W, 3) images into rows of ``cols``."""
    rows = [np.concatenate(images[i:i + cols], axis=1) for i in range(0, len(images), cols)]
    return np.concatenate(rows, axis=0)


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="docs/img")
    ap.add_argument("--rows", type=int, default=4)
    ap.add_argument("--cols", type=int, default=6)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--size", type=int, default=224)
    a = ap.parse_args(argv)
    settings = merge_settings({"image_size": a.size})
    world = SynthWorld(settings, a.seed)
    n = a.rows * a.cols
    samples = world.make(list(range(n)))
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    imgs = [s.image for s in samples]
    marked = [draw_landmarks(s.image, s.landmarks, s.meta["silhouette_contour"]) for s in samples]
    for name, g in (("synth_preview.png", grid(imgs, a.cols)), ("synth_landmarks.png", grid(marked, a.cols))):
        cv2.imwrite(str(out / name), cv2.cvtColor(g, cv2.COLOR_RGB2BGR))
    for s in samples:
        print(s.index, s.meta["domain"], s.meta["look"], f"yaw={s.meta['yaw']:.0f}")


if __name__ == "__main__":
    main()
