"""Diagnostic: a landmark folder's images with everything outside a square around the face painted flat.

    python benchmarks/mask_context.py OUT_DIR [--keep 1.2] [--fill grey|border]
                                      [--folder ../shared/reference/caricature_data_dev]
    python -m cariface.eval.transfer CKPT --folder OUT_DIR --scales 1.0 1.2 1.4

The kept square is ``--keep`` x the larger side of the ground-truth landmarks' box
(the crop rule's square), so this uses the labels: it is a diagnosis of what in a
wide crop hurts (the picture around the face, or the face's smaller size in the
crop), never a protocol whose figures are a model's score. The flat edge also sits
at a known ratio to the landmark box, which a network could read; docs/sim2real.md
says so beside the figures. ``--fill grey`` paints 128 grey; ``border`` the median
colour of the kept square's border.
"""

from __future__ import annotations

import argparse
import shutil
from pathlib import Path

import cv2
import numpy as np

from cariface.data.context import kept_window, mask_outside_square
from cariface.data.crop import square_from_landmarks
from cariface.data.formats import read_landmarks


def mask_image(image: np.ndarray, landmarks: np.ndarray, keep: float, fill: str) -> np.ndarray:
    """(H, W, 3) uint8 copy with the pixels outside the kept square painted flat."""
    cx, cy, side = square_from_landmarks(landmarks, keep)
    h, w = image.shape[:2]
    r0, r1, c0, c1 = kept_window(h, w, cx, cy, side)
    if r1 <= r0 or c1 <= c0:
        raise ValueError(f"the kept square {c0}:{c1} x {r0}:{r1} lies outside the {w} x {h} image")
    if fill == "grey":
        colour = (128, 128, 128)
    else:
        ring = np.concatenate([image[r0, c0:c1], image[r1 - 1, c0:c1], image[r0:r1, c0], image[r0:r1, c1 - 1]])
        colour = tuple(int(v) for v in np.median(ring, axis=0))
    return mask_outside_square(image, cx, cy, side, colour).copy()


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("out", type=Path)
    ap.add_argument("--folder", type=Path, default=Path("../shared/reference/caricature_data_dev"))
    ap.add_argument("--keep", type=float, default=1.2)
    ap.add_argument("--fill", choices=("grey", "border"), default="grey")
    a = ap.parse_args(argv)
    a.out.mkdir(parents=True, exist_ok=True)
    n = 0
    for img in sorted(a.folder.glob("*.jpg")):
        image = cv2.imread(str(img))
        if image is None:
            raise ValueError(f"{img}: not a readable image")
        lm = read_landmarks(img.with_suffix(".txt"))
        cv2.imwrite(str(a.out / img.name), mask_image(image, lm, a.keep, a.fill))
        shutil.copy(img.with_suffix(".txt"), a.out / f"{img.stem}.txt")
        n += 1
    print(f"{n} images written to {a.out} (outside {a.keep} x the landmark box painted {a.fill})")


if __name__ == "__main__":
    main()
