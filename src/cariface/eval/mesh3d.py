"""A 3D score of predicted meshes against reference meshes of real caricatures.

The reference is an *Alive Caricature* folder (Wu et al., CVPR 2018, as published with
Caricature-Data; e.g. ``../shared/reference/caricature_data_dev/alive``):

* ``N.obj``: the front part of a FaceWarehouse-topology head fitted to picture ``N``
  (5,334 vertices), in the method's own frame, about unit size, x right, **y up, z
  towards the viewer** (our template's axes, docs/template.md), with the picture
  plane as x-y;
* ``landmark_index.txt``: 68 lines, the full-head vertex of each iBUG-68 landmark;
* ``front_part_v_new.txt``: one line per vertex of ``N.obj``, its full-head id.

Landmark k is the ``N.obj`` vertex whose full-head id is ``landmark_index[k]``; in that
data 64 of the 68 are in the front part (10, 65, 66 and 67 are not).

The score (the NoW benchmark's idea, in our own words), one mesh against one reference:

1. **Alignment.** The 3D similarity ``x -> s R x + t`` (``R`` a proper rotation,
   det +1: a mirror image is never a fit) that takes our mesh's *inner* landmarks
   (17-67) closest to the reference's in least squares, over those present in both
   (Umeyama 1991, :func:`fit_similarity`). The contour (0-16) is left out of the fit:
   both methods slide those points along their own silhouettes.
2. **3D landmark error** ``lm3d``: the mean Euclidean distance between the aligned
   inner landmarks and the reference's; ``lm3d_all`` the same over every landmark
   present in both (contour included).
3. **Surface error** ``surface``: the mean distance from the reference's face-region
   vertices (:func:`face_region`: inside the jaw line and below the brows, as seen in
   the picture) to the aligned mesh's surface, exact point-to-triangle distances
   (:func:`point_to_surface_distance`: a KD-tree over the triangle centroids, with a
   proof that no triangle left out is closer).
4. All three are divided by the reference's 3D distance between landmarks 36 and 45
   (the outer eye corners): "outer-eye-corner units" (the unit of ``nme_iod`` in 2D).

The baseline is the template's mean shape (its vertices, its own landmark ids) scored
the same way. Which landmark ids a prediction gives is the caller's choice: the
training callback and the commands pass the ids the prediction's label-free contour
rule chose (the template's inner ids, the silhouette's contour ones); the baseline
uses the template's fixed ids.

Everything here is numpy / scipy / trimesh arrays in, floats out.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

NUM_LANDMARKS = 68
INNER = np.arange(17, NUM_LANDMARKS)
"""iBUG-68 ids of the inner landmarks (brows, nose, eyes, mouth): the alignment's points."""
EYE_CORNERS = (36, 45)
"""The outer eye corners whose 3D distance is the unit of every figure."""
FULL_HEAD_VERTICES = 11510
"""Vertices of the FaceWarehouse-topology head the ids of the two map files refer to."""
LANDMARK_FILE = "landmark_index.txt"
FRONT_PART_FILE = "front_part_v_new.txt"
# the polygon of the face region: jaw line from one temple to the other, then the brows back
_REGION_OUTLINE = (*range(0, 17), *range(26, 16, -1))


# --------------------------------------------------------------------------- reading


def _read_ids(path: Path, what: str) -> np.ndarray:
    """One non-negative integer per line of ``path`` -> (n,) int64 (``#`` comments and blank lines skipped)."""
    if not path.is_file():
        raise FileNotFoundError(f"{path} not found: expected {what}")
    out = []
    for lineno, line in enumerate(path.read_text().splitlines(), 1):
        s = line.split("#", 1)[0].strip()
        if not s:
            continue
        try:
            v = int(s)
        except ValueError:
            raise ValueError(f"{path}:{lineno}: expected one integer vertex id per line ({what}), got {s!r}") from None
        if not 0 <= v < FULL_HEAD_VERTICES:
            raise ValueError(f"{path}:{lineno}: vertex id {v} is out of range: the ids are 0-based in the "
                             f"{FULL_HEAD_VERTICES}-vertex head ({what})")
        out.append(v)
    return np.asarray(out, dtype=np.int64)


