"""Fitting pose + shape to 2D landmarks: batched Levenberg-Marquardt with the silhouette update.

For targets ``y`` (B, 68, 2) pixels, a shape model (:mod:`cariface.fit.models`)
with parameters ``theta`` and a weak-perspective pose ``[log s, r (3), t (2)]``
(:mod:`cariface.geometry.camera`; the scale is fitted as its log so it stays
positive), the energy per face is

    E = sum_k |project(x_k(theta), pose) - y_k|^2 / d^2  +  lambda |theta|^2

with ``d`` the larger side of the target landmarks' box over 100 (landmark
residuals in percent of the face size, so ``lambda`` means the same for a 64 px
crop and a 3000 px painting). The regulariser is a zero-mean Gaussian prior
on the shape parameters: for the linear models ``theta`` counts standard
deviations of the built-in model; for the DR model it is the Eq. 4 weights of
reference meshes that are themselves +-3 standard deviations away, so a weight
of 1 is already an extreme face. ``lambda`` trades 1 % of face size of landmark
error against one unit of ``theta``; the defaults are in :data:`DEFAULT_REGULARISER`.

Each outer iteration first re-chooses the 17 contour landmark vertices among
their candidates (``cariface.model.silhouette``, label mode: the candidate
projecting closest to the target), then builds the Gauss-Newton system
``J^T J``, ``J^T r`` of every face in closed form (no autograd) and tries
Marquardt-damped steps until one lowers that face's energy. Faces stop on a
relative gain below ``rtol``; everything runs on torch in float64 (the DR
model's big Jacobian contractions in float32).
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
import torch

from cariface.geometry.camera import pose_rotation, project
from cariface.geometry.rotation import left_jacobian_matrix, skew
from cariface.model.silhouette import update_landmark_ids
from cariface.utils.levenberg_marquardt import marquardt_steps

__all__ = ["DEFAULT_REGULARISER", "LandmarkFit", "fit_landmarks", "initial_pose_2d"]

DEFAULT_REGULARISER = {"linear_id": 1e-2, "linear_id_exp": 1e-2, "dr": 1e-1, "dr_pca": 1e-2}
"""lambda per model name: one unit of theta costs as much as 0.1 % (linear) or 0.3 % (DR) of face size."""


@dataclass
class LandmarkFit:
    """Result of :func:`fit_landmarks` for B faces (float64 CPU tensors).

    Attributes:
        theta: (B, P) shape parameters. pose: (B, 6) ``[s, r, t]`` (camera.py layout).
        landmark_ids: (B, 68) vertex ids after the last silhouette update.
        landmarks: (B, 68, 2) fitted landmark projections, pixels.
        rmse_px: (B,) root mean squared landmark distance, pixels.
        energy: (B,) final energy. iterations: (B,) accepted steps. seconds: wall time of the batch.
    """

    theta: torch.Tensor
    pose: torch.Tensor
    landmark_ids: torch.Tensor
    landmarks: torch.Tensor
    rmse_px: torch.Tensor
    energy: torch.Tensor
    iterations: torch.Tensor
    seconds: float


def initial_pose_2d(points_3d: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Frontal pose that matches the scale and centre of ``target``'s box: (68,3), (B,68,2) -> (B,6)."""
    flat = torch.stack([points_3d[:, 0], -points_3d[:, 1]], -1)
    size = (flat.amax(0) - flat.amin(0)).clamp_min(1e-12)
    tsize = target.amax(1) - target.amin(1)
    s = (tsize / size).mean(-1)
    t = target.mean(1) - s[:, None] * flat.mean(0)
    return torch.cat([s[:, None], torch.zeros(len(s), 3, dtype=s.dtype), t], 1)


def _pose_from(theta_pose: torch.Tensor) -> torch.Tensor:
    return torch.cat([theta_pose[:, :1].exp(), theta_pose[:, 1:]], 1)


