"""Template figures (cariface.assets.stats) and the preview picture (cariface.assets.preview)."""

from __future__ import annotations

import numpy as np
import pytest

from cariface.assets.preview import plot_template
from cariface.assets.stats import mesh_stats, triangle_angles_deg
from cariface.geometry.template import Template


def right_triangle_grid(n: int = 6) -> Template:
    xs, ys = np.meshgrid(np.arange(n, dtype=float), np.arange(n, dtype=float))
    v = np.stack([xs.ravel(), ys.ravel(), np.zeros(n * n)], axis=1)
    f = []
    for r in range(n - 1):
        for c in range(n - 1):
            a, b, d, e = r * n + c, r * n + c + 1, (r + 1) * n + c, (r + 1) * n + c + 1
            f += [(a, b, e), (a, e, d)]
    return Template(v, np.array(f), name="grid")


def test_angles_of_known_triangles():
    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0.5, np.sqrt(3) / 2, 0]], float)
    ang = triangle_angles_deg(v, np.array([[0, 1, 2], [0, 1, 3]]))
    assert ang[0] == pytest.approx([90, 45, 45])
    assert ang[1] == pytest.approx([60, 60, 60])


def test_mesh_stats_on_a_right_triangle_grid():
    t = right_triangle_grid(6)
    s = mesh_stats(t)
    assert s["vertices"] == 36 and s["triangles"] == 50 and s["boundary_loops"] == (20,)
    assert s["min_angle_deg"] == pytest.approx(45) and s["max_angle_deg"] == pytest.approx(90)
    # cot(90) = 0 and cot(45) = 1: no negative weights; edges = 3 F/2 + boundary/2
    assert s["negative_cot_weight_fraction"] == 0.0 and s["edges"] == (3 * 50 + 20) // 2
    assert s["edge_length_mean_min_max"][1] == pytest.approx(1.0)
    assert s["edge_length_mean_min_max"][2] == pytest.approx(np.sqrt(2))
    c = t.vertices - t.vertices.mean(0)
    assert s["rms_radius"] == pytest.approx(np.sqrt((c**2).sum(1).mean()))


def test_preview_writes_a_png(tmp_path):
    t = right_triangle_grid(8)
    t = Template(t.vertices + [0, 0, 0.1], t.faces, landmarks=np.arange(68) % 64,
                 contour_candidates=np.arange(17 * 3).reshape(17, 3) % 64, name="grid")
    out = plot_template(t, tmp_path / "img" / "t.png")
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and out.stat().st_size > 10_000