def read_landmark_map(folder: str | Path, num_vertices: int | None = None) -> np.ndarray:
    """The reference meshes' landmark vertices, from a reference folder's two map files.

    Args:
        folder: holds ``landmark_index.txt`` (68 full-head ids) and ``front_part_v_new.txt``
            (one full-head id per vertex of each ``N.obj``, all distinct).
        num_vertices: the ``N.obj`` vertex count the front-part map must have; None: not checked.
    Returns:
        (68,) int64: the ``N.obj`` vertex of each iBUG-68 landmark, -1 where the landmark's
        vertex is not in the front part.
    Raises:
        FileNotFoundError: a map file is missing (named). ValueError: a bad line, an id out of
        range, a wrong count, repeated front-part ids, or the outer eye corners (36, 45) or
        fewer than 4 inner landmarks left in the front part (the message names the file).
    """
    folder = Path(folder)
    lm_path, fp_path = folder / LANDMARK_FILE, folder / FRONT_PART_FILE
    full = _read_ids(lm_path, "68 lines, the full-head vertex id of each iBUG-68 landmark")
    if len(full) != NUM_LANDMARKS:
        raise ValueError(f"{lm_path}: expected {NUM_LANDMARKS} landmark vertex ids, got {len(full)}")
    front = _read_ids(fp_path, "one line per reference-mesh vertex, its full-head vertex id")
    if num_vertices is not None and len(front) != int(num_vertices):
        raise ValueError(f"{fp_path}: expected {int(num_vertices)} lines (one per vertex of the reference "
                         f"meshes), got {len(front)}")
    if len(np.unique(front)) != len(front):
        raise ValueError(f"{fp_path}: a full-head vertex id appears more than once; the map must be one-to-one")
    where = {int(g): i for i, g in enumerate(front)}
    ids = np.array([where.get(int(g), -1) for g in full], dtype=np.int64)
    inner = int((ids[INNER] >= 0).sum())
    if min(ids[EYE_CORNERS[0]], ids[EYE_CORNERS[1]]) < 0 or inner < 4:
        raise ValueError(f"{lm_path} with {fp_path}: the outer eye corners (36, 45) and at least 4 inner "
                         f"landmarks must be in the front part; got eye corners {ids[list(EYE_CORNERS)].tolist()} "
                         f"and {inner} inner landmarks")
    return ids


@dataclass(frozen=True)
class MeshReference:
    """One reference mesh with its landmarks.

    name: the reference's stem (``N`` of ``N.obj``).
    vertices: (V, 3) float64, the reference's own units (x right, y up, z to the viewer).
    faces: (F, 3) int64, 0-based.
    landmark_ids: (68,) int64 vertex of each iBUG-68 landmark, -1 where absent.
    region: (V,) bool, the face-region vertices the surface error is taken over (:func:`face_region`).
    """

    name: str
    vertices: np.ndarray
    faces: np.ndarray
    landmark_ids: np.ndarray
    region: np.ndarray

    @property
    def present(self) -> np.ndarray:
        """(68,) bool, the landmarks the reference has."""
        return self.landmark_ids >= 0

    @property
    def landmarks(self) -> np.ndarray:
        """(68, 3) float64 landmark positions, NaN where absent."""
        out = np.full((NUM_LANDMARKS, 3), np.nan)
        out[self.present] = self.vertices[self.landmark_ids[self.present]]
        return out

    @property
    def unit(self) -> float:
        """The 3D distance between landmarks 36 and 45 (outer eye corners), reference units."""
        a, b = (self.vertices[self.landmark_ids[k]] for k in EYE_CORNERS)
        return float(np.linalg.norm(a - b))


def face_region(vertices: np.ndarray, landmark_ids: np.ndarray) -> np.ndarray:
    """The vertices inside the face outline as seen in the picture.

    The outline is the polygon through the jaw-line landmarks 0-16 and back through the
    brows 26-17 (those present), in the mesh's x-y plane: the picture plane of a mesh fitted
    to a picture (an Alive reference). Forehead, ears and neck are out, as are
    points our template does not model.

    Args:
        vertices: (V, 3) float64.
        landmark_ids: (68,) int64, -1 where absent.
    Returns:
        (V,) bool.
    """
    ids = np.asarray(landmark_ids, dtype=np.int64)
    poly = np.asarray(vertices, dtype=np.float64)[[int(ids[k]) for k in _REGION_OUTLINE if ids[k] >= 0], :2]
    if len(poly) < 3:
        raise ValueError(f"face_region: the outline needs at least 3 of the landmarks 0-26, got {len(poly)}")
    return points_in_polygon(np.asarray(vertices, dtype=np.float64)[:, :2], poly)


