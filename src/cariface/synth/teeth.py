"""Rows of teeth in open mouths: the mouth's cap painted from a patch of its own.

Real caricatures grin: the open mouth is full of teeth, upper and often lower rows
following the lips, sometimes a tongue. The renderer closes the mouth hole with a
cap, a fan of triangles around one extra vertex. The cap shares its rim with the
lips, so it reads the paint map only along the thin inner-lip line, and the map
can show no more than a dark band and one streak of teeth.

Here the cap's rim gets vertices of its own (:class:`MouthPatchMesh`). Their
positions and normals are copies of the lip vertices', and their paint coordinates
lie on a disc in a corner of the paint map that no face triangle uses. The disc's
upper arc is the upper lip and its lower arc the lower lip. Teeth are then painted
as annular sectors on the disc (:func:`paint_teeth`), and in the image they follow
the lips of the open mouth. The lips, the shading and the labels are untouched.
Only the cap's pixels change.

Knobs (``settings["teeth"]``, off by default, so older sets are reproduced sample for
sample):

* ``rows``: probability that a sample's mouth is painted this way;
* ``lower``: of those, the share with a lower row as well;
* ``tongue``: of those, the share with a tongue.

A sample's teeth draw their random numbers from their own stream (seed, index), so
with the knob on the rest of the picture is the picture without it.
"""

from __future__ import annotations

import cv2
import numpy as np

from .render import RenderMesh

TEETH_OFF = {"rows": 0.0, "lower": 0.6, "tongue": 0.4}
"""The knobs' defaults: no painted rows (older sets unchanged)."""

_THROAT = np.array([55.0, 18.0, 24.0])
_TEETH = np.array([238.0, 232.0, 214.0])


def uv_footprint(uv: np.ndarray, faces: np.ndarray, size: int) -> np.ndarray:
    """(size, size) bool: the paint-map texels under any of ``faces`` ((F, 3) ids into ``uv`` (N, 2) in [0, 1])."""
    mask = np.zeros((size, size), np.uint8)
    for tri in np.round(np.asarray(uv)[faces] * size * 16).astype(np.int32):
        cv2.fillConvexPoly(mask, tri, 255, lineType=cv2.LINE_8, shift=4)
    return mask > 0


def free_disc(used: np.ndarray, margin: float = 4.0) -> tuple[np.ndarray, float]:
    """The largest disc of texels clear of ``used`` (H, W) bool and the map's border by ``margin`` px.

    Returns:
        (centre (2,) px as (x, y), radius px).
    """
    free = np.pad(~used, 1, constant_values=False).astype(np.uint8)  # the border counts as used
    dist = cv2.distanceTransform(free, cv2.DIST_L2, 5)[1:-1, 1:-1]
    y, x = np.unravel_index(int(dist.argmax()), dist.shape)
    return np.array([float(x), float(y)]), float(dist[y, x]) - margin


class MouthPatchMesh:
    """The world's :class:`RenderMesh` with rim vertices of its own for the mouth cap (the renderer reads
    ``faces``; ``extend``, ``vertex_normals`` and ``num_vertices`` are the RenderMesh's, widened).

    The render vertices are the base mesh's (the template's and the caps' centres)
    followed by copies of the mouth loop's L vertices; only the mouth cap's faces use
    the copies. :meth:`extend` and :meth:`vertex_normals` give the copies their
    originals' positions and normals, so the geometry and the shading are the base
    mesh's to the bit; only the paint coordinates differ (:attr:`uv`).

    Args:
        base: the world's RenderMesh.
        template_vertices: (V, 3) template vertices (finds the mouth loop and lays out the disc).
        mouth_ids: vertex ids of the inner-lip landmarks (60-67).
        base_uv: (V + caps, 2) the base mesh's paint coordinates in [0, 1].
        paint_size: side of the paint map, px.
    Raises:
        ValueError: the template has no cap near the inner lips, or the paint map has no free corner.
    """

    def __init__(self, base: RenderMesh, template_vertices: np.ndarray, mouth_ids, base_uv: np.ndarray,
                 paint_size: int):
        if not base.caps:
            raise ValueError("the render mesh has no capped holes, so there is no mouth cap to paint")
        v = np.asarray(template_vertices, dtype=np.float64)
        target = v[np.asarray(mouth_ids)].mean(0)
        k = int(np.argmin([np.linalg.norm(v[loop].mean(0) - target) for loop in base.caps]))
        self.base, self.cap_index, self.loop = base, k, base.caps[k]
        self.num_vertices = base.num_vertices
        n_base = base.num_vertices + len(base.caps)
        n_faces = len(base.faces) - sum(len(c) for c in base.caps)  # the template's own, before the caps
        start = n_faces + sum(len(c) for c in base.caps[:k])
        block = slice(start, start + len(self.loop))
        copies = np.arange(n_base, dtype=np.int64)  # id -> id, the rim -> its copies
        copies[self.loop] = n_base + np.arange(len(self.loop))
        faces = base.faces.astype(np.int64)
        faces[block] = copies[faces[block]]
        self.faces = faces.astype(np.int32)
        # the disc: a free corner of the paint map, clear of every face triangle's texels
        used = uv_footprint(base_uv, faces[:n_faces], paint_size)
        self.disc_centre, self.disc_radius = free_disc(used)
        if self.disc_radius < 6.0:
            raise ValueError(f"the {paint_size} px paint map has no free corner for the mouth patch "
                             f"(largest clear disc {self.disc_radius:.1f} px)")
        # rim vertex -> angle around the loop's centre with the loop's extents normalised, so a thin
        # mouth slit spreads over the whole disc; upper lip (template y up) -> the disc's top (map row up)
        p = v[self.loop, :2] - v[self.loop, :2].mean(0)
        half = np.maximum(np.abs(p).max(0), 1e-9)
        theta = np.arctan2(p[:, 1] / half[1], p[:, 0] / half[0])
        rim = self.disc_centre + self.disc_radius * np.stack([np.cos(theta), -np.sin(theta)], 1)
        self.uv = np.asarray(base_uv, dtype=np.float64).copy()
        self.uv[base.num_vertices + k] = self.disc_centre / paint_size
        self.uv = np.concatenate([self.uv, rim / paint_size])

    def with_rim(self, values: np.ndarray) -> np.ndarray:
        """(V + caps, ...) values of the base mesh's render vertices -> (V + caps + L, ...), the rim
        copies taking their originals' (positions, pixels, depths, normals alike)."""
        return np.concatenate([values, values[self.loop]])

    def extend(self, points: np.ndarray) -> np.ndarray:
        """(V, D) per-vertex values -> (V + caps + L, D): the base mesh's, then the rim copies'."""
        return self.with_rim(self.base.extend(points))

    def vertex_normals(self, points: np.ndarray) -> np.ndarray:
        """The base mesh's normals of ``points`` (V + caps + L, 3), the copies taking their originals'."""
        return self.with_rim(self.base.vertex_normals(points[: len(points) - len(self.loop)]))


