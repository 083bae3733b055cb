"""Tiny on-the-fly data for the data tests: dot images, a mirror-symmetric template, dataset folders."""

from __future__ import annotations

import itertools
import json
from pathlib import Path

import cv2
import numpy as np

LEVELS = (0, 55, 110, 165, 220)
PALETTE = np.array(
    [c for c in itertools.product(LEVELS, repeat=3) if len(set(c)) > 1][:68], dtype=np.uint8
)  # 68 distinct colours, none grey-on-white ambiguous; white (255) background differs by >= 35
TOL = 25


def dot_landmarks(width: int = 300, height: int = 260, seed: int = 0) -> np.ndarray:
    """(68, 2) integer pixel positions on a jittered grid, at least ~18 px apart."""
    rng = np.random.default_rng(seed)
    xs = np.linspace(70, width - 70, 9)
    ys = np.linspace(50, height - 50, 8)
    grid = np.array([(x, y) for y in ys for x in xs])[:68]
    return np.round(grid + rng.uniform(-2, 2, grid.shape))


def dot_image(landmarks: np.ndarray, width: int = 300, height: int = 260, radius: int = 4) -> np.ndarray:
    """(H, W, 3) uint8 white image with a disc of PALETTE[k] centred on landmark k."""
    img = np.full((height, width, 3), 255, np.uint8)
    yy, xx = np.mgrid[0:height, 0:width]
    for k, (x, y) in enumerate(landmarks):
        img[(xx - x) ** 2 + (yy - y) ** 2 <= radius**2] = PALETTE[k]
    return img


def dot_centroids(img: np.ndarray, expected: np.ndarray, colours: np.ndarray = PALETTE, window: int = 9) -> np.ndarray:
    """(K, 2) centroid (x, y) of the pixels of colour k within ``window`` px of expected[k] (NaN where none).

    The window keeps blended edge pixels of other dots (a colour mixed with the white
    background can come close to another palette colour) out of the measurement;
    dots are about 20 px apart, so a point more than a few px off its dot still fails.
    """
    out = np.full((len(colours), 2), np.nan)
    yy, xx = np.mgrid[0 : img.shape[0], 0 : img.shape[1]]
    for k in range(len(colours)):
        diff = np.abs(img.astype(int) - colours[k].astype(int)).max(-1)
        near = (xx - expected[k][0]) ** 2 + (yy - expected[k][1]) ** 2 <= window**2
        m = (diff <= TOL) & near
        if m.any():
            out[k] = xx[m].mean(), yy[m].mean()
    return out


def sym_template(n: int = 5):
    """A tiny left/right-symmetric Template (an n x n cap, V = n * n) with its mirror map."""
    from cariface.geometry.template import Template
    from tests.conftest import cap_mesh

    v, f = cap_mesh(n)
    ij = np.arange(n * n).reshape(n, n)
    mirror = ij[:, ::-1].reshape(-1)  # column j <-> n - 1 - j, i.e. x <-> -x
    return Template(vertices=v, faces=f, mirror=mirror, name="sym")


def random_landmarks(w: int, h: int, rng) -> np.ndarray:
    """(68, 2) float landmarks inside the central part of a w x h image."""
    return rng.uniform([0.2 * w, 0.2 * h], [0.8 * w, 0.8 * h], (68, 2))


def write_release(
    root: Path, sizes=((64, 80), (120, 100), (300, 220), (90, 90), (200, 150), (150, 260)),
    n_test: int = 2, num_vertices: int = 25, seed: int = 0, domains=None, vertex_layout: str = "3V",
) -> Path:
    """A tiny release-layout folder: images (w, h) of random colours, landmarks inside, (3, V) vertices.

    The last ``n_test`` samples form the test split. ``domains`` (list) writes meta/STEM.json.
    """
    rng = np.random.default_rng(seed)
    for sub in ("images", "landmarks", "vertices", "meta"):
        (root / sub).mkdir(parents=True, exist_ok=True)
    lists = {k: [] for k in ("train_images", "train_landmarks", "train_vertex", "test_images", "test_landmarks",
                             "test_vertex")}
    for i, (w, h) in enumerate(sizes):
        stem = f"{i:06d}"
        img = rng.integers(0, 255, (h, w, 3), dtype=np.uint8)
        cv2.imwrite(str(root / "images" / f"{stem}.png"), img)
        np.save(root / "landmarks" / f"{stem}.npy", random_landmarks(w, h, rng))
        v = rng.normal(size=(num_vertices, 3))
        np.save(root / "vertices" / f"{stem}.npy", v.T if vertex_layout == "3V" else v)
        if domains is not None:
            (root / "meta" / f"{stem}.json").write_text(json.dumps({"domain": domains[i]}))
        split = "test" if i >= len(sizes) - n_test else "train"
        lists[f"{split}_images"].append(f"images/{stem}.png")
        lists[f"{split}_landmarks"].append(f"landmarks/{stem}.npy")
        lists[f"{split}_vertex"].append(f"vertices/{stem}.npy")
    for k, lines in lists.items():
        (root / f"{k}.txt").write_text("\n".join(lines) + "\n")
    return root


def write_caricature_data(root: Path, n: int = 10, seed: int = 0, subfolders: bool = False) -> Path:
    """A Caricature-Data folder: N.jpg with N.txt (68 lines 'x y')."""
    rng = np.random.default_rng(seed)
    for i in range(n):
        folder = root / (f"part{i % 2}" if subfolders else "")
        folder.mkdir(parents=True, exist_ok=True)
        w, h = int(rng.integers(64, 200)), int(rng.integers(64, 200))
        cv2.imwrite(str(folder / f"{i}.jpg"), rng.integers(0, 255, (h, w, 3), dtype=np.uint8))
        np.savetxt(folder / f"{i}.txt", random_landmarks(w, h, rng), fmt="%.3f")
    return root
