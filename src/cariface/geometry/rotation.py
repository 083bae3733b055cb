"""Rotations, in one place: so(3) exp/log, the cross-product matrix, the SO(3) left Jacobian and the
polar decomposition (thin wrappers over roma/torch where roma has the operation)."""

from __future__ import annotations

import math

import numpy as np
import roma
import torch


def exp_so3(r: torch.Tensor) -> torch.Tensor:
    """Axis-angle (..., 3) radians -> rotation matrices (..., 3, 3); any angle, finite gradients at 0.

    With gradients wanted this is roma's; without (inference, the silhouette rule) the
    closed form of :func:`rodrigues_rows`, which agrees with it to float rounding in half
    the time for one pose (110 against 220 microseconds on the AMD VM of docs/benchmarks.md)
    and a third of it for the 5,799 rotations of a face.
    """
    if torch.is_grad_enabled() and r.requires_grad:
        return roma.rotvec_to_rotmat(r)
    rows = rodrigues_rows(*r.unbind(-1))
    return torch.stack(rows, dim=-1).reshape(*r.shape[:-1], 3, 3)


def rodrigues_rows(x: torch.Tensor, y: torch.Tensor, z: torch.Tensor) -> list[torch.Tensor]:
    """The nine entries of ``exp`` of axis-angles with components x, y, z (each of one shape), row-major.

    ``R = cos t I + sin(t)/t K + (1 - cos t)/t^2 r r^T`` (t = |r|, K the cross-product matrix
    of r). ``(1 - cos t)/t^2`` is evaluated as ``(sin(t/2)/(t/2))^2 / 2``, which keeps its
    float32 precision at small angles where ``1 - cos t`` cancels. ``sin(u)/u`` is taken at
    u no smaller than the dtype's smallest normal number, where ``sin u == u``: exactly 1 at
    t = 0 (the identity), in three cheap operations (``torch.sinc`` costs as much as all
    three). No gradient: the derivative of t = sqrt(x^2 + y^2 + z^2) is infinite at 0
    (:func:`exp_so3` gives roma's then).

    Returns:
        [R00, R01, R02, R10, ..., R22], each of the inputs' shape.
    """
    t2 = x * x + y * y + z * z
    t = t2.sqrt().clamp_min_(torch.finfo(t2.dtype).tiny)
    a = t.sin().div_(t)  # sin t / t
    half = 0.5 * t
    h = half.sin().div_(half)
    b = 0.5 * h * h  # (1 - cos t) / t^2
    c = 1 - b * t2  # cos t
    bx, by, bz = b * x, b * y, b * z
    ax, ay, az = a * x, a * y, a * z
    bxy, bxz, byz = bx * y, bx * z, by * z
    return [c + bx * x, bxy - az, bxz + ay,
            bxy + az, c + by * y, byz - ax,
            bxz - ay, byz + ax, c + bz * z]


def skew(v: torch.Tensor) -> torch.Tensor:
    """Cross-product matrix: ``(..., 3) -> (..., 3, 3)`` with ``skew(a) @ b == a x b``."""
    x, y, z = v.unbind(-1)
    o = torch.zeros_like(x)
    return torch.stack(
        (torch.stack((o, -z, y), -1), torch.stack((z, o, -x), -1), torch.stack((-y, x, o), -1)), -2
    )


