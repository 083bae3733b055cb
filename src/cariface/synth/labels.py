"""2D landmark labels of a posed synthetic face, with silhouette-aware contour points.

Landmarks 17..67 are the projections of the template's landmark vertices.
Contour landmarks 0..16 follow what an annotator marks: on the side facing the
camera the fixed (frontal) landmark vertex; where the face turns away (the
fixed vertex's camera-frame normal has z <= ``threshold``), the point of the
occluding contour on that landmark's candidate line
(``template.contour_candidates``, back -> front): the point, interpolated
between consecutive candidates, where the camera-frame normal z changes sign
from facing away to facing the camera. With several crossings the one that
projects furthest out from the face centre wins.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from .render import project_points


class Labels(NamedTuple):
    """landmarks (68, 2) float64 crop pixels; silhouette (17,) bool, True where a
    contour landmark was moved to the occluding contour; points (68, 3) the
    labelled 3D points, template frame (canonical, before the pose)."""

    landmarks: np.ndarray
    silhouette: np.ndarray
    points: np.ndarray


def vertex_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Unit area-weighted vertex normals: (V, 3), (F, 3) -> (V, 3)."""
    p = vertices[faces]
    fn = np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])
    n = np.zeros_like(vertices)
    for k in range(3):
        np.add.at(n, faces[:, k], fn)
    return n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)


def _silhouette_point(cand: np.ndarray, nz: np.ndarray, pix: np.ndarray, centre: np.ndarray,
                      verts: np.ndarray) -> np.ndarray:
    """3D point of the occluding contour along one candidate line (K candidates, back -> front)."""
    best, best_out = None, -np.inf
    for k in range(len(cand) - 1):
        a, b = nz[k], nz[k + 1]
        if a <= 0.0 < b:
            t = a / (a - b)
            p3 = verts[cand[k]] + t * (verts[cand[k + 1]] - verts[cand[k]])
            p2 = pix[k] + t * (pix[k + 1] - pix[k])
            out = float(np.linalg.norm(p2 - centre))
            if out > best_out:
                best, best_out = p3, out
    if best is not None:
        return best
    # no crossing: the whole line faces the camera (the contour lies further
    # back, the back-most candidate is the best we have) or faces away (use the front-most)
    return verts[cand[0]] if nz[0] > 0 else verts[cand[-1]]


def landmark_labels(vertices: np.ndarray, pose: np.ndarray, template, normals: np.ndarray | None = None,
                    threshold: float = 0.05) -> Labels:
    """Labels of one posed mesh.

    Args:
        vertices: (V, 3) deformed mesh, canonical frame, template units.
        pose: (6,) pose vector ``[s, r_x, r_y, r_z, t_x, t_y]`` (see cariface.geometry.camera).
        template: the Template (landmarks (68,), contour_candidates (17, K)).
        normals: (V, 3) unit vertex normals of ``vertices`` (computed if None).
        threshold: camera-frame normal z above which a contour landmark keeps its fixed vertex.
    Returns:
        :class:`Labels`.
    """
    vertices = np.asarray(vertices, dtype=np.float64)
    if vertices.ndim != 2 or vertices.shape != (template.num_vertices, 3):
        raise ValueError(f"vertices must have shape ({template.num_vertices}, 3), got {vertices.shape}")
    if template.landmarks is None or len(template.landmarks) != 68:
        raise ValueError(f"template {template.name!r} needs 68 landmark vertex ids")
    pose = np.asarray(pose, dtype=np.float64)
    if pose.shape != (6,):
        raise ValueError(f"pose must have shape (6,), got {pose.shape}")
    lm = np.asarray(template.landmarks, dtype=np.int64)
    points = vertices[lm].copy()
    sil = np.zeros(17, dtype=bool)
    cands = template.contour_candidates
    if cands is not None:
        if normals is None:
            normals = vertex_normals(vertices, np.asarray(template.faces))
        _, _, R = project_points(vertices[:1], pose)
        nz_all = normals @ R[2]  # camera-frame z of every normal
        centre = pose[4:6]
        for j in range(17):
            if nz_all[lm[j]] > threshold:
                continue
            cand = np.asarray(cands[j], dtype=np.int64)
            pix, _, _ = project_points(vertices[cand], pose)
            points[j] = _silhouette_point(cand, nz_all[cand], pix, centre, vertices)
            sil[j] = True
    pix, _, _ = project_points(points, pose)
    return Labels(pix, sil, points)
