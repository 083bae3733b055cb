"""Prefactored symmetric positive definite solves, and the T -> vertices layer as one autograd Function.

The reconstruction system ``A x = b`` (A fixed, SPD, n x n) is solved for many
right-hand sides per training step. Backends share the :class:`SPDSolver`
interface:

* ``BlockCholesky`` (in :mod:`cariface.geometry.block_cholesky`): block sparse
  Cholesky with dense fronts on torch's BLAS; the CPU default.
* ``SparseCholesky``: CHOLMOD through ``cholespy``; CPU and CUDA (right-hand
  sides go in chunks: cholespy takes at most 128 per call on CUDA, and on the
  CPU chunks of 48 run faster per column than one wide call).
* ``DenseInverse``: a precomputed ``A^{-1}`` and one matrix product; what the
  official release does, kept as the baseline and because a dense product can
  win on a GPU.

Float64 right-hand sides are solved in float64, float32 ones in float32 (see
each class); nothing here runs under autocast or TF32. Backward of
``x = A^{-1} b`` is ``A^{-1} g`` (A symmetric): the same solve.
"""

from __future__ import annotations

import contextlib
import math
import threading
import warnings

import numpy as np
import scipy.sparse as sp
import torch
from cholespy import CholeskySolverD, CholeskySolverF, MatrixType


def csr_tensor(m: sp.spmatrix, dtype: torch.dtype, device: torch.device | str) -> torch.Tensor:
    """A scipy sparse matrix as a torch sparse CSR tensor (sorted indices).

    Indices are int32 when the matrix is small enough (as they are on every face mesh), else
    int64: int32 is the sparse BLAS's own index type, and the product with the solve's
    right-hand sides took a fifth less time with it at batch 1 (the same numbers).
    """
    m = sp.csr_matrix(m)
    m.sort_indices()
    index = torch.int32 if max(m.nnz, *m.shape) < 2**31 - 1 else torch.int64
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # "CSR support is in beta"
        return torch.sparse_csr_tensor(
            torch.as_tensor(m.indptr, dtype=index),
            torch.as_tensor(m.indices, dtype=index),
            torch.as_tensor(m.data, dtype=dtype),
            size=m.shape,
            check_invariants=False,
        ).to(device)


@contextlib.contextmanager
def full_precision_matmul(device: torch.device):
    """TF32 off for CUDA matrix products inside the block (a no-op on the CPU).

    Explicit inverses of the reconstruction system have large entries of both
    signs; with TF32's 10-bit mantissa their products turn meshes into garbage.
    """
    if torch.device(device).type != "cuda":
        yield
        return
    prev = torch.backends.cuda.matmul.allow_tf32
    torch.backends.cuda.matmul.allow_tf32 = False
    try:
        yield
    finally:
        torch.backends.cuda.matmul.allow_tf32 = prev


class SPDSolver:
    """Interface: ``solve(b, out=None)`` with ``b`` (n, k) -> (n, k) (no autograd).

    ``columns`` is the number of right-hand sides a call handles best (None:
    any number); :func:`transform_solve` feeds batches in chunks of that width.
    """

    n: int
    columns: int | None = None

    def solve(self, b: torch.Tensor, out: torch.Tensor | None = None) -> torch.Tensor:  # pragma: no cover
        """Solve A x = b: b (n, k) float32/float64 -> x (n, k) in b's dtype (into ``out`` when given)."""
        raise NotImplementedError

    @staticmethod
    def _deliver(x: torch.Tensor, out: torch.Tensor | None, dtype: torch.dtype) -> torch.Tensor:
        """The solution ``x`` as the caller asked for it: into ``out`` if given, else in ``dtype``."""
        if out is None:
            return x.to(dtype)
        return out if x is out else out.copy_(x)