def points_in_polygon(points: np.ndarray, polygon: np.ndarray) -> np.ndarray:
    """(P,) bool: which of ``points`` (P, 2) lie inside the closed ``polygon`` (K, 2) (even-odd rule)."""
    p = np.asarray(points, dtype=np.float64)
    a = np.asarray(polygon, dtype=np.float64)
    b = np.roll(a, -1, axis=0)
    x, y = p[:, :1], p[:, 1:2]  # (P, 1) against the (K,) edges
    crosses = (a[:, 1] > y) != (b[:, 1] > y)
    with np.errstate(divide="ignore", invalid="ignore"):
        x_at = a[:, 0] + (y - a[:, 1]) * (b[:, 0] - a[:, 0]) / (b[:, 1] - a[:, 1])
    return ((crosses & (x < x_at)).sum(axis=1) % 2) == 1


def reference_names(folder: str | Path) -> list[str]:
    """Stems of the ``*.obj`` files of a reference folder, sorted (no map files read)."""
    return sorted(p.stem for p in Path(folder).glob("*.obj"))


def read_reference(folder: str | Path, name: str, landmark_ids: np.ndarray | None = None) -> MeshReference:
    """``folder/name.obj`` with its landmarks.

    Args:
        folder: a reference folder (module docstring).
        name: the mesh's stem.
        landmark_ids: (68,) the map (:func:`read_landmark_map`) when already read; None: read it.
    Raises:
        FileNotFoundError: no such mesh or map file. ValueError: a malformed mesh, a map that
        does not fit the mesh (counts, ids), or a degenerate eye-corner distance (all named).
    """
    from cariface.geometry.template import read_obj

    folder = Path(folder)
    path = folder / f"{name}.obj"
    if not path.is_file():
        raise FileNotFoundError(f"{path} not found: expected the reference mesh of {name!r} in {folder}")
    vertices, faces = read_obj(path)
    if len(faces) == 0:
        raise ValueError(f"{path}: the reference mesh has no triangles")
    if landmark_ids is None:
        landmark_ids = read_landmark_map(folder, len(vertices))
    ids = np.asarray(landmark_ids, dtype=np.int64)
    if ids.shape != (NUM_LANDMARKS,) or ids.max() >= len(vertices):
        raise ValueError(f"{path}: has {len(vertices)} vertices, but the landmark map of {folder} expects "
                         f"ids below {int(ids.max()) + 1} ({folder / FRONT_PART_FILE} must have one line per vertex)")
    ref = MeshReference(str(name), vertices, faces, ids, face_region(vertices, ids))
    if not ref.unit > 0:
        raise ValueError(f"{path}: landmarks 36 and 45 coincide; the outer-eye-corner unit is 0")
    return ref


def read_references(folder: str | Path, names: list[str] | None = None) -> dict[str, MeshReference]:
    """Every (or the named) reference mesh of a folder, by stem, the map read once.

    Raises:
        FileNotFoundError: no folder, no ``*.obj`` in it, or a named mesh missing.
    """
    folder = Path(folder)
    if not folder.is_dir():
        raise FileNotFoundError(f"reference folder {folder} not found: expected N.obj meshes with "
                                f"{LANDMARK_FILE} and {FRONT_PART_FILE}")
    names = reference_names(folder) if names is None else list(names)
    if not names:
        raise FileNotFoundError(f"reference folder {folder} has no .obj mesh")
    first = read_reference(folder, names[0])
    out = {names[0]: first}
    for n in names[1:]:
        out[n] = read_reference(folder, n, first.landmark_ids)
    return out


# --------------------------------------------------------------------------- geometry


