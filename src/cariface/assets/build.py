"""Derive the built-in template (and its bases) from the BFM point cloud.

The BFM arrays have no triangles, so the template is a regular grid in a
cylindrical parametrisation around a vertical axis (x = 0, z = 0 in BFM units):

    theta = atan2(x, z),  v = y,      grid step h in y and h / R in theta.

Grid rows therefore are exactly horizontal (constant y), which gives the
silhouette candidate lines for free, and the grid is mirror symmetric
(column c <-> -c, quad diagonals mirrored), which gives an exact mirror map.
Each grid node is a linear (barycentric) interpolation of the BFM points over
a Delaunay triangulation of their (R theta, y) coordinates; the same sparse
interpolation matrix resamples the identity and expression bases.

The region kept is bounded below by the BFM jaw line (landmarks 4..12) lowered
by a small margin (so the chin and the lower border of the jaw are inside and
the neck is not), at the sides by the contour landmarks moved back by
SIDE_MARGIN (in front of the ears), and above by the extent of the BFM data
(the forehead). The triangles bridging the closed lips are removed (a mouth
slit). docs/template.md describes the steps and the resulting figures.
"""

from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components
from scipy.optimize import linear_sum_assignment
from scipy.spatial import Delaunay, cKDTree
import matplotlib.tri as mtri
from matplotlib.path import Path as MplPath

from cariface.geometry.landmarks import IBUG68_FLIP

# Bump when anything below changes the derived arrays (it keys the cache).
BUILD_VERSION = "grid-v9"
# The hash of this file as imported also keys the cache, so an edit never reuses stale arrays
# (taken at import: a process that loaded older code must not name its output after newer code).
BUILD_CODE_HASH = hashlib.sha256(Path(__file__).read_bytes()).hexdigest()[:10]

R_PARAM = 100_000.0  # BFM units per radian in the (R theta, y) parametrisation
GRID_STEP = 2_600.0  # BFM units (about 2.6 mm)
THETA_SIDE = np.deg2rad(81.0)  # never beyond this: the ears (BFM contour landmarks 0/16 sit at about 76 deg)
SIDE_MARGIN = np.deg2rad(4.0)  # how far behind the contour landmarks 0..4 / 12..16 the mesh extends
JAW_MARGIN = 4_000.0  # how far below the BFM jaw line the mesh extends, BFM units
COVERAGE = 2_500.0  # a node needs a BFM point this close in parameter space
NOSE_SMOOTH_STEPS = 15  # Taubin smoothing (step pairs) of the nose underside (see _smooth_nose)
NOSE_SMOOTH_RATE = 0.5
NOSE_SMOOTH_PAD = 4_400.0  # BFM units added to the nose's half width (and 1.3x to its half height)
TARGET_RMS = 0.5  # template units: RMS distance of the vertices from their centroid
NUM_CANDIDATES = 12  # silhouette candidates per contour landmark
CANDIDATE_FRONT = 0.25  # candidates run to this fraction of the landmark's |theta|: at 60 deg yaw the far-side silhouette is well in front of the jaw line


def _param(points: np.ndarray) -> np.ndarray:
    """(N,3) BFM points -> (N,2) parameter coordinates (R theta, y)."""
    return np.stack([R_PARAM * np.arctan2(points[:, 0], points[:, 2]), points[:, 1]], axis=1)


def _region_polygon(lm_uv: np.ndarray, top: float) -> np.ndarray:
    """Symmetric polygon (P,2) in (R theta, y) bounding the kept region below and at the sides.

    Below: the jaw line (landmarks 8..12 and mirrors) lowered by JAW_MARGIN. Sides: the contour
    landmarks 12..16 moved back by SIDE_MARGIN (at most THETA_SIDE); behind that, between the ear
    lobe and the jaw angle, the surface runs nearly along the parametrisation's rays and folds
    under identity changes.
    """
    # Mirror-average the landmarks so the region is exactly symmetric.
    sym_u = lambda j: 0.5 * (abs(lm_uv[j, 0]) + abs(lm_uv[16 - j, 0]))  # noqa: E731
    sym_v = lambda j: 0.5 * (lm_uv[j, 1] + lm_uv[16 - j, 1])  # noqa: E731
    side = lambda j: min(sym_u(j) + R_PARAM * SIDE_MARGIN, R_PARAM * THETA_SIDE)  # noqa: E731
    right = [(0.0 if j == 8 else sym_u(j), sym_v(j) - JAW_MARGIN) for j in range(8, 13)]
    right.append((side(12), sym_v(12) - JAW_MARGIN))
    right += [(side(j), sym_v(j)) for j in range(13, 17)]
    right.append((side(16), top))
    left = [(-u, v) for (u, v) in reversed(right)]
    return np.array(left + right[1:], dtype=np.float64)