def _residual(model, theta, ids, target, norm, reg, weight):
    """(B, 136 + P) residual vector and the projections (B, 68, 2); ``weight`` (68,) per landmark."""
    pose = _pose_from(theta[:, :6])
    proj = project(model.points(theta[:, 6:], ids), pose)
    res = (proj - target) * (weight[:, None] / norm[:, None, None])
    return torch.cat([res.reshape(len(theta), -1), reg[:, None] * theta[:, 6:]], 1), proj


def _jacobian(model, theta, ids, norm, reg, weight):
    """(B, 136 + P, 6 + P) Jacobian of :func:`_residual`."""
    B = theta.shape[0]
    pose = _pose_from(theta[:, :6])
    x = model.points(theta[:, 6:], ids)  # (B, 68, 3)
    rot = pose_rotation(pose)
    rx = torch.einsum("bij,bkj->bki", rot, x)
    flip = torch.tensor([1.0, -1.0], dtype=x.dtype)
    s = pose[:, 0]
    jl = left_jacobian_matrix(pose[:, 1:4])
    d_logs = rx[..., :2] * flip * s[:, None, None]  # (B, 68, 2)
    d_rot = -torch.einsum("bkij,bjl->bkil", skew(rx), jl)[..., :2, :] * flip[:, None] * s[:, None, None, None]
    d_t = torch.eye(2, dtype=x.dtype).expand(B, 68, 2, 2)
    dshape = model.jacobian(theta[:, 6:], ids)  # (B, 68, 3, P)
    d_shape = torch.einsum("bij,bkjp->bkip", rot, dshape)[..., :2, :] * flip[:, None] * s[:, None, None, None]
    top = torch.cat([d_logs[..., None], d_rot, d_t, d_shape], -1) * weight[:, None, None]
    top = top.reshape(B, 136, -1) / norm[:, None, None]
    P = dshape.shape[-1]
    bottom = torch.cat([torch.zeros(B, P, 6, dtype=x.dtype), reg[:, None, None] * torch.eye(P, dtype=x.dtype).expand(B, P, P)], 2)
    return torch.cat([top, bottom], 1)


def _update_ids(model, theta, target, template_ids, candidates):
    B = theta.shape[0]
    flat = torch.unique(torch.cat([template_ids, candidates.reshape(-1)]))
    pts = model.points(theta[:, 6:], flat.expand(B, -1))
    verts = torch.zeros(B, int(flat.max()) + 1, 3, dtype=pts.dtype)
    verts[:, flat] = pts
    return update_landmark_ids(verts, _pose_from(theta[:, :6]), template_ids, candidates, target, "label")