@dataclass(frozen=True)
class Similarity:
    """``x -> scale * rotation @ x + translation``.

    scale: float > 0; rotation: (3, 3) float64, det +1; translation: (3,) float64.
    """

    scale: float
    rotation: np.ndarray
    translation: np.ndarray

    def apply(self, points: np.ndarray) -> np.ndarray:
        """(..., 3) points -> (..., 3) transformed, float64."""
        return self.scale * np.asarray(points, dtype=np.float64) @ self.rotation.T + self.translation


def fit_similarity(src: np.ndarray, dst: np.ndarray) -> Similarity:
    """The least-squares 3D similarity taking ``src`` to ``dst`` (Umeyama 1991), a proper rotation.

    Minimises ``sum_i ||s R src_i + t - dst_i||^2`` over s > 0, R in SO(3) (det +1) and t.
    Where the unconstrained best orthogonal matrix would be a reflection, the sign of the
    weakest singular direction is flipped instead: a mirrored face never fits better.

    Args:
        src, dst: (K, 3) corresponding points, K >= 3.
    Raises:
        ValueError: shapes, non-finite points, or ``src`` / ``dst`` all on one line.
    """
    a = np.asarray(src, dtype=np.float64)
    b = np.asarray(dst, dtype=np.float64)
    if a.ndim != 2 or a.shape[1] != 3 or a.shape != b.shape or len(a) < 3:
        raise ValueError(f"fit_similarity: expected two (K, 3) arrays with K >= 3, got {a.shape} and {b.shape}")
    if not (np.isfinite(a).all() and np.isfinite(b).all()):
        raise ValueError("fit_similarity: the points must be finite")
    ma, mb = a.mean(axis=0), b.mean(axis=0)
    x, y = a - ma, b - mb
    cov = y.T @ x / len(a)
    u, d, vt = np.linalg.svd(cov)
    var = float((x**2).sum(axis=1).mean())
    scale_b = float(np.sqrt((y**2).sum(axis=1).mean()))
    if var <= 1e-24 or d[1] <= 1e-12 * max(var, scale_b**2):
        raise ValueError("fit_similarity: the points lie on one line (or one point); no rotation is fixed")
    sign = np.ones(3)
    sign[2] = 1.0 if np.linalg.det(u) * np.linalg.det(vt) > 0 else -1.0
    rot = (u * sign) @ vt
    s = float((d * sign).sum() / var)
    return Similarity(s, rot, mb - s * rot @ ma)


