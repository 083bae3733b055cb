"""One-ring neighbourhoods, cotangent weights and the mesh reconstruction system.

All functions here are numpy/scipy, float64, run once per template.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import scipy.sparse as sp
import torch
from scipy.sparse.csgraph import breadth_first_order


class EdgeSet(NamedTuple):
    """Directed one-ring edges of a triangle mesh.

    Attributes:
        src: (E,) int64 vertex i of edge i -> j.
        dst: (E,) int64 vertex j (a one-ring neighbour of i).
        weight: (E,) float64 cotangent weight c_ij (= c_ji), clamped below.
        undirected: (U, 2) int64 the undirected edges, i < j.
    """

    src: np.ndarray
    dst: np.ndarray
    weight: np.ndarray
    undirected: np.ndarray


def _check_mesh(vertices: np.ndarray, faces: np.ndarray) -> None:
    if vertices.ndim != 2 or vertices.shape[1] != 3:
        raise ValueError(f"vertices must have shape (V, 3), got {vertices.shape}")
    if faces.ndim != 2 or faces.shape[1] != 3:
        raise ValueError(f"faces must have shape (F, 3), got {faces.shape}")
    if not np.isfinite(vertices).all():
        raise ValueError("vertices contain NaN or inf")
    if faces.size and (faces.min() < 0 or faces.max() >= len(vertices)):
        raise ValueError(f"face indices must lie in [0, {len(vertices)}), got [{faces.min()}, {faces.max()}]")


def cotangent_edges(vertices: np.ndarray, faces: np.ndarray, min_weight: float = 1e-2) -> EdgeSet:
    """Cotangent weights of every undirected edge, expanded to directed one-ring edges.

    c_ij = (cot a_ij + cot b_ij) / 2 with a, b the angles opposite the edge (one
    angle on a boundary). Raw cotangent weights are negative for obtuse
    neighbourhoods, which makes the per-vertex fit ill-posed, so they are clamped
    to ``min_weight`` times the mean weight.

    Args:
        vertices: (V, 3) float64 template positions.
        faces: (F, 3) int64 triangles.
        min_weight: clamp, relative to the mean of the raw weights.
    Returns:
        :class:`EdgeSet` with E = 2 U directed edges.
    """
    vertices = np.asarray(vertices, dtype=np.float64)
    faces = np.asarray(faces, dtype=np.int64)
    _check_mesh(vertices, faces)
    V = len(vertices)
    cots = []
    pairs = []
    for k in range(3):
        i, j, o = faces[:, (k + 1) % 3], faces[:, (k + 2) % 3], faces[:, k]
        a = vertices[i] - vertices[o]
        b = vertices[j] - vertices[o]
        cross = np.linalg.norm(np.cross(a, b), axis=1)
        cot = np.einsum("ij,ij->i", a, b) / np.maximum(cross, 1e-300)
        cots.append(cot)
        pairs.append(np.stack([np.minimum(i, j), np.maximum(i, j)], axis=1))
    pairs = np.concatenate(pairs)
    cots = np.concatenate(cots)
    key = pairs[:, 0] * V + pairs[:, 1]
    uniq, inv = np.unique(key, return_inverse=True)
    w = np.zeros(len(uniq))
    np.add.at(w, inv, 0.5 * cots)
    undirected = np.stack([uniq // V, uniq % V], axis=1)
    floor = min_weight * np.abs(w).mean()
    w = np.maximum(w, floor)
    src = np.concatenate([undirected[:, 0], undirected[:, 1]])
    dst = np.concatenate([undirected[:, 1], undirected[:, 0]])
    return EdgeSet(src, dst, np.concatenate([w, w]), undirected)


def ring_gram(src, weight, edge_vectors, num_vertices: int):
    """Per-vertex one-ring Gram matrices ``C_i = sum_j c_ij e_ij e_ij^T`` (Eq. 5's quadratic term).

    Args:
        src: (E,) int source vertex of each directed edge.
        weight: (E,) float ``c_ij``.
        edge_vectors: (E, 3) float ``e_ij = q_i - q_j``, template units.
        num_vertices: V.
    Returns:
        (V, 3, 3) float64, template units^2; a torch tensor (on the edges' device) when
        ``edge_vectors`` is one, else an ndarray.
    """
    if torch.is_tensor(edge_vectors):
        e, c = edge_vectors, torch.as_tensor(weight, device=edge_vectors.device)
        out = torch.zeros(num_vertices, 9, dtype=torch.float64, device=e.device)
        out.index_add_(0, torch.as_tensor(src, device=e.device), (c[:, None, None] * e[:, :, None] * e[:, None, :]).reshape(-1, 9))
        return out.reshape(-1, 3, 3)
    e = np.asarray(edge_vectors)
    gram = np.zeros((num_vertices, 3, 3))
    np.add.at(gram, src, np.asarray(weight)[:, None, None] * e[:, :, None] * e[:, None, :])
    return gram


def laplacian_matrix(num_vertices: int, edges: EdgeSet) -> sp.csr_matrix:
    """Weighted graph Laplacian L (V, V): L_ii = sum_j c_ij, L_ij = -c_ij."""
    V = num_vertices
    off = sp.coo_matrix((-edges.weight, (edges.src, edges.dst)), shape=(V, V))
    deg = np.zeros(V)
    np.add.at(deg, edges.src, edges.weight)
    return (off + sp.diags(deg)).tocsr()


def rhs_matrices(vertices: np.ndarray, edges: EdgeSet) -> tuple[np.ndarray, sp.csr_matrix]:
    """The constant parts of the reconstruction right-hand side.

    The solve minimises sum_i sum_j c_ij |(p_i - p_j) - (T_i + T_j)/2 (q_i - q_j)|^2,
    whose normal equations are L p = b with

        b_i = 1/2 T_i d_i + 1/2 sum_j c_ij T_j e_ij,   e_ij = q_i - q_j,  d_i = sum_j c_ij e_ij.

    The second term is linear in T; it is returned as a sparse matrix M of shape
    (V, 3V) with M[i, 3 j + c] = c_ij e_ij[c], so that
    ``b2[i, a] = sum_{j,c} M[i, 3j+c] T[j, a, c]``.

    Args:
        vertices: (V, 3) template positions q.
        edges: the template's :class:`EdgeSet`.
    Returns:
        d: (V, 3) float64; M: (V, 3V) scipy CSR.
    """
    V = len(vertices)
    e = vertices[edges.src] - vertices[edges.dst]
    ce = edges.weight[:, None] * e
    d = np.zeros((V, 3))
    np.add.at(d, edges.src, ce)
    rows = np.repeat(edges.src, 3)
    cols = (3 * edges.dst[:, None] + np.arange(3)[None]).reshape(-1)
    M = sp.coo_matrix((ce.reshape(-1), (rows, cols)), shape=(V, 3 * V)).tocsr()
    return d, M


def bfs_order(num_vertices: int, edges: EdgeSet, root: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Breadth-first spanning forest of the mesh graph.

    Returns:
        order: (V,) int64 vertices in visiting order (every component, roots first).
        parent: (V,) int64 parent of each vertex in the forest, -1 for roots.
    """
    A = sp.coo_matrix((np.ones(len(edges.src)), (edges.src, edges.dst)), shape=(num_vertices,) * 2).tocsr()
    parent = np.full(num_vertices, -1, dtype=np.int64)
    seen = np.zeros(num_vertices, dtype=bool)
    order = []
    for start in [root] + list(range(num_vertices)):
        if seen[start]:
            continue
        o, p = breadth_first_order(A, start, directed=False, return_predecessors=True)
        seen[o] = True
        order.append(o)
        mask = p[o] >= 0
        parent[o[mask]] = p[o[mask]]
    return np.concatenate(order).astype(np.int64), parent
