"""Prefactored symmetric positive definite solves as autograd Functions.

The reconstruction system ``A x = b`` (A fixed, SPD, n x n) is solved for many
right-hand sides per training step. Two backends share one interface:

* ``SparseCholesky``: CHOLMOD through ``cholespy``; CPU (and CUDA, at most 128
  right-hand sides per call, handled by chunking).
* ``DenseInverse``: a precomputed ``A^{-1}`` and one matrix product; what the
  official release does, kept as the baseline and because a dense product can
  win on a GPU.

Float64 right-hand sides are solved in float64, float32 ones in float32 (see
each class); nothing here runs under autocast or TF32. Backward of ``x = A^{-1} b`` is ``A^{-1} g``
(A symmetric): the same solve.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
import torch

_CUDA_MAX_RHS = 128


class SPDSolver:
    """Interface: ``solve(b: (n, k) tensor) -> (n, k) tensor`` (no autograd)."""

    n: int

    def solve(self, b: torch.Tensor) -> torch.Tensor:  # pragma: no cover - interface
        raise NotImplementedError


class SparseCholesky(SPDSolver):
    """CHOLMOD factor of a sparse SPD matrix, one per dtype (float32 and float64).

    A float32 right-hand side is solved with a float32 factor: on the
    reconstruction system its relative error is about 5e-6 (measured against
    the float64 factor), well inside float32 training, and it saves two
    full-size conversions per solve. Anything else is solved in float64.

    Args:
        A: (n, n) scipy sparse SPD matrix (float64).
        device: where right-hand sides will live.
    """

    def __init__(self, A: sp.spmatrix, device: torch.device | str = "cpu"):
        A = sp.coo_matrix(A)
        self.n = A.shape[0]
        self.device = torch.device(device)
        self._coo = A
        self._solvers: dict = {}

    def _solver(self, dtype: torch.dtype):
        if dtype not in self._solvers:
            from cholespy import CholeskySolverD, CholeskySolverF, MatrixType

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

    def solve(self, b: torch.Tensor) -> torch.Tensor:
        work = torch.float32 if b.dtype == torch.float32 else torch.float64
        rhs = b.detach().to(self.device, work).contiguous()
        solver = self._solver(work)
        out = torch.empty_like(rhs)
        if self.device.type == "cuda" and rhs.shape[1] > _CUDA_MAX_RHS:
            for k in range(0, rhs.shape[1], _CUDA_MAX_RHS):
                chunk = rhs[:, k : k + _CUDA_MAX_RHS].contiguous()
                res = torch.empty_like(chunk)
                solver.solve(chunk, res)
                out[:, k : k + _CUDA_MAX_RHS] = res
        else:
            solver.solve(rhs, out)
        return out.to(b.dtype)


class DenseInverse(SPDSolver):
    """Precomputed dense inverse of an SPD matrix (computed in float64 on ``device``).

    A float32 right-hand side is multiplied by a float32 copy of the inverse (as
    the official release does; the product is where the time goes), a float64
    one by the float64 inverse. TF32 is switched off around CUDA products: the
    inverse has large entries of both signs, and TF32's 10-bit mantissa turns
    the result into garbage.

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

    def solve(self, b: torch.Tensor) -> torch.Tensor:
        inv = self._inverse32 if b.dtype != torch.float64 else self.inverse
        rhs = b.detach().to(inv.device, inv.dtype)
        if rhs.is_cuda:
            prev = torch.backends.cuda.matmul.allow_tf32
            torch.backends.cuda.matmul.allow_tf32 = False
            try:
                x = inv @ rhs
            finally:
                torch.backends.cuda.matmul.allow_tf32 = prev
        else:
            x = inv @ rhs
        return x.to(b.dtype)


class _SolveFn(torch.autograd.Function):
    @staticmethod
    def forward(ctx, b: torch.Tensor, solver: SPDSolver) -> torch.Tensor:
        ctx.solver = solver
        return solver.solve(b)

    @staticmethod
    def backward(ctx, grad: torch.Tensor):
        return ctx.solver.solve(grad.contiguous()), None


def spd_solve(b: torch.Tensor, solver: SPDSolver) -> torch.Tensor:
    """Differentiable ``A^{-1} b``.

    Args:
        b: (n, k) right-hand sides, float32 or float64.
        solver: a prefactored :class:`SPDSolver` of A.
    Returns:
        (n, k) solutions, same dtype as ``b``.
    """
    if b.dim() != 2 or b.shape[0] != solver.n:
        raise ValueError(f"right-hand side must have shape ({solver.n}, k), got {tuple(b.shape)}")
    with torch.autocast(device_type=b.device.type, enabled=False):
        return _SolveFn.apply(b, solver)


class _SparseMatmulFn(torch.autograd.Function):
    @staticmethod
    def forward(ctx, X: torch.Tensor, M: torch.Tensor, Mt: torch.Tensor) -> torch.Tensor:
        ctx.Mt = Mt
        return M @ X

    @staticmethod
    def backward(ctx, grad: torch.Tensor):
        return ctx.Mt @ grad.contiguous(), None, None


def sparse_matmul(M: torch.Tensor, Mt: torch.Tensor, X: torch.Tensor) -> torch.Tensor:
    """``M @ X`` for a constant sparse CSR ``M`` (m, n), differentiable in dense ``X`` (n, k).

    ``Mt`` is ``M`` transposed, in CSR too: torch's own backward through a CSR
    product is slow or missing, and a constant matrix needs no gradient.
    """
    return _SparseMatmulFn.apply(X, M, Mt)
