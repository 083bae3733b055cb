"""Block Cholesky solve of the reconstruction system, with dense fronts on torch's BLAS.

One level of nested dissection: the mesh is cut into ``p`` patches by recursive
coordinate bisection and a vertex separator ``S`` that no edge crosses, so the
reordered system is

    A = [[A_II, A_IS], [A_SI, A_SS]],   A_II block diagonal (one block per patch).

Eliminating the patches leaves the Schur complement ``C = A_SS - A_SI A_II^-1 A_IS``
(dense, |S| x |S|). A solve is then

    y   = A_II^-1 b_I                 (one batched product over the patches)
    x_S = C^-1 (b_S - A_SI y)
    x_I = A_II^-1 (b_I - A_IS x_S)    (a second batched product)

The patch blocks (about 100 x 100) and ``C`` (about 1000 x 1000 on a 6k-vertex
face) are kept as explicit inverses, computed in float64 from their Cholesky
factors: applying them is a handful of large GEMMs through torch's BLAS,
about four times faster than batched triangular solves of the same factors,
and several times faster than CHOLMOD's column-by-column solve in the
``cholespy`` wheel (reference BLAS, GIL held). The blocks are small and well
conditioned, and ``C`` is inverted in float64; the float32 result agrees with
a float64 CHOLMOD solve to a relative 2e-7 on the built-in template (the
tests hold it under 1e-5).
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
import torch

from .solve import SPDSolver, csr_tensor, full_precision_matmul


def bisect(points: np.ndarray, leaves: int) -> np.ndarray:
    """Recursive coordinate bisection into ``leaves`` (a power of two) equal parts.

    Each split is at the median along the cell's widest axis (of the points'
    two principal directions).

    Args:
        points: (n, d) positions.
        leaves: number of parts, a power of two.
    Returns:
        (n,) int64 part ids in [0, leaves).
    """
    if leaves < 1 or leaves & (leaves - 1):
        raise ValueError(f"leaves must be a power of two, got {leaves}")
    centred = points - points.mean(axis=0)
    axes = np.linalg.svd(centred, full_matrices=False)[2][:2]
    plane = centred @ axes.T  # (n, 2)
    part = np.zeros(len(points), dtype=np.int64)
    cells = [np.arange(len(points))]
    while len(cells) < leaves:
        split = []
        for ids in cells:
            coords = plane[ids]
            axis = int(np.argmax(coords.max(axis=0) - coords.min(axis=0)))
            order = ids[np.argsort(coords[:, axis], kind="stable")]
            half = len(order) // 2
            split += [order[:half], order[half:]]
        cells = split
    for k, ids in enumerate(cells):
        part[ids] = k
    return part


def vertex_separator(A: sp.csr_matrix, part: np.ndarray) -> np.ndarray:
    """A vertex set that every edge between two different parts touches.

    Each cross-part edge is covered by its endpoint with more cross-part
    edges (ties: the higher part id), so that a cut mostly takes one row of
    vertices rather than both rows along it.

    Returns:
        (n,) bool mask of separator vertices.
    """
    coo = sp.coo_matrix(A)
    cross = (part[coo.row] != part[coo.col]) & (coo.row < coo.col)
    u, v = coo.row[cross], coo.col[cross]
    degree = np.bincount(np.concatenate([u, v]), minlength=A.shape[0])
    sep = np.zeros(A.shape[0], dtype=bool)
    pick_u = (degree[u] > degree[v]) | ((degree[u] == degree[v]) & (part[u] > part[v]))
    sep[np.where(pick_u, u, v)] = True
    return sep


class BlockCholesky(SPDSolver):
    """Prefactored solve ``A^{-1} b`` by one-level block elimination (see the module).

    Args:
        A: (n, n) scipy sparse SPD matrix whose graph is a mesh.
        points: (n, d) vertex positions, used to cut the mesh into patches.
        device: device of the factors and the right-hand sides.
        patch_size: target vertices per patch (the number of patches is the
            power of two nearest ``n / patch_size``).
    """

    def __init__(self, A: sp.spmatrix, points: np.ndarray, device: torch.device | str = "cpu", patch_size: int = 180):
        A = sp.csr_matrix(A, dtype=np.float64)
        n = A.shape[0]
        if points.shape[0] != n:
            raise ValueError(f"points must have {n} rows, got {points.shape[0]}")
        self.n = n
        self.device = torch.device(device)
        self.columns = None
        leaves = 2 ** max(0, int(round(np.log2(max(1.0, n / patch_size)))))
        part = bisect(np.asarray(points, dtype=np.float64), leaves)
        sep = vertex_separator(A, part)
        sep_ids = np.nonzero(sep)[0]
        inner = np.nonzero(~sep)[0]
        inner = inner[np.argsort(part[inner], kind="stable")]
        counts = np.bincount(part[inner], minlength=leaves)
        width = int(counts.max())
        starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
        # Patch k occupies slots [k * width, k * width + counts[k]) of the padded layout.
        slot = np.repeat(np.arange(leaves) * width - starts, counts) + np.arange(len(inner))

        # Padding slots get identity rows so that the batched factorisation
        # goes through; their rows and columns of the inverse are zeroed after.
        blocks = np.tile(np.eye(width), (leaves, 1, 1))
        A_II = A[inner][:, inner].tocsr()
        for k in range(leaves):
            lo, n_k = starts[k], counts[k]
            blocks[k, :n_k, :n_k] = A_II[lo : lo + n_k, lo : lo + n_k].toarray()
        blocks = torch.cholesky_inverse(torch.linalg.cholesky(torch.as_tensor(blocks)))
        valid = torch.as_tensor(np.arange(width)[None, :] < counts[:, None])
        blocks = blocks * (valid[:, :, None] & valid[:, None, :])
        schur = torch.as_tensor(A[sep_ids][:, sep_ids].toarray())
        A_SI = A[sep_ids][:, inner].tocsc()
        for k in range(leaves):
            lo, n_k = starts[k], counts[k]
            coupling = A_SI[:, lo : lo + n_k]  # (|S|, n_k), nonzero only on rows next to the patch
            rows = np.unique(coupling.nonzero()[0])
            if len(rows):
                W = torch.as_tensor(coupling[rows].toarray())
                r = torch.as_tensor(rows)
                schur[r[:, None], r[None, :]] -= W @ blocks[k, :n_k, :n_k] @ W.T
        if len(sep_ids):
            schur = torch.cholesky_inverse(torch.linalg.cholesky(schur))
        coo = A_SI.tocoo()
        A_SI_pad = sp.csr_matrix((coo.data, (coo.row, slot[coo.col])), shape=(len(sep_ids), leaves * width))

        self.num_patches, self.width, self.separator_size = leaves, width, len(sep_ids)
        self._f64 = {
            "blocks": blocks.to(self.device),
            "schur_inv": schur.to(self.device),
            "A_SI": csr_tensor(A_SI_pad, torch.float64, self.device),
            "A_IS": csr_tensor(A_SI_pad.T, torch.float64, self.device),
        }
        self._f32: dict | None = None
        self._inner = torch.as_tensor(inner, device=self.device)
        self._slot = torch.as_tensor(slot, device=self.device)
        self._sep = torch.as_tensor(sep_ids, device=self.device)
        # Gather for the padded layout: padding slots read vertex 0, harmless
        # because the padded rows and columns of the block inverses are zero.
        gather = np.zeros(leaves * width, dtype=np.int64)
        gather[slot] = inner
        self._gather = torch.as_tensor(gather, device=self.device)

    def _factors(self, dtype: torch.dtype) -> dict:
        if dtype == torch.float64:
            return self._f64
        if self._f32 is None:
            self._f32 = {k: v.to(torch.float32) for k, v in self._f64.items()}
        return self._f32

    def solve(self, b: torch.Tensor, out: torch.Tensor | None = None) -> torch.Tensor:
        work = torch.float64 if b.dtype == torch.float64 else torch.float32
        rhs = b.detach().to(self.device, work)
        f = self._factors(work)
        k = rhs.shape[1]
        p, w = self.num_patches, self.width
        with full_precision_matmul(self.device):
            b_I = rhs.index_select(0, self._gather).view(p, w, k)
            y = torch.bmm(f["blocks"], b_I)
            r_S = rhs.index_select(0, self._sep) - f["A_SI"] @ y.view(p * w, k)
            x_S = f["schur_inv"] @ r_S
            b_I -= (f["A_IS"] @ x_S).view(p, w, k)
            x_I = torch.bmm(f["blocks"], b_I).view(p * w, k)
        x = out if out is not None and out.dtype == work and out.device == self.device else torch.empty_like(rhs)
        x.index_copy_(0, self._inner, x_I.index_select(0, self._slot))
        x.index_copy_(0, self._sep, x_S)
        return self._deliver(x, out, b.dtype)