def fit_landmarks(
    model,
    target,
    template,
    *,
    regulariser: float | None = None,
    silhouette: bool = True,
    max_iter: int = 20,
    rtol: float = 1e-6,
    damping: float = 1e-3,
    max_tries: int = 6,
    interior_iters: int = 3,
    theta0: torch.Tensor | None = None,
    pose0: torch.Tensor | None = None,
) -> LandmarkFit:
    """Fit pose and shape parameters to 68 landmarks per face, all faces at once.

    Args:
        model: a :mod:`cariface.fit.models` shape model on ``template``.
        target: (B, 68, 2) landmarks, pixels (x right, y down), any image size.
        template: the Template (landmark ids, contour candidates).
        regulariser: ``lambda`` of the module docstring (None: ``DEFAULT_REGULARISER[model.name]``, else 1e-2).
        silhouette: re-choose the contour landmark vertices every iteration.
        interior_iters: the first iterations fit the 51 inner landmarks only (pose and overall shape
            first; the jaw line, whose vertices the silhouette update re-chooses, joins after).
        max_iter: most outer (Jacobian) iterations. rtol: stop a face when a step gains less than
            ``rtol`` times its energy. damping: initial Marquardt factor. max_tries: damping raises per iteration.
        theta0, pose0: optional starting point (default: zero shape, frontal pose fitted to the box).
    Returns:
        LandmarkFit.
    """
    start = time.perf_counter()
    y = torch.as_tensor(np.asarray(target) if not isinstance(target, torch.Tensor) else target).double()
    if y.dim() == 2:
        y = y[None]
    if y.dim() != 3 or y.shape[1:] != (68, 2) or not torch.isfinite(y).all():
        raise ValueError(f"target landmarks must be finite (B, 68, 2) pixels, got {tuple(y.shape)}")
    B, P = y.shape[0], model.num_params
    lam_reg = DEFAULT_REGULARISER.get(model.name, 1e-2) if regulariser is None else float(regulariser)
    reg = torch.full((B,), float(np.sqrt(max(lam_reg, 0.0))), dtype=torch.float64)
    norm = (y.amax(1) - y.amin(1)).amax(-1).clamp_min(1e-9) / 100.0
    tids = torch.as_tensor(np.asarray(template.landmarks), dtype=torch.long)
    cand = template.contour_candidates
    cand = torch.as_tensor(np.asarray(cand), dtype=torch.long) if cand is not None and silhouette else None
    theta = torch.zeros(B, 6 + P, dtype=torch.float64)
    if theta0 is not None:
        theta[:, 6:] = torch.as_tensor(theta0, dtype=torch.float64)
    if pose0 is None:
        pts = model.points(theta[:1, 6:], tids[None])[0]
        pose0 = initial_pose_2d(pts, y)
    pose0 = torch.as_tensor(pose0, dtype=torch.float64)
    theta[:, 0], theta[:, 1:6] = pose0[:, 0].log(), pose0[:, 1:]
    lam = torch.full((B,), float(damping), dtype=torch.float64)
    active = torch.ones(B, dtype=torch.bool)
    iters = torch.zeros(B, dtype=torch.long)
    ids = tids.expand(B, 68).clone()
    energy = torch.full((B,), float("inf"), dtype=torch.float64)
    state = {"energy": energy, "lam": lam, "iters": iters, "active": active}
    inner = torch.ones(68, dtype=torch.float64)
    inner[:17] = 0.0
    full = torch.ones(68, dtype=torch.float64)
    for it in range(max_iter):
        weight = inner if it < interior_iters else full
        if it == interior_iters:
            active[:] = True  # the jaw line joins: every face has new residuals to lower
        idx = active.nonzero()[:, 0]
        if idx.numel() == 0:
            if it < interior_iters:
                continue
            break
        if cand is not None and it >= interior_iters:
            ids[idx] = _update_ids(model, theta[idx], y[idx], tids, cand)
        r, _ = _residual(model, theta[idx], ids[idx], y[idx], norm[idx], reg[idx], weight)
        e_now = (r * r).sum(1)
        energy[idx] = e_now  # the contour ids may have changed: the energy is re-measured with them
        J = _jacobian(model, theta[idx], ids[idx], norm[idx], reg[idx], weight)
        jtj = J.transpose(1, 2) @ J
        jtr = (J.transpose(1, 2) @ r[..., None])[..., 0]
        diag = torch.diagonal(jtj, dim1=1, dim2=2)
        diag = diag + 1e-9 * diag.mean(1, keepdim=True) + 1e-12

        def trial(mi, step, weight=weight):
            r_try, _ = _residual(model, theta[mi] + step, ids[mi], y[mi], norm[mi], reg[mi], weight)
            return (r_try * r_try).sum(1), None

        def accept(good, ok, step, _payload):
            theta[good] += step[ok]

        marquardt_steps(jtj, jtr, diag, idx, state, trial, accept, max_tries=max_tries, rtol=rtol, lam_floor=1e-9)
    r, proj = _residual(model, theta, ids, y, norm, reg, full)
    rmse = (proj - y).square().sum(-1).mean(-1).sqrt()
    return LandmarkFit(theta[:, 6:].clone(), _pose_from(theta[:, :6]), ids, proj, rmse, (r * r).sum(1), iters,
                       time.perf_counter() - start)