class SparseCholesky(SPDSolver):
    """CHOLMOD factor of a sparse SPD matrix, one per dtype (float32 and float64).

    A float32 right-hand side goes to cholespy's float32 entry point (its
    relative error on the reconstruction system is about 2e-5 against
    float64, well inside float32 training) and saves two full-size
    conversions per solve. Anything else is solved in float64.

    Args:
        A: (n, n) scipy sparse SPD matrix (float64).
        device: where right-hand sides will live.
    """

    def __init__(self, A: sp.spmatrix, device: torch.device | str = "cpu"):
        A = sp.coo_matrix(A)
        self.n = A.shape[0]
        self.device = torch.device(device)
        # cholespy takes at most 128 columns per call on CUDA; on the CPU
        # CHOLMOD runs about 20% faster per column in calls of about 48
        # (the double-precision work array then stays in L2) than in one of 96.
        self.columns = 126 if self.device.type == "cuda" else 48
        self._coo = A
        self._solvers: dict = {}

    def _solver(self, dtype: torch.dtype):
        if dtype not in self._solvers:
            cls = CholeskySolverF if dtype == torch.float32 else CholeskySolverD
            A = self._coo
            self._solvers[dtype] = cls(
                self.n,
                torch.as_tensor(A.row.astype(np.int32), device=self.device),
                torch.as_tensor(A.col.astype(np.int32), device=self.device),
                torch.as_tensor(A.data, dtype=dtype, device=self.device),
                MatrixType.COO,
            )
        return self._solvers[dtype]

    def solve(self, b: torch.Tensor, out: torch.Tensor | None = None) -> torch.Tensor:
        work = torch.float32 if b.dtype == torch.float32 else torch.float64
        rhs = b.detach().to(self.device, work).contiguous()
        solver = self._solver(work)
        direct = out is not None and out.dtype == work and out.device == self.device and out.is_contiguous()
        x = out if direct else torch.empty_like(rhs)
        if 0 < rhs.shape[1] <= self.columns:
            solver.solve(rhs, x)
        else:
            for k in range(0, rhs.shape[1], self.columns):
                part = rhs[:, k : k + self.columns].contiguous()
                res = torch.empty_like(part)
                solver.solve(part, res)
                x[:, k : k + self.columns] = res
        return self._deliver(x, out, b.dtype)


class DenseInverse(SPDSolver):
    """Precomputed dense inverse of an SPD matrix (computed in float64 on ``device``).

    A float32 right-hand side is multiplied by a float32 copy of the inverse (as
    the official release does; the product is where the time goes), a float64
    one by the float64 inverse, with TF32 off on CUDA (see
    :func:`full_precision_matmul`).

    Args:
        A: (n, n) scipy sparse SPD matrix.
        device: device of the inverse and of the right-hand sides.
    """

    def __init__(self, A: sp.spmatrix, device: torch.device | str = "cpu"):
        dense = torch.as_tensor(A.toarray(), dtype=torch.float64, device=device)
        L = torch.linalg.cholesky(dense)
        self.inverse = torch.cholesky_inverse(L)
        self._inverse32 = self.inverse.float()
        self.n = dense.shape[0]

    def solve(self, b: torch.Tensor, out: torch.Tensor | None = None) -> torch.Tensor:
        inv = self._inverse32 if b.dtype != torch.float64 else self.inverse
        rhs = b.detach().to(inv.device, inv.dtype)
        direct = out is not None and out.dtype == inv.dtype and out.device == inv.device
        with full_precision_matmul(rhs.device):
            x = torch.mm(inv, rhs, out=out) if direct else inv @ rhs
        return self._deliver(x, out, b.dtype)


class _Workspace(threading.local):
    """Per-thread scratch tensors reused across solves.

    The layer's intermediates are several MiB each at batch 32; fresh CPU
    allocations of that size come back from the allocator as new pages, and
    the page faults alone cost about as much as the copies themselves.
    Returned tensors are always fresh; only internal scratch lives here.
    """

    def __init__(self):
        self.flat: dict = {}

    def get(self, name: str, shape: tuple, like: torch.Tensor) -> torch.Tensor:
        numel = math.prod(shape)
        key = (name, like.dtype, str(like.device))
        buf = self.flat.get(key)
        # a buffer made under torch.inference_mode (a test stage) cannot be written
        # outside it, e.g. when the same process trains again (a multirun's next job)
        stale = buf is not None and buf.is_inference() and not torch.is_inference_mode_enabled()
        if buf is None or stale or buf.numel() < numel:
            buf = torch.empty(numel, dtype=like.dtype, device=like.device)
            self.flat[key] = buf
        return buf[:numel].view(shape)


_SCRATCH = _Workspace()