def left_jacobian(phi: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Coefficients of the SO(3) left Jacobian ``J = I + a [phi]x + b [phi]x^2``.

    Args:
        phi: ``(..., 3)`` axis-angle, radians.
    Returns:
        ``a, b``: ``(...,)`` each; ``exp(phi + t v) = exp(t [J v]x) exp(phi) + O(t^2)``.
    """
    t2 = (phi * phi).sum(-1)
    t = t2.sqrt()
    small = t2 < 1e-6
    ts = torch.where(small, torch.ones_like(t), t)
    # Series below 1e-3 rad: the closed forms lose all digits to cancellation there.
    a = torch.where(small, 0.5 - t2 / 24 + t2 * t2 / 720, (1 - torch.cos(ts)) / (ts * ts))
    b = torch.where(small, 1 / 6 - t2 / 120 + t2 * t2 / 5040, (ts - torch.sin(ts)) / (ts * ts * ts))
    return a, b


def left_jacobian_matrix(phi: torch.Tensor) -> torch.Tensor:
    """The SO(3) left Jacobian of axis-angles ``phi`` (..., 3) radians -> (..., 3, 3).

    ``J = I + a [phi]x + b [phi]x^2`` (:func:`left_jacobian`), with ``[phi]x^2 = phi phi^T - |phi|^2 I``
    written out entry by entry: no 3 x 3 products for the (B, V) rotations of a mesh. The right
    Jacobian is ``left_jacobian_matrix(-phi)``.
    """
    a, b = left_jacobian(phi)
    jl = b[..., None, None] * (phi[..., :, None] * phi[..., None, :])
    jl.diagonal(dim1=-2, dim2=-1).add_((1 - b * (phi * phi).sum(-1))[..., None])
    ap = a[..., None] * phi
    for r, c, i, sign in ((0, 1, 2, -1), (0, 2, 1, 1), (1, 0, 2, 1), (1, 2, 0, -1), (2, 0, 1, -1), (2, 1, 0, 1)):
        jl[..., r, c] += sign * ap[..., i]
    return jl


def log_so3(R: torch.Tensor) -> torch.Tensor:
    """Rotation matrices (..., 3, 3) -> principal axis-angle (..., 3), angle in [0, pi]."""
    return roma.rotmat_to_rotvec(R)


def polar(T: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Polar decomposition T = R S with R a rotation and S symmetric.

    For det T > 0, S is positive definite. For det T <= 0 (a reflected local
    fit) R is still the closest rotation and S = R^T T has a negative
    eigenvalue; callers are expected to avoid such fits.

    Args:
        T: (..., 3, 3) matrices.
    Returns:
        R: (..., 3, 3) rotations; S: (..., 3, 3) symmetric.
    """
    R = roma.special_procrustes(T)
    S = R.transpose(-1, -2) @ T
    S = 0.5 * (S + S.transpose(-1, -2))
    return R, S


def make_consistent(r: torch.Tensor, parent: torch.Tensor, levels: list[torch.Tensor]) -> torch.Tensor:
    """Choose, per vertex, the 2 pi branch of its axis-angle closest to its BFS parent's.

    The principal log jumps from theta r_hat to (theta - 2 pi) r_hat as a region's
    rotation crosses pi; neighbouring DR vectors then differ by about 2 pi even
    though the rotations are close, which breaks interpolation and PCA. Walking
    a spanning tree and picking among r + 2 pi k r_hat (k in -1, 0, 1) the
    candidate nearest to the parent's choice removes those jumps. The rotation
    matrices are unchanged.

    Args:
        r: (B, V, 3) principal axis-angles.
        parent: (V,) int64 BFS-forest parent of each vertex (-1 for roots), from
            :func:`cariface.geometry.laplacian.bfs_order`.
        levels: list of (n_l,) int64 vertex ids per BFS depth (depth >= 1), parents first.
    Returns:
        (B, V, 3) axis-angles of the same rotations.
    """
    theta = r.norm(dim=-1, keepdim=True)
    axis = r / theta.clamp_min(1e-12)
    out = r.clone()
    ks = torch.tensor([-1.0, 0.0, 1.0], dtype=r.dtype, device=r.device)
    for ids in levels:
        par = parent[ids]
        cand = r[:, ids, None, :] + (2 * math.pi) * ks[None, None, :, None] * axis[:, ids, None, :]
        dist = (cand - out[:, par, None, :]).norm(dim=-1)
        best = dist.argmin(dim=-1)
        out[:, ids] = torch.gather(cand, 2, best[..., None, None].expand(-1, -1, 1, 3)).squeeze(2)
    return out


def bfs_levels(order: np.ndarray, parent: np.ndarray) -> list[np.ndarray]:
    """Group a BFS order into depth levels (depth >= 1), each (n_l,) int64."""
    depth = np.zeros(len(order), dtype=np.int64)
    for v in order:
        if parent[v] >= 0:
            depth[v] = depth[parent[v]] + 1
    return [np.nonzero(depth == d)[0] for d in range(1, depth.max() + 1)] if len(order) else []
