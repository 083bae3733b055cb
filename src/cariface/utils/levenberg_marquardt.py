"""One batched Levenberg-Marquardt step search, shared by the Eq. 5 fit and the landmark fit.

Both solvers hold, for a batch of problems, the Gauss-Newton matrix ``J^T J``,
the gradient ``J^T r``, the energy and a Marquardt factor per problem, and try
damped steps until each problem's energy drops; only how a trial point is
evaluated and what is kept from it differ (the callbacks).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import torch


def spd_solve(lhs: torch.Tensor, rhs: torch.Tensor) -> torch.Tensor:
    """``lhs^-1 rhs`` for symmetric positive definite ``lhs`` (b, P, P), ``rhs`` (b, P) -> (b, P).

    A damped Gauss-Newton matrix is SPD, so a batched Cholesky does the solve. Why not
    ``torch.linalg.solve``: with an explicit ``torch.set_num_threads(n > 1)`` (the benchmarks
    set it) torch 2.14's batched LU on CPU returns garbage pivots for b >= 2 and the solve
    raises (MKL "DLASWP parameter 6"); Cholesky is unaffected. A problem whose factorisation
    fails (not positive definite to precision) falls back to its own LU solve.
    """
    chol, info = torch.linalg.cholesky_ex(lhs)
    out = torch.cholesky_solve(rhs[..., None], chol)[..., 0]
    for i in (info != 0).nonzero()[:, 0].tolist():
        out[i] = torch.linalg.solve(lhs[i], rhs[i])
    return out


def marquardt_steps(
    jtj: torch.Tensor,
    jtr: torch.Tensor,
    scale: torch.Tensor,
    idx: torch.Tensor,
    state: dict[str, torch.Tensor],
    trial: Callable[[torch.Tensor, torch.Tensor], tuple[torch.Tensor, Any]],
    accept: Callable[[torch.Tensor, torch.Tensor, torch.Tensor, Any], None],
    *,
    max_tries: int,
    rtol: float,
    lam_floor: float,
) -> None:
    """Try damped steps ``-(J^T J + lam diag(scale))^-1 J^T r`` until each problem's energy drops.

    Args:
        jtj: (b, P, P), jtr: (b, P), scale: (b, P) Marquardt scaling, rows for the problems ``idx``.
        idx: (b,) indices of these problems in the batch.
        state: batch-wide (B,) tensors ``energy``, ``lam``, ``iters`` (long), ``active`` (bool),
            updated in place: an accepted step lowers ``energy``, divides ``lam`` by 3 (not below
            ``lam_floor``) and counts in ``iters``; a rejected one multiplies ``lam`` by 10; a
            problem whose step gains less than ``rtol`` times its energy, or that finds no lowering
            step in ``max_tries``, becomes inactive.
        trial: ``(batch indices (t,), steps (t, P)) -> (energies (t,), payload)`` at the trial points.
        accept: ``(accepted batch indices (a,), ok mask (t,), steps (t, P), payload)``: keep the trial points.
    """
    energy, lam, iters, active = state["energy"], state["lam"], state["iters"], state["active"]
    pending = torch.ones(idx.numel(), dtype=torch.bool, device=idx.device)
    for _ in range(max_tries):
        pid = pending.nonzero()[:, 0]
        if pid.numel() == 0:
            break
        mi = idx[pid]
        lhs = jtj[pid] + lam[mi, None, None] * torch.diag_embed(scale[pid])
        step = -spd_solve(lhs, jtr[pid])
        e_try, payload = trial(mi, step)
        ok = torch.isfinite(e_try) & (e_try < energy[mi])
        good = mi[ok]
        gain = energy[good] - e_try[ok]
        accept(good, ok, step, payload)
        energy[good] = e_try[ok]
        iters[good] += 1
        lam[good] = torch.clamp(lam[good] / 3, min=lam_floor)
        active[good[gain <= rtol * energy[good].abs().clamp_min(1e-300)]] = False  # tiny relative gain: converged
        lam[mi[~ok]] *= 10
        pending[pid[ok]] = False
    active[idx[pending]] = False  # no step lowered the energy: at a minimum (to precision)
