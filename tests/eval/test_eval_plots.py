"""CED plot and landmark grid: real PNG files, decoded and checked for the drawn colours."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from cariface.eval.plots import draw_landmarks_grid, plot_ced, to_uint8_images


def _read_rgb(path):
    img = cv2.imread(str(path), cv2.IMREAD_COLOR)
    assert img is not None, f"{path} is not a readable image"
    return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)


def test_plot_ced_writes_a_png(tmp_path):
    rng = np.random.default_rng(0)
    path = plot_ced({"model": rng.uniform(0, 0.1, 50), "mean shape": rng.uniform(0.05, 0.2, 50)},
                    tmp_path / "plots" / "ced_nme_iod.png", threshold=0.1, key="nme_iod")
    img = _read_rgb(path)
    assert img.shape[0] > 200 and img.shape[1] > 200
    assert img.std() > 10  # not a blank canvas
    assert sorted(p.name for p in path.parent.iterdir()) == ["ced_nme_iod.png"]
    with pytest.raises(ValueError, match="at least one"):
        plot_ced({}, tmp_path / "x.png", threshold=0.1)


def _grid_mesh(n: int = 12, lo: float = 20.0, hi: float = 100.0):
    u = np.linspace(lo, hi, n)
    xx, yy = np.meshgrid(u, u)
    pts = np.stack([xx.ravel(), yy.ravel()], axis=1)
    idx = np.arange(n * n).reshape(n, n)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel(), idx[1:, :-1].ravel(), idx[1:, 1:].ravel()
    faces = np.concatenate([np.stack([a, b, c], 1), np.stack([b, d, c], 1)])
    return pts, faces


def test_draw_landmarks_grid_colours_and_layout(tmp_path):
    n, h, w = 5, 120, 120
    images = np.full((n, h, w, 3), 60, np.uint8)
    rng = np.random.default_rng(1)
    gt = rng.uniform(10, 110, size=(n, 68, 2))
    pred = gt + 3.0
    pts, faces = _grid_mesh()
    mesh = np.broadcast_to(pts, (n, *pts.shape)).copy()
    path = draw_landmarks_grid(images, gt, pred, tmp_path / "grid.png", mesh_points=mesh, faces=faces,
                               max_images=4, tile=240, labels=[f"#{i}" for i in range(n)])
    img = _read_rgb(path)
    assert img.shape == (2 * 240 + 2, 2 * 240 + 2, 3)  # 4 of 5 images, 2 x 2, 2 px gaps
    r, g, b = (img[..., k].astype(int) for k in range(3))
    assert ((g > 150) & (r < 80) & (b < 80)).sum() > 100  # green ground truth
    assert ((r > 150) & (g < 80) & (b < 80)).sum() > 100  # red prediction
    # the wireframe tints the mesh square of the first tile towards light blue
    tile0 = img[:240, :240].astype(int)
    inside, outside = tile0[100:180, 100:180, 2], tile0[220:238, 220:238, 2]
    assert inside.mean() > outside.mean() + 5
    # without faces: one tinted dot per mesh point, no prediction drawn
    one = np.full((1, h, w, 3), 60, np.uint8)
    dot = np.array([[[30.0, 90.0]]])  # one mesh point at x 30, y 90 of the 120-px image
    gt_far = np.full((1, 68, 2), 5.0)  # all ground truth at the top-left corner
    draw_landmarks_grid(one, gt_far, None, tmp_path / "dots.png", mesh_points=dot, tile=120)
    dots = _read_rgb(tmp_path / "dots.png").astype(int)
    assert dots.shape == (120, 120, 3)  # one tile, no gaps
    assert dots[90, 30, 2] > 60 + 20 and np.abs(dots[60, 60] - 60).max() <= 1  # tint only at the point
    r2, g2, b2 = (dots[..., k] for k in range(3))
    assert ((r2 > 150) & (g2 < 80) & (b2 < 80)).sum() == 0  # pred=None draws no red
    assert ((g2 > 150) & (r2 < 80) & (b2 < 80))[:12, :12].sum() > 10  # the green points at (5, 5)


def test_draw_landmarks_grid_rejects_bad_input(tmp_path):
    images = np.zeros((2, 50, 50, 3), np.uint8)
    lm = np.zeros((2, 68, 2))
    with pytest.raises(ValueError, match="uint8"):
        draw_landmarks_grid(images.astype(np.float32), lm, lm, tmp_path / "a.png")
    with pytest.raises(ValueError, match=r"gt must have shape \(2, 68, 2\)"):
        draw_landmarks_grid(images, lm[:, :60], lm, tmp_path / "a.png")
    with pytest.raises(ValueError, match="faces"):
        draw_landmarks_grid(images, lm, lm, tmp_path / "a.png", faces=np.zeros((1, 3), int))
    with pytest.raises(ValueError, match="outside"):
        draw_landmarks_grid(images, lm, lm, tmp_path / "a.png", mesh_points=np.zeros((2, 3, 2)),
                            faces=np.array([[0, 1, 5]]))


def test_to_uint8_images_undoes_imagenet_normalisation():
    rgb = np.array([0.485, 0.456, 0.406])
    batch = np.zeros((1, 3, 4, 5), np.float32)  # ImageNet-normalised zeros = the mean colour
    out = to_uint8_images(batch, imagenet_normalized=True)
    assert out.shape == (1, 4, 5, 3) and out.dtype == np.uint8
    np.testing.assert_array_equal(out[0, 0, 0], np.round(rgb * 255).astype(np.uint8))
    with pytest.raises(ValueError, match=r"\(N, 3, H, W\)"):
        to_uint8_images(np.zeros((4, 5)))


def test_unique_edges_match_numpys_unique_pairs():
    """Each edge of the triangles once, (low, high), in the order of np.unique over the sorted pairs."""
    from cariface.eval.plots import _unique_edges

    rng = np.random.default_rng(0)
    faces = rng.integers(0, 3000, size=(2000, 3))
    faces[:50] = faces[50:100][:, ::-1]  # shared edges, the other way round
    e = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    want = np.unique(np.sort(e, axis=1), axis=0)
    got = _unique_edges(faces)
    assert len(got) < len(e)  # the repeated edges were merged
    np.testing.assert_array_equal(got, want)
    assert _unique_edges(np.zeros((0, 3), np.int64)).shape == (0, 2)
