"""Vertex files: a mesh written as .obj reads back as the release's vertices."""

from __future__ import annotations

import numpy as np
import pytest

from cariface.data.formats import read_vertices


def test_obj_vertex_files(tmp_path):
    from cariface.geometry.template import write_obj

    v = np.random.default_rng(0).normal(size=(7, 3))
    write_obj(tmp_path / "m.obj", v, np.array([[0, 1, 2], [2, 3, 4]]))
    np.testing.assert_allclose(read_vertices(tmp_path / "m.obj", 7), v, atol=1e-6)
    with pytest.raises(ValueError, match="m.obj"):
        read_vertices(tmp_path / "m.obj", 8)