class _TransformSolveFn(torch.autograd.Function):
    """T (B, V, 3, 3) -> centred vertices (B, V, 3): ``x = A^{-1} N vec(T)`` then mean removal.

    One Function for the whole layer, so that each direction makes exactly the
    layout copies it needs and autograd keeps nothing but the constants.
    Samples go through in chunks of ``solver.columns // 3``; within a chunk of
    b samples the right-hand-side columns are ordered (a, b), a the row of T.
    Backward: the centring is a symmetric projection and A is symmetric, so
    ``dT = N^T A^{-1} (g - mean g)``, laid back out like T.
    """

    @staticmethod
    def forward(ctx, T, N, Nt, solver):
        B, V = T.shape[:2]
        ctx.consts = (Nt, solver)
        out = torch.empty(B, V, 3, dtype=T.dtype, device=T.device)
        for s, b in _chunks(B, solver):
            X = _SCRATCH.get("X", (V, 3, 3, b), T)  # [j, c, a, b]
            X.copy_(T[s : s + b].permute(1, 3, 2, 0))
            _solve_chunk(X, N, solver, out[s : s + b])
        return out

    @staticmethod
    def backward(ctx, g):
        Nt, solver = ctx.consts
        B, V = g.shape[:2]
        grad = torch.empty(B, V, 3, 3, dtype=g.dtype, device=g.device)
        for s, b in _chunks(B, solver):
            gs = g[s : s + b]
            G = _SCRATCH.get("rhs", (V, 3, b), g)
            torch.sub(gs.permute(1, 2, 0), gs.mean(dim=1).t(), out=G)
            y = solver.solve(G.view(V, 3 * b), out=_SCRATCH.get("x", (V, 3 * b), g))
            gX = torch.mm(Nt, y, out=_SCRATCH.get("gX", (3 * V, 3 * b), g))  # [j, c, a, b]
            # Two copies with long inner runs: one four-axis permute to [b, j, a, c]
            # has an inner axis of 3 and costs about three times as much.
            jacb = _SCRATCH.get("X", (V, 3, 3, b), g)
            jacb.copy_(gX.view(V, 3, 3, b).permute(0, 2, 1, 3))
            grad[s : s + b].view(b, 9 * V).copy_(jacb.view(9 * V, b).t())
        return grad, None, None, None


def _solve_chunk(X: torch.Tensor, N: torch.Tensor, solver: SPDSolver, out: torch.Tensor) -> None:
    """Right-hand sides X (V, 3, 3, b) ``[j, c, a, b] = T[b, j, a, c]`` -> centred vertices written to out (b, V, 3)."""
    V, b = X.shape[0], X.shape[3]
    rhs = torch.mm(N, X.view(3 * V, 3 * b), out=_SCRATCH.get("rhs", (V, 3 * b), X))
    x = solver.solve(rhs, out=_SCRATCH.get("x", (V, 3 * b), X)).view(V, 3, b)
    torch.sub(x.permute(2, 0, 1), x.mean(dim=0).t()[:, None], out=out)


def transform_solve_rows(Tt: torch.Tensor, N: torch.Tensor, solver: SPDSolver) -> torch.Tensor:
    """:func:`transform_solve` without autograd, of transforms laid out one entry per row.

    Args:
        Tt: (3, 3, B, V) ``Tt[c, a, b, j] = T[b, j, a, c]``, float32 or float64: the layout in
            which :meth:`cariface.geometry.deformation.DeformationModel.decode` computes them
            (copying it into the solve's columns writes strided but reads in order: a fifth of
            the cost of gathering the usual (B, V, 3, 3) layout).
        N: (V, 3V) CSR right-hand-side matrix, as for :func:`transform_solve`.
        solver: the prefactored system.
    Returns:
        (B, V, 3) centred vertices, dtype of Tt.
    """
    B, V = Tt.shape[2:]
    if Tt.shape[:2] != (3, 3) or V != solver.n:
        raise ValueError(f"Tt must have shape (3, 3, B, {solver.n}), got {tuple(Tt.shape)}")
    out = torch.empty(B, V, 3, dtype=Tt.dtype, device=Tt.device)
    with torch.no_grad(), torch.autocast(device_type=Tt.device.type, enabled=False):
        for s, b in _chunks(B, solver):
            X = _SCRATCH.get("X", (V, 3, 3, b), Tt)
            X.permute(1, 2, 3, 0).copy_(Tt[:, :, s : s + b])
            _solve_chunk(X, N, solver, out[s : s + b])
    return out


def _chunks(B: int, solver: SPDSolver):
    step = B if solver.columns is None else max(1, solver.columns // 3)
    for s in range(0, B, step):
        yield s, min(step, B - s)


def transform_solve(T: torch.Tensor, N: torch.Tensor, Nt: torch.Tensor, solver: SPDSolver) -> torch.Tensor:
    """Differentiable vertices from per-vertex transforms.

    Args:
        T: (B, V, 3, 3) transforms, float32 or float64.
        N: (V, 3V) constant sparse CSR right-hand-side matrix, rows i and
            columns (j, c): ``b_i[a] = sum_{j,c} N[i, (j,c)] T_j[a, c]``.
        Nt: ``N`` transposed, in CSR (torch's own backward through a CSR
            product is slow or missing).
        solver: a prefactored :class:`SPDSolver` of the V x V system.
    Returns:
        (B, V, 3) solutions with their mean over vertices removed, dtype of T.
    """
    if T.dim() != 4 or T.shape[2:] != (3, 3) or T.shape[1] != solver.n:
        raise ValueError(f"T must have shape (B, {solver.n}, 3, 3), got {tuple(T.shape)}")
    with torch.autocast(device_type=T.device.type, enabled=False):
        return _TransformSolveFn.apply(T, N, Nt, solver)