def _grid_mask(bfm_uv: np.ndarray, lm_uv: np.ndarray, loc: "_Locator") -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Boolean node mask (rows, cols) of the grid, with the node coordinates u (cols,) and v (rows,)."""
    ncol = int(np.ceil(R_PARAM * THETA_SIDE / GRID_STEP))
    u = GRID_STEP * np.arange(-ncol, ncol + 1)
    lo = bfm_uv[:, 1].min()
    hi = bfm_uv[:, 1].max()
    # Rows anchored at the chin landmark height so landmark 8 sits on a row.
    y8 = lm_uv[8, 1]
    r0 = int(np.floor((lo - y8) / GRID_STEP))
    r1 = int(np.ceil((hi - y8) / GRID_STEP))
    v = y8 + GRID_STEP * np.arange(r0, r1 + 1)
    uu, vv = np.meshgrid(u, v)
    nodes = np.stack([uu.ravel(), vv.ravel()], axis=1)
    poly = MplPath(_region_polygon(lm_uv, hi + GRID_STEP))
    inside = poly.contains_points(nodes, radius=1e-6)
    dist, _ = cKDTree(bfm_uv).query(nodes)
    mask = (inside & (dist < COVERAGE) & (loc.find(nodes) >= 0)).reshape(uu.shape)
    mask &= mask[:, ::-1]  # exact left/right symmetry
    return mask, u, v


def _grid_faces(mask: np.ndarray) -> np.ndarray:
    """Triangles (F,3) over node ids r * cols + c, counter-clockwise in (theta, y) (= seen from outside)."""
    rows, cols = mask.shape
    mid = cols // 2
    faces = []
    for r in range(rows - 1):
        for c in range(cols - 1):
            a, b = r * cols + c, r * cols + c + 1
            d, e = (r + 1) * cols + c, (r + 1) * cols + c + 1  # d above a, e above b
            ka, kb, kd, ke = (bool(mask[r, c]), bool(mask[r, c + 1]), bool(mask[r + 1, c]), bool(mask[r + 1, c + 1]))
            n = int(ka) + int(kb) + int(kd) + int(ke)
            if n == 4:
                if c < mid:  # left half: diagonal a-e; right half mirrored: diagonal b-d
                    faces += [(a, b, e), (a, e, d)]
                else:
                    faces += [(a, b, d), (b, e, d)]
            elif n == 3:
                tri = [x for x, k in ((a, ka), (b, kb), (e, ke), (d, kd)) if k]  # ccw order of the quad
                faces.append(tuple(tri))
    return np.array(faces, dtype=np.int64).reshape(-1, 3)


def _clean(faces: np.ndarray) -> np.ndarray:
    """Drop bow-tie vertices' faces, lone ears and all but the largest component until stable."""
    while True:
        n0 = len(faces)
        edges = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
        key = np.sort(edges, axis=1)
        uniq, inv, cnt = np.unique(key, axis=0, return_inverse=True, return_counts=True)
        inv = inv.ravel()
        boundary = uniq[cnt == 1]
        bcount = np.bincount(boundary.ravel(), minlength=faces.max() + 1)
        bad_vertex = bcount > 2  # more than one boundary fan meets here
        face_bedges = (cnt[inv] == 1).reshape(3, -1).sum(axis=0)
        valence = np.bincount(faces.ravel(), minlength=faces.max() + 1)
        lone = (face_bedges >= 2) & (valence[faces].min(axis=1) == 1)
        keep = ~(bad_vertex[faces].any(axis=1) | lone)
        faces = faces[keep]
        # Largest connected component over shared edges.
        edges = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
        _, inv = np.unique(np.sort(edges, axis=1), axis=0, return_inverse=True)
        inv = inv.ravel()
        fid = np.tile(np.arange(len(faces)), 3)
        adj = sp.coo_matrix((np.ones_like(fid), (fid, inv)), shape=(len(faces), inv.max() + 1)).tocsr()
        ncomp, lab = connected_components(adj @ adj.T, directed=False)
        if ncomp > 1:
            faces = faces[lab == np.argmax(np.bincount(lab))]
        if len(faces) == n0:
            return faces