def point_to_surface_distance(points: np.ndarray, vertices: np.ndarray, faces: np.ndarray, k: int = 16
                              ) -> np.ndarray:
    """Exact Euclidean distance from each point to a triangle mesh's surface.

    The triangles are grouped by their reach ``r`` (largest centroid-to-corner distance),
    doubling from group to group, one scipy KD-tree over each group's centroids. Each point
    is compared exactly (``trimesh.triangles.closest_point``) with the ``k`` triangles of
    each group whose centroids are nearest. A triangle of a group not compared is at least
    ``d_k - r_max`` away (``d_k`` the k-th centroid distance, ``r_max`` the group's largest
    reach); where the best distance found is above that bound, the point is compared again
    with every triangle of the group whose centroid lies within ``best + r_max``. So no
    closer triangle is ever missed, and the small groups keep the bound tight.

    Args:
        points: (P, 3) query points.
        vertices: (V, 3) mesh vertices, same units.
        faces: (F, 3) int triangles, 0-based; degenerate ones (zero area) count by their corners.
        k: triangles of each group compared first per point.
    Returns:
        (P,) float64 distances, the points' units.
    """
    import trimesh
    from scipy.spatial import cKDTree

    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    tri = np.asarray(vertices, dtype=np.float64)[np.asarray(faces, dtype=np.int64).reshape(-1, 3)]  # (F, 3, 3)
    if len(tri) == 0:
        raise ValueError("point_to_surface_distance: the mesh has no triangles")
    if not np.isfinite(tri).all():
        return np.full(len(p), np.nan)  # a diverged prediction: no distance to speak of
    cen = tri.mean(axis=1)
    reach = np.linalg.norm(tri - cen[:, None], axis=-1).max(axis=1)

    def distance(pi: np.ndarray, ti: np.ndarray) -> np.ndarray:
        t, q = tri[ti], p[pi]
        with np.errstate(divide="ignore", invalid="ignore"):
            d = np.linalg.norm(trimesh.triangles.closest_point(t, q) - q, axis=-1)
        corners = np.linalg.norm(t - q[:, None], axis=-1).min(axis=1)
        return np.where(np.isfinite(d), np.minimum(d, corners), corners)

    # groups of triangles whose reach is within a factor 2 of each other
    level = np.floor(np.log2(np.maximum(reach, 1e-300) / max(float(np.median(reach)), 1e-300))).clip(0)
    groups, found = [], []
    for g in np.unique(level):
        ids = np.flatnonzero(level == g)
        tree = cKDTree(cen[ids])
        kg = int(min(max(1, k), len(ids)))
        dk, near = tree.query(p, k=kg)
        dk, near = dk.reshape(len(p), kg), ids[near.reshape(len(p), kg)]
        groups.append((ids, tree, dk[:, -1], float(reach[ids].max()), kg < len(ids)))
        found.append((dk, near))
    # a centroid lies on its triangle: the nearest one bounds the distance from above, and a
    # triangle whose centroid is farther than that plus its reach cannot be closer
    best = np.min([dk[:, 0] for dk, _ in found], axis=0)
    for dk, near in found:
        rows, cols = np.nonzero(dk - reach[near] <= best[:, None])
        np.minimum.at(best, rows, distance(rows, near[rows, cols]))
    for ids, tree, last, r, partial in groups:
        unsure = np.flatnonzero(best > last - r) if partial else np.zeros(0, dtype=np.int64)
        if len(unsure) == 0:
            continue
        balls = tree.query_ball_point(p[unsure], best[unsure] + r)
        counts = np.array([len(b) for b in balls])
        if counts.sum() == 0:
            continue
        rows = np.repeat(unsure, counts)
        cand = ids[np.concatenate([np.asarray(b, dtype=np.int64) for b in balls])]
        near = np.linalg.norm(cen[cand] - p[rows], axis=1) - reach[cand] <= best[rows]  # the same lower bound
        np.minimum.at(best, rows[near], distance(rows[near], cand[near]))
    return best


# --------------------------------------------------------------------------- scoring


@dataclass(frozen=True)
class MeshScore:
    """One mesh against one reference; distances in outer-eye-corner units of the reference.

    lm3d: mean 3D distance of the inner landmarks (17-67) present in both, after the alignment.
    lm3d_all: the same over every landmark present in both (the contour's included).
    surface: mean distance from the reference's face-region vertices to the aligned surface.
    scale: the alignment's scale (reference units per mesh unit).
    num_inner, num_all, num_region: the points each mean is over.
    """

    lm3d: float
    lm3d_all: float
    surface: float
    scale: float
    num_inner: int
    num_all: int
    num_region: int


def align_to_reference(vertices: np.ndarray, landmark_ids: np.ndarray, ref: MeshReference
                       ) -> tuple[np.ndarray, Similarity]:
    """A mesh moved onto a reference by the similarity of its inner landmarks (module docstring).

    Args:
        vertices: (V, 3) the mesh, any units and pose.
        landmark_ids: (68,) int its landmark vertices, iBUG-68 order.
        ref: the reference.
    Returns:
        ((V, 3) float64 aligned vertices, reference units; the :class:`Similarity`).
    """
    v = np.asarray(vertices, dtype=np.float64)
    ids = np.asarray(landmark_ids, dtype=np.int64)
    if v.ndim != 2 or v.shape[1] != 3:
        raise ValueError(f"align_to_reference: vertices must be (V, 3), got {v.shape}")
    if ids.shape != (NUM_LANDMARKS,) or ids.min() < 0 or ids.max() >= len(v):
        raise ValueError(f"align_to_reference: landmark_ids must be (68,) ids of the {len(v)} vertices, got "
                         f"shape {ids.shape}" + (f", range {ids.min()}..{ids.max()}" if ids.size else ""))
    inner = INNER[ref.present[INNER]]
    sim = fit_similarity(v[ids[inner]], ref.vertices[ref.landmark_ids[inner]])
    return sim.apply(v), sim