def paint_teeth(paint: np.ndarray, mesh: MouthPatchMesh, rng: np.random.Generator, knobs: dict) -> dict:
    """Paint a mouth interior on ``mesh``'s disc of the paint map, in place.

    Args:
        paint: (S, S, 3) uint8 paint map (after :func:`cariface.synth.looks.paint_map`).
        mesh: the world's :class:`MouthPatchMesh`.
        rng: the sample's teeth stream.
        knobs: ``settings["teeth"]``.
    Returns:
        what was painted, for the sample's meta: ``{"lower": bool, "tongue": bool, "teeth": int}``.
    """
    c, r = mesh.disc_centre, mesh.disc_radius
    centre = tuple(int(round(x * 16)) for x in c)
    throat = tuple(float(x) for x in np.clip(_THROAT * rng.uniform(0.7, 1.2), 0, 255))
    # a ring past the rim too (bilinear reads there), inside the margin free_disc left clear
    cv2.circle(paint, centre, int(round((r + 2) * 16)), throat, -1, cv2.LINE_8, 4)

    def arc(r_in: float, r_out: float, a0: float, a1: float, colour) -> None:
        mid, band = 0.5 * (r_in + r_out), r_out - r_in
        ax = max(1, int(round(mid * 16)))
        cv2.ellipse(paint, centre, (ax, ax), 0.0, a0, a1, colour, max(1, int(round(band))), cv2.LINE_AA, 4)

    lower = bool(rng.uniform() < float(knobs["lower"]))
    tongue = bool(rng.uniform() < float(knobs["tongue"]))
    if tongue:  # on the floor of the mouth, under the lower teeth
        cv2.ellipse(paint, (centre[0], int(round((c[1] + 0.45 * r) * 16))), (int(0.7 * r * 16), int(0.45 * r * 16)),
                    0.0, 0, 360, tuple(float(x) for x in np.clip(np.array([185.0, 75.0, 85.0]) * rng.uniform(0.75, 1.1), 0, 255)),
                    -1, cv2.LINE_AA, 4)
    shade = np.clip(_TEETH * rng.uniform(0.82, 1.0) * np.array([1.0, 1.0, rng.uniform(0.85, 1.0)]), 0, 255)
    gap = tuple(float(x) for x in 0.75 * shade)
    shade = tuple(float(x) for x in shade)
    n_teeth = int(rng.integers(6, 13))
    rows = [(1.0 - rng.uniform(0.5, 0.8), rng.uniform(5, 18), 180.0, 360.0)]  # OpenCV angles: y down, 270 = up
    if lower:
        rows.append((1.0 - rng.uniform(0.3, 0.5), rng.uniform(15, 35), 0.0, 180.0))
    for inner, corner, a0, a1 in rows:
        arc(inner * r, r + 1.5, a0 + corner, a1 - corner, shade)
        for t in np.linspace(a0 + corner, a1 - corner, n_teeth + 1)[1:-1]:
            d = np.array([np.cos(np.radians(t)), np.sin(np.radians(t))])
            p, q = c + d * inner * r, c + d * (r + 1)
            cv2.line(paint, tuple(int(round(x * 16)) for x in p), tuple(int(round(x * 16)) for x in q), gap, 1,
                     cv2.LINE_AA, 4)
    return {"lower": lower, "tongue": tongue, "teeth": n_teeth}