class _Locator:
    """Point location and barycentric weights in a Delaunay triangulation of 2D points.

    matplotlib's trapezoid-map finder is used because scipy's find_simplex first builds per-simplex
    transforms with one small LAPACK call each, which is very slow with a multi-threaded BLAS.
    """

    def __init__(self, points: np.ndarray):
        self.points = points
        self.simplices = Delaunay(points).simplices
        tri = mtri.Triangulation(points[:, 0], points[:, 1], self.simplices)
        self._finder = tri.get_trifinder()

    def find(self, q: np.ndarray) -> np.ndarray:
        """(n,) simplex index of each query point (n,2), -1 outside."""
        return np.asarray(self._finder(q[:, 0], q[:, 1]), dtype=np.int64)

    def barycentric(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Point ids (n,3) and barycentric weights (n,3) of the query points (ValueError if outside)."""
        s = self.find(q)
        if np.any(s < 0):
            raise ValueError(f"{int(np.sum(s < 0))} template nodes fall outside the BFM data")
        ids = self.simplices[s]
        a, b, c = (self.points[ids[:, k]] for k in range(3))
        det = (b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (c[:, 0] - a[:, 0]) * (b[:, 1] - a[:, 1])
        wb = ((q[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (c[:, 0] - a[:, 0]) * (q[:, 1] - a[:, 1])) / det
        wc = ((b[:, 0] - a[:, 0]) * (q[:, 1] - a[:, 1]) - (q[:, 0] - a[:, 0]) * (b[:, 1] - a[:, 1])) / det
        return ids, np.stack([1 - wb - wc, wb, wc], axis=1)


def _lip_line(lm_uv: np.ndarray, bfm_uv: np.ndarray, exp_basis: np.ndarray) -> np.ndarray:
    """(P, 2) symmetric knots (u ascending) of the line where the closed lips meet.

    Landmarks 60..67 give a coarse line; it is refined per grid column to the place where the
    expression displacements jump between vertically adjacent BFM points (the upper and lower
    lips move apart there), so that every BFM point is put on the right side of the slit.
    """
    coarse = np.array([lm_uv[60], 0.5 * (lm_uv[61] + lm_uv[67]), 0.5 * (lm_uv[62] + lm_uv[66]),
                       0.5 * (lm_uv[63] + lm_uv[65]), lm_uv[64]])
    coarse = 0.5 * (coarse + coarse[::-1] * np.array([-1.0, 1.0]))
    corner = coarse[-1, 0]
    disp = exp_basis.transpose(1, 0, 2).reshape(len(bfm_uv), -1)  # (N, 3 * n_exp)
    knots = [(-corner, coarse[0, 1])]
    for uc in GRID_STEP * np.arange(-np.floor(corner / GRID_STEP) + 1, np.floor(corner / GRID_STEP)):
        vc = np.interp(uc, coarse[:, 0], coarse[:, 1])
        sel = np.flatnonzero((np.abs(bfm_uv[:, 0] - uc) < 0.5 * GRID_STEP) & (np.abs(bfm_uv[:, 1] - vc) < 2 * GRID_STEP))
        if len(sel) < 4:
            knots.append((uc, vc))
            continue
        sel = sel[np.argsort(bfm_uv[sel, 1])]
        jump = np.linalg.norm(np.diff(disp[sel], axis=0), axis=1)
        i = int(np.argmax(jump))
        knots.append((uc, 0.5 * (bfm_uv[sel[i], 1] + bfm_uv[sel[i + 1], 1])))
    knots.append((corner, coarse[-1, 1]))
    k = np.array(knots)
    return 0.5 * (k + k[::-1] * np.array([-1.0, 1.0]))


def _lip_side(uv: np.ndarray, knots: np.ndarray) -> np.ndarray:
    """(n,) int: +1 above the lip line, -1 below, 0 outside the mouth's width (|u| >= corner)."""
    inside = np.abs(uv[:, 0]) < knots[-1, 0]
    line = np.interp(uv[:, 0], knots[:, 0], knots[:, 1])
    return np.where(inside, np.where(uv[:, 1] >= line, 1, -1), 0)


def _interpolation_matrix(bfm_uv: np.ndarray, nodes_uv: np.ndarray, loc: _Locator,
                          knots: np.ndarray) -> sp.csr_matrix:
    """Sparse (V, N) linear interpolation weights of the nodes from the BFM points.

    Nodes next to the mouth slit interpolate only from BFM points on their own side of the lip line,
    so that the upper and lower lips of the template move with the BFM's upper and lower lips.
    """
    ids, w = loc.barycentric(nodes_uv)
    node_side = _lip_side(nodes_uv, knots)
    bfm_side = _lip_side(bfm_uv, knots)
    near = np.abs(nodes_uv[:, 1] - np.interp(nodes_uv[:, 0], knots[:, 0], knots[:, 1])) < 2 * GRID_STEP
    for side in (1, -1):
        sel = np.flatnonzero((node_side == side) & near)
        pool = np.flatnonzero(bfm_side != -side)
        sid, sw = _Locator(bfm_uv[pool]).barycentric(nodes_uv[sel])
        reach = np.linalg.norm(bfm_uv[pool][sid] - nodes_uv[sel][:, None, :], axis=2).max(axis=1)
        ok = reach < 2 * COVERAGE  # a long triangle bridging the slit: use the nearest points instead
        ids[sel[ok]], w[sel[ok]] = pool[sid[ok]], sw[ok]
        if (~ok).any():
            d, nn = cKDTree(bfm_uv[pool]).query(nodes_uv[sel[~ok]], k=3)
            iw = 1.0 / np.maximum(d, 1e-9)
            ids[sel[~ok]], w[sel[~ok]] = pool[nn], iw / iw.sum(axis=1, keepdims=True)
    rows = np.repeat(np.arange(len(nodes_uv)), 3)
    return sp.csr_matrix((w.ravel(), (rows, ids.ravel())), shape=(len(nodes_uv), len(bfm_uv)))


def _smooth_nose(W: sp.csr_matrix, faces: np.ndarray, nodes_uv: np.ndarray, lm_uv: np.ndarray) -> sp.csr_matrix:
    """Taubin-smooth the interpolation rows (V, N) around the nose tip and nostrils.

    There the surface runs almost along the parametrisation's rays and the resampled grid comes out
    jagged (dihedral angles up to 135 degrees). Smoothing the interpolation matrix rather than the
    vertices keeps the bases consistent with the template. The weight falls smoothly from 1 at the
    nose's underside to 0 at an ellipse around it (landmarks 30..35), so there is no seam.
    """
    nv = len(nodes_uv)
    e = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    A = sp.coo_matrix((np.ones(len(e)), (e[:, 0], e[:, 1])), shape=(nv, nv))
    A = ((A + A.T) > 0).astype(np.float64).tocsr()
    P = sp.diags(1.0 / np.asarray(A.sum(axis=1)).ravel()) @ A  # neighbour average
    cv = 0.5 * (lm_uv[30, 1] + lm_uv[33, 1])
    hu = 0.65 * abs(lm_uv[35, 0] - lm_uv[31, 0]) + NOSE_SMOOTH_PAD
    hv = abs(lm_uv[30, 1] - lm_uv[33, 1]) + 1.3 * NOSE_SMOOTH_PAD
    d2 = (nodes_uv[:, 0] / hu) ** 2 + ((nodes_uv[:, 1] - cv) / hv) ** 2
    m = np.clip(1.0 - d2, 0.0, 1.0) ** 2
    # Taubin's lambda|mu steps: smooth without shrinking the nose.
    for k in range(2 * NOSE_SMOOTH_STEPS):
        rate = NOSE_SMOOTH_RATE if k % 2 == 0 else -NOSE_SMOOTH_RATE - 0.03
        W = (W + sp.diags(rate * m) @ (P @ W - W)).tocsr()
    W.eliminate_zeros()
    return W


def _assign_landmarks(verts: np.ndarray, cols: np.ndarray, target: np.ndarray, mirror: np.ndarray,
                      lip_side: np.ndarray) -> np.ndarray:
    """Distinct, mirror-consistent vertex ids (68,) nearest to the (symmetric) target points (68,3).

    The inner-lip landmarks 61-63 go to upper-lip vertices and 65-67 to lower-lip ones.
    """
    flip = IBUG68_FLIP
    out = np.full(68, -1, dtype=np.int64)
    # Solve for the image-left half and the midline, then mirror the rest.
    mid = np.flatnonzero(flip == np.arange(68))
    left = np.array([k for k in range(68) if flip[k] != k and target[k, 0] < 0])
    for ks, pool in ((mid, np.flatnonzero(cols == 0)), (left, np.flatnonzero(cols < 0))):
        d = np.linalg.norm(target[ks][:, None, :] - verts[pool][None, :, :], axis=2) ** 2
        for want, lms in ((1, (61, 62, 63)), (-1, (65, 66, 67))):
            rows_k = np.flatnonzero(np.isin(ks, lms))
            d[np.ix_(rows_k, np.flatnonzero(lip_side[pool] != want))] += 1e6
        ri, ci = linear_sum_assignment(d)
        out[ks[ri]] = pool[ci]
    for k in left:
        out[flip[k]] = mirror[out[k]]
    return out


def _candidates(rows: np.ndarray, cols: np.ndarray, landmarks: np.ndarray) -> np.ndarray:
    """(17, K) silhouette candidates: row j runs back -> front along the landmark's grid row (see docs).

    rows, cols: (V,) grid row and signed column of each vertex; landmarks: (68,) vertex ids.
    Every row includes its landmark's vertex.
    """
    K = NUM_CANDIDATES
    out = np.zeros((17, K), dtype=np.int64)
    for j in range(17):
        lm = landmarks[j]
        if j == 8:
            # Chin: the midline column from under the chin (back) up over the chin's front.
            col = np.flatnonzero(cols == 0)
            col = col[np.argsort(rows[col])]
            below = np.flatnonzero(rows[col] <= rows[lm])
            start = max(0, below[-1] - 2) if len(below) else 0
            out[j] = col[start:start + K]
            continue
        out[j] = row_candidates(rows, cols, int(lm), -1 if j < 8 else 1, K, f"contour row {j}")
    return out


def row_candidates(rows: np.ndarray, cols: np.ndarray, lm: int, side: int, k: int, label: str) -> np.ndarray:
    """(k,) candidate ids along landmark vertex ``lm``'s grid row, back (outermost) -> front, ``lm`` among them.

    rows, cols: (V,) grid row and signed column of each vertex; side: -1 (image left) or 1.
    The row runs from the back of the mesh to CANDIDATE_FRONT x the landmark's column,
    sampled evenly. ``label`` names the row in the error.

    Raises:
        ValueError: the row has fewer than k vertices on that side, or lacks ``lm``.
    """
    row = np.flatnonzero((rows == rows[lm]) & (np.sign(cols) == side))
    row = row[np.argsort(-side * cols[row])]  # outermost (back) first
    c_lm = abs(int(cols[lm]))
    c_front = min(int(np.floor(CANDIDATE_FRONT * c_lm)), c_lm - 1)
    sel = row[(np.abs(cols[row]) >= c_front)]
    if len(sel) < k:
        sel = row[:k]
    idx = np.unique(np.round(np.linspace(0, len(sel) - 1, k)).astype(int))
    if len(idx) < k or lm not in sel:
        raise ValueError(f"{label} has only {len(sel)} vertices (need {k}, landmark vertex {lm} among them)")
    # Put the landmark itself in (replacing the nearest sample keeps the order strict).
    pos = int(np.flatnonzero(sel == lm)[0])
    idx[np.argmin(np.abs(idx - pos))] = pos
    return sel[idx]


def build_face_model_arrays(bfm: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """Build the template and resample the bases.

    Args:
        bfm: the dict of :func:`cariface.assets.fetch.read_bfm_arrays` (BFM units).
    Returns:
        dict with vertices (V,3) float64 template units (centroid 0, RMS 0.5, y up, +z to the
        viewer), faces (F,3) int64 (counter-clockwise seen from outside), landmarks (68,) int64,
        contour_candidates (17,K) int64, mirror (V,) int64, grid_rc (V,2) int64 (row, signed column),
        id_basis (40,V,3) / exp_basis (10,V,3) float64 template units per unit coefficient,
        id_std (40,) / exp_std (10,) float64, scale () float64 (template units per BFM unit),
        axis_z () float64 (the cylinder axis x = 0, z = axis_z, template units).
    """
    mean = np.asarray(bfm["mean"], dtype=np.float64)
    ids = np.asarray(bfm["landmark_ids"], dtype=np.int64)
    bfm_uv = _param(mean)
    lm_uv = bfm_uv[ids]
    loc = _Locator(bfm_uv)
    mask, u, v = _grid_mask(bfm_uv, lm_uv, loc)
    ncols = len(u)
    knots = _lip_line(lm_uv, bfm_uv, np.asarray(bfm["exp_basis"]))
    faces = _grid_faces(mask)
    # Open the mouth: drop the triangles that bridge the lip line.
    uu, vv = np.meshgrid(u, v)
    node_side = _lip_side(np.stack([uu.ravel(), vv.ravel()], axis=1), knots)[faces]
    faces = _clean(faces[~((node_side == 1).any(axis=1) & (node_side == -1).any(axis=1))])
    used = np.unique(faces)
    remap = np.full(mask.size, -1, dtype=np.int64)
    remap[used] = np.arange(len(used))
    faces = remap[faces]
    rows = used // ncols
    cols = used % ncols - ncols // 2
    # Mirror: same row, negated column (the mask and clean-up are symmetric).
    lut = {(r, c): i for i, (r, c) in enumerate(zip(rows.tolist(), cols.tolist()))}
    try:
        mirror = np.array([lut[(r, -c)] for r, c in zip(rows.tolist(), cols.tolist())], dtype=np.int64)
    except KeyError as e:
        raise ValueError(f"template grid is not mirror symmetric at node {e}") from e
    nodes_uv = np.stack([u[used % ncols], v[rows]], axis=1)
    W = _smooth_nose(_interpolation_matrix(bfm_uv, nodes_uv, loc, knots), faces, nodes_uv, lm_uv)
    verts = W @ mean
    flipx = np.array([-1.0, 1.0, 1.0])
    verts = 0.5 * (verts + verts[mirror] * flipx)
    centre = verts.mean(axis=0)
    centre[0] = 0.0  # exactly, for the symmetric mesh: keeps the midline at x == 0
    rms = np.sqrt(((verts - centre) ** 2).sum(axis=1).mean())
    scale = TARGET_RMS / rms
    verts = (verts - centre) * scale

    def resample(basis: np.ndarray) -> np.ndarray:
        k, n, _ = basis.shape
        flat = basis.transpose(1, 0, 2).reshape(n, 3 * k)
        return np.ascontiguousarray((W @ flat).reshape(-1, k, 3).transpose(1, 0, 2) * scale)

    target = (mean[ids] - centre) * scale
    target = 0.5 * (target + target[IBUG68_FLIP] * flipx)
    landmarks = _assign_landmarks(verts, cols, target, mirror, _lip_side(nodes_uv, knots))
    cand = _candidates(rows, cols, landmarks)
    return {
        "vertices": verts,
        "faces": faces,
        "landmarks": landmarks,
        "contour_candidates": cand,
        "mirror": mirror,
        "grid_rc": np.stack([rows, cols], axis=1).astype(np.int64),
        "id_basis": resample(bfm["id_basis"]),
        "exp_basis": resample(bfm["exp_basis"]),
        "id_std": np.asarray(bfm["id_std"], dtype=np.float64),
        "exp_std": np.asarray(bfm["exp_std"], dtype=np.float64),
        "scale": np.float64(scale),
        # The parametrisation's vertical axis (x = 0, z = axis_z) in template units.
        "axis_z": np.float64(-centre[2] * scale),
    }
