"""Prefactored symmetric positive definite solves as autograd Functions.

The reconstruction system ``A x = b`` (A fixed, SPD, n x n) is solved for many
right-hand sides per training step. Two backends share one interface:

* ``SparseCholesky``: CHOLMOD through ``cholespy``; CPU (and CUDA, at most 128
  right-hand sides per call, handled by chunking).
* ``DenseInverse``: a precomputed ``A^{-1}`` and one matrix product; what the
  official release does, kept as the baseline and because a dense product can
  win on a GPU.

Both solve in float64 regardless of the input dtype: the factor is float64 and
a float32 right-hand side is promoted for the solve and cast back, so TF32 or
autocast can never touch it. Backward of ``x = A^{-1} b`` is ``A^{-1} g``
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
    """CHOLMOD factor of a sparse SPD matrix.

    Args:
        A: (n, n) scipy sparse SPD matrix (float64).
        device: where right-hand sides will live.
    """

    def __init__(self, A: sp.spmatrix, device: torch.device | str = "cpu"):
        from cholespy import CholeskySolverD, MatrixType

        A = sp.coo_matrix(A)
        self.n = A.shape[0]
        self.device = torch.device(device)
        ii = torch.as_tensor(A.row.astype(np.int32), device=self.device)
        jj = torch.as_tensor(A.col.astype(np.int32), device=self.device)
        x = torch.as_tensor(A.data.astype(np.float64), device=self.device)
        self._solver = CholeskySolverD(self.n, ii, jj, x, MatrixType.COO)

    def solve(self, b: torch.Tensor) -> torch.Tensor:
        dtype = b.dtype
        b64 = b.detach().to(self.device, torch.float64).contiguous()
        out = torch.empty_like(b64)
        if self.device.type == "cuda" and b64.shape[1] > _CUDA_MAX_RHS:
            for k in range(0, b64.shape[1], _CUDA_MAX_RHS):
                chunk = b64[:, k : k + _CUDA_MAX_RHS].contiguous()
                res = torch.empty_like(chunk)
                self._solver.solve(chunk, res)
                out[:, k : k + _CUDA_MAX_RHS] = res
        else:
            self._solver.solve(b64, out)
        return out.to(dtype)


class DenseInverse(SPDSolver):
    """Precomputed dense inverse of an SPD matrix (computed in float64 on ``device``).

    Args:
        A: (n, n) scipy sparse SPD matrix.
        device: device of the inverse and of the right-hand sides.
        dtype: storage dtype of the inverse. float64 by default; float32 halves
            memory, and matmuls in it run with TF32 disabled.
    """

    def __init__(self, A: sp.spmatrix, device: torch.device | str = "cpu", dtype=torch.float64):
        dense = torch.as_tensor(A.toarray(), dtype=torch.float64, device=device)
        L = torch.linalg.cholesky(dense)
        self.inverse = torch.cholesky_inverse(L).to(dtype)
        self.n = dense.shape[0]

    def solve(self, b: torch.Tensor) -> torch.Tensor:
        dtype = b.dtype
        rhs = b.detach().to(self.inverse.device, self.inverse.dtype)
        if rhs.is_cuda:
            prev = torch.backends.cuda.matmul.allow_tf32
            torch.backends.cuda.matmul.allow_tf32 = False
            try:
                x = self.inverse @ rhs
            finally:
                torch.backends.cuda.matmul.allow_tf32 = prev
        else:
            x = self.inverse @ rhs
        return x.to(dtype)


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
