"""The reference mesh (template) and its readers and writers.

CONTRACT (implemented by the assets/template work; the fields are fixed):

    Template(
        vertices: (V, 3) float64 ndarray, template units, centroid at origin,
                  y up, +z towards the viewer, RMS radius about 0.5,
        faces: (F, 3) int64 ndarray, counter-clockwise seen from outside (+z),
        landmarks: (68,) int64 ndarray or None, iBUG-68 order, 0-based vertex ids,
        contour_candidates: (17, K) int64 ndarray or None, row j = candidates of
                  contour landmark j, ordered back of the face -> front,
        mirror: (V,) int64 ndarray or None, left/right mirror vertex of each vertex,
        name: str,
    )

    load_template("bfm" | folder | mean_face.obj path) -> Template
    read_obj(path) -> (vertices (V,3) float64, faces (F,3) int64)
    write_obj(path, vertices, faces)        # atomic; read_obj(write_obj(x)) == x
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np


@dataclass(frozen=True)
class Template:
    """A fixed-topology reference mesh with its semantic vertex ids (shapes in module docstring)."""

    vertices: np.ndarray
    faces: np.ndarray
    landmarks: np.ndarray | None = None
    contour_candidates: np.ndarray | None = None
    mirror: np.ndarray | None = None
    name: str = "template"
    extras: dict = field(default_factory=dict, compare=False, repr=False)

    @property
    def num_vertices(self) -> int:
        return int(self.vertices.shape[0])