def score_mesh(vertices: np.ndarray, faces: np.ndarray, landmark_ids: np.ndarray, ref: MeshReference
               ) -> MeshScore:
    """Score one mesh against one reference (module docstring).

    Args:
        vertices: (V, 3) predicted mesh (e.g. template units, canonical frame).
        faces: (F, 3) its triangles.
        landmark_ids: (68,) its landmark vertices (for a prediction: the ids its contour rule chose).
        ref: the reference mesh.
    Returns:
        :class:`MeshScore`.
    """
    aligned, sim = align_to_reference(vertices, landmark_ids, ref)
    ids = np.asarray(landmark_ids, dtype=np.int64)
    err = np.linalg.norm(aligned[ids] - ref.landmarks, axis=-1) / ref.unit  # NaN where the reference has none
    inner = INNER[ref.present[INNER]]
    both = np.flatnonzero(ref.present)
    surf = point_to_surface_distance(ref.vertices[ref.region], aligned, faces) / ref.unit
    return MeshScore(float(err[inner].mean()), float(err[both].mean()),
                     float(surf.mean()) if len(surf) else float("nan"), float(sim.scale),
                     len(inner), len(both), int(len(surf)))


SCORE_KEYS = ("lm3d", "lm3d_all", "surface")


def mesh_figures(ours: list[MeshScore], mean_shape: list[MeshScore], prefix: str = "real/",
                 num_skipped: int = 0) -> dict[str, float]:
    """Flat figures of a set scored against its references (one entry per image, same order).

    Returns ``<prefix>mesh_<key>`` (our mean over the images), ``<prefix>mesh_<key>_mean_shape``
    (the baseline's) for ``key`` in lm3d, lm3d_all, surface; ``<prefix>mesh_lm3d_ratio`` (ours /
    the baseline's mean lm3d); ``<prefix>mesh_closer_than_mean`` and
    ``<prefix>mesh_surface_closer_than_mean`` (images where ours is the smaller lm3d / surface);
    ``<prefix>mesh_num_images`` and ``<prefix>mesh_num_skipped`` (images without a reference).
    """
    if len(ours) != len(mean_shape):
        raise ValueError(f"mesh_figures: {len(ours)} scores against {len(mean_shape)} baseline scores")
    out: dict[str, float] = {f"{prefix}mesh_num_images": float(len(ours)),
                             f"{prefix}mesh_num_skipped": float(num_skipped)}
    if not ours:
        return out
    for key in SCORE_KEYS:
        a = np.array([getattr(s, key) for s in ours])
        b = np.array([getattr(s, key) for s in mean_shape])
        out[f"{prefix}mesh_{key}"] = float(a.mean())
        out[f"{prefix}mesh_{key}_mean_shape"] = float(b.mean())
        if key == "lm3d":
            out[f"{prefix}mesh_closer_than_mean"] = float((a < b).sum())
            out[f"{prefix}mesh_lm3d_ratio"] = float(a.mean() / b.mean()) if b.mean() > 0 else float("nan")
        elif key == "surface":
            out[f"{prefix}mesh_surface_closer_than_mean"] = float((a < b).sum())
    return out


def format_mesh_table(names: list[str], ours: list[MeshScore], mean_shape: list[MeshScore]) -> str:
    """Markdown table: per image and mean, ours vs the mean shape, percent of the eye-corner distance."""
    lines = ["| image | lm3d ours | lm3d mean shape | lm3d all ours | lm3d all mean shape | surface ours "
             "| surface mean shape | closer |", "| --- |" + " ---: |" * 7]

    def row(label, a, b, closer):
        vals = " | ".join(f"{100 * getattr(s, k):.1f}" for k in SCORE_KEYS for s in (a, b))
        return f"| {label} | {vals} | {closer} |"

    for n, a, b in zip(names, ours, mean_shape):
        lines.append(row(n, a, b, "yes" if a.lm3d < b.lm3d else "no"))
    if ours:
        def mean(scores):
            return MeshScore(*(float(np.mean([getattr(s, k) for s in scores])) for k in SCORE_KEYS), 0.0, 0, 0, 0)

        closer = sum(a.lm3d < b.lm3d for a, b in zip(ours, mean_shape))
        lines.append(row("**mean**", mean(ours), mean(mean_shape), f"{closer} / {len(ours)}"))
    return "\n".join(lines)
