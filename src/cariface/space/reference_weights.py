"""Eq. 5 of the paper: combination weights of a reference set fitted to target meshes.

For a target mesh ``p`` and the reference (template) mesh ``q`` the energy is

    E(w) = sum_i sum_{j in N(i)} c_ij || (p_i - p_j) - T_i(w) (q_i - q_j) ||^2,
    T_i(w) = exp(sum_l w_R,l [r_l,i]x) (I + sum_l w_S,l (S_l,i - I))        (Eq. 4)

with ``r_l,i`` / ``S_l,i`` the rotation (axis-angle) and symmetric parts of
reference mesh ``l``'s DR at vertex ``i``.

Why it is cheap: expanding the square, each vertex only sees three one-ring
statistics, ``C_i = sum_j c_ij e_ij e_ij^T`` (template only), ``B_i = sum_j
c_ij d_ij e_ij^T`` and ``a_i = sum_j c_ij |d_ij|^2`` (target), with ``e = q_i -
q_j`` and ``d = p_i - p_j``:

    E(w) = sum_i a_i - 2 <T_i, B_i> + <T_i C_i, T_i>.

The Gauss-Newton matrix ``J^T J`` and gradient ``J^T r`` then follow in closed
form per vertex (no per-edge Jacobian is ever formed):

* ``dT_i / dw_R,l = [g_l,i]x R_i S_i`` with ``g_l,i = J_left(phi_i) r_l,i``
  (``phi_i = sum_l w_R,l r_l,i``, ``J_left`` the SO(3) left Jacobian);
* ``dT_i / dw_S,l = R_i D_l,i`` with ``D = S - I``; the ``w_S`` block of
  ``J^T J`` is ``sum_i tr(D_l C D_m^T)``, independent of ``w``;
* with ``h = R^T g``, ``P = S C S``: ``(J^T J)_RR = sum_i h_l^T (tr(P) I - P) h_m``,
  ``(J^T J)_RS = sum_i h_l . ax(D_m C S)``, gradient ``h_l . ax(F S)`` and
  ``<D_m, F>`` with ``F = S C - R^T B``, where ``ax(M) = (M21 - M12, M02 - M20,
  M10 - M01)``.

Levenberg-Marquardt (damped Gauss-Newton, Marquardt's diagonal scaling) from
``w = 0`` runs batched over target meshes in float64.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from cariface.geometry.deformation import DeformationModel, combination_dr, sym_to_matrix
from cariface.geometry.laplacian import ring_gram
from cariface.geometry.rotation import exp_so3, left_jacobian_matrix
from cariface.utils.levenberg_marquardt import marquardt_steps

from .reference_set import ReferenceSet, load_vertices

__all__ = [
    "RingData",
    "CombinationBasis",
    "FitResult",
    "WeightFit",
    "edge_energy",
    "fit_combination",
    "fit_meshes",
    "target_statistics",
]


def _axial2(m: torch.Tensor) -> torch.Tensor:
    """``(M21 - M12, M02 - M20, M10 - M01)`` of ``(..., 3, 3)`` matrices: ``<[g]x, M> = g . _axial2(M)``."""
    return torch.stack(
        (m[..., 2, 1] - m[..., 1, 2], m[..., 0, 2] - m[..., 2, 0], m[..., 1, 0] - m[..., 0, 1]), -1
    )


@dataclass(frozen=True)
class RingData:
    """One-ring edges of the template with the weights of Eq. 5.

    Attributes:
        edge_index: ``(2, E)`` int64, directed edges ``i -> j`` (``j`` in ``N(i)``).
        edge_weight: ``(E,)`` float64 ``c_ij``.
        template_edges: ``(E, 3)`` float64 ``q_i - q_j``, template units.
        num_vertices: ``V``.
    """

    edge_index: torch.Tensor
    edge_weight: torch.Tensor
    template_edges: torch.Tensor
    num_vertices: int

    @classmethod
    def from_model(cls, dm) -> RingData:
        """The one-ring edges, (clamped cotangent) weights and template edges of a ``DeformationModel``."""
        edges = dm.edges
        ei = torch.stack((torch.as_tensor(edges.src), torch.as_tensor(edges.dst))).long()
        ew = torch.as_tensor(edges.weight)
        tv = torch.as_tensor(np.array(dm.template_vertices), dtype=torch.float64)
        te = tv[ei[0]] - tv[ei[1]]
        return cls(ei.cpu(), torch.as_tensor(ew).double().cpu(), torch.as_tensor(te).double().cpu(), int(dm.num_vertices))

    @classmethod
    def from_mesh(cls, vertices, faces, weights: str = "uniform") -> RingData:
        """Directed one-ring edges of a triangle mesh with uniform weights (tests, small meshes).

        Args:
            vertices: ``(V, 3)`` template vertices.
            faces: ``(F, 3)`` int triangles.
        """
        if weights != "uniform":
            raise ValueError(f"weights={weights!r}: only 'uniform' is built in; use from_model for cotangents")
        v = torch.as_tensor(np.asarray(vertices), dtype=torch.float64)
        f = torch.as_tensor(np.asarray(faces), dtype=torch.int64)
        e = torch.cat((f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]))
        e = torch.unique(torch.cat((e, e.flip(1))), dim=0).T.contiguous()
        return cls(e, torch.ones(e.shape[1], dtype=torch.float64), v[e[0]] - v[e[1]], int(v.shape[0]))


def target_statistics(
    ring: RingData, targets: torch.Tensor | None = None, *, target_edges: torch.Tensor | None = None
) -> tuple[torch.Tensor, torch.Tensor]:
    """Target one-ring statistics of Eq. 5.

    Args:
        targets: ``(B, V, 3)`` float64 target vertices, template units; or
        target_edges: ``(B, E, 3)`` the target edge vectors ``d_ij`` directly (edge order of ``ring``).
    Returns:
        ``a`` ``(B, V)`` = ``sum_j c_ij |d_ij|^2`` and ``Bm`` ``(B, V, 3, 3)`` = ``sum_j c_ij d_ij e_ij^T``.
    """
    i, j = ring.edge_index
    d = target_edges if targets is None else targets[:, i] - targets[:, j]  # (B, E, 3)
    c = ring.edge_weight
    bsz = d.shape[0]
    a = torch.zeros(bsz, ring.num_vertices, dtype=torch.float64, device=d.device)
    a.index_add_(1, i, c * (d * d).sum(-1))
    bm = torch.zeros(bsz, ring.num_vertices, 9, dtype=torch.float64, device=d.device)
    prod = c[:, None, None] * d[..., :, None] * ring.template_edges[:, None, :]
    bm.index_add_(1, i, prod.reshape(bsz, -1, 9))
    return a, bm.reshape(bsz, -1, 3, 3)


class CombinationBasis:
    """Reference DRs laid out for the normal equations of Eq. 5 (parameter axis last).

    Build once per reference set and template (``CombinationBasis(dr_basis, ring)``) and pass it
    to :func:`fit_combination` to fit many batches without redoing the set-up.

    Args:
        dr_basis: ``(n, V, 9)`` float64 reference DRs.
        ring: the template's :class:`RingData`; its one-ring Gram matrices ``C_i``
            (:func:`cariface.geometry.laplacian.ring_gram`, ``(V, 3, 3)``) are kept as ``gram``.
    """

    def __init__(self, dr_basis: torch.Tensor, ring: RingData) -> None:
        gram = ring_gram(ring.edge_index[0], ring.edge_weight, ring.template_edges, ring.num_vertices)
        n, nv, _ = dr_basis.shape
        self.n, self.nv = n, nv
        self.r = dr_basis[..., :3].permute(1, 2, 0).contiguous()  # (V, 3, n)
        eye = torch.eye(3, dtype=torch.float64, device=dr_basis.device)
        d = sym_to_matrix(dr_basis[..., 3:]) - eye  # (n, V, 3, 3)
        self.d = d.reshape(n, nv, 9).permute(1, 2, 0).contiguous()  # (V, 9, n)
        self.gram = gram
        dc = torch.einsum("lvac,vcb->vabl", d, gram).reshape(nv * 9, n)
        self.ss = dc.T @ self.d.reshape(nv * 9, n)  # constant w_S block of J^T J
        self.ss = 0.5 * (self.ss + self.ss.T)
        self._hessian0: torch.Tensor | None = None

    def hessian_at_zero(self) -> torch.Tensor:
        """``J^T J`` at ``w = 0`` (T = I): the same for every target; ``(2n, 2n)``, cached."""
        if self._hessian0 is None:
            z = torch.zeros(1, self.n, dtype=torch.float64, device=self.r.device)
            bm = torch.zeros(1, self.nv, 3, 3, dtype=torch.float64, device=self.r.device)
            self._hessian0 = _normal_equations(self, z, z, bm[..., 0, 0], bm)[0][0]
        return self._hessian0

    def transforms(self, w_r: torch.Tensor, w_s: torch.Tensor):
        """``phi`` (B,V,3), ``R`` (B,V,3,3), ``S`` (B,V,3,3) of Eq. 4 for weights (B,n)."""
        phi = (self.r.reshape(-1, self.n) @ w_r.T).T.reshape(-1, self.nv, 3)
        s = (self.d.reshape(-1, self.n) @ w_s.T).T.reshape(-1, self.nv, 3, 3)
        s = s + torch.eye(3, dtype=s.dtype, device=s.device)
        return phi, exp_so3(phi), s


def _levi_civita(dtype, device) -> torch.Tensor:
    eps = torch.zeros(3, 3, 3, dtype=dtype, device=device)
    for i, j, k in ((0, 1, 2), (1, 2, 0), (2, 0, 1)):
        eps[i, j, k], eps[i, k, j] = 1.0, -1.0
    return eps


def _energy(rot, s, gram, a, bm) -> torch.Tensor:
    t = rot @ s
    return a.sum(-1) - 2 * (t * bm).sum((-1, -2, -3)) + ((t @ gram) * t).sum((-1, -2, -3))


def edge_energy(
    w_r: torch.Tensor, w_s: torch.Tensor, dr_basis: torch.Tensor, ring: RingData, targets: torch.Tensor
) -> torch.Tensor:
    """Eq. 5 energy summed edge by edge (reference implementation, differentiable).

    Args:
        w_r, w_s: ``(B, n)`` weights. dr_basis: ``(n, V, 9)``. targets: ``(B, V, 3)``.
    Returns:
        ``(B,)`` energy, template units squared times the edge weights.
    """
    phi = torch.einsum("bl,lvk->bvk", w_r, dr_basis[..., :3])
    eye = torch.eye(3, dtype=dr_basis.dtype, device=dr_basis.device)
    s = eye + torch.einsum("bl,lvij->bvij", w_s, sym_to_matrix(dr_basis[..., 3:]) - eye)
    t = exp_so3(phi) @ s
    i, j = ring.edge_index
    res = (targets[:, i] - targets[:, j]) - (t[:, i] @ ring.template_edges[:, :, None])[..., 0]
    return (ring.edge_weight * (res * res).sum(-1)).sum(-1)


def _normal_equations(basis: CombinationBasis, w_r, w_s, a, bm, hessian: bool = True, transforms=None):
    """``J^T J`` (B, 2n, 2n) or None, ``J^T r`` (B, 2n) and the energy (B,) at ``(w_r, w_s)``.

    ``transforms``: ``basis.transforms(w_r, w_s)`` when already at hand.
    """
    bsz, n, nv = w_r.shape[0], basis.n, basis.nv
    phi, rot, s = basis.transforms(w_r, w_s) if transforms is None else transforms
    eye = torch.eye(3, dtype=phi.dtype, device=phi.device)
    # Right Jacobian R^T J_left(phi) = J_left(-phi): dT/dw_R,l = R [J_r r_l]x S.
    jr = left_jacobian_matrix(-phi)
    sc = s @ basis.gram
    f = sc - rot.transpose(-1, -2) @ bm
    g_s = f.reshape(bsz, 1, nv * 9) @ basis.d.reshape(nv * 9, n)
    u = (jr.transpose(-1, -2) @ _axial2(f @ s)[..., None])[..., 0]
    g_r = u.reshape(bsz, 1, nv * 3) @ basis.r.reshape(nv * 3, n)
    jtr = torch.cat((g_r[:, 0], g_s[:, 0]), 1)
    energy = _energy(rot, s, basis.gram, a, bm)
    if not hessian:
        return None, jtr, energy
    r_b, d_b = basis.r, basis.d
    p = sc @ s
    nmat = torch.diagonal(p, dim1=-2, dim2=-1).sum(-1)[..., None, None] * eye - p
    m = jr.transpose(-1, -2) @ nmat @ jr
    # ax(D_m C S) for every m: a fixed linear map of D_m's 9 entries (a, c), built from S C.
    y = -torch.einsum("kab,xvbc->xvkac", _levi_civita(p.dtype, p.device), sc).reshape(bsz, nv, 3, 9)
    wmat = jr.transpose(-1, -2) @ y
    rt = r_b.reshape(nv * 3, n).T
    top = []
    for b in range(bsz):
        # Per mesh, the per-vertex products come out of bmm already laid out (3V, n) for the
        # big GEMM; batching meshes here costs more in permuting copies than it saves.
        rr = rt @ torch.bmm(m[b], r_b).reshape(nv * 3, n)
        rs = rt @ torch.bmm(wmat[b], d_b).reshape(nv * 3, n)
        top.append(torch.cat((rr, rs), 1))
    top = torch.stack(top)  # (B, n, 2n): [RR | RS]
    rs = top[..., n:]
    jtj = torch.cat((top, torch.cat((rs.transpose(1, 2), basis.ss.expand(bsz, -1, -1)), 2)), 1)
    jtj = 0.5 * (jtj + jtj.transpose(1, 2))
    return jtj, jtr, energy


@dataclass
class WeightFit:
    """Eq. 5 weights for a batch of meshes (raw LM output, before any vertex check).

    Attributes:
        w_R, w_S: ``(B, n)`` float64 rotation and stretch weights.
        energy: ``(B,)`` final Eq. 5 energy. initial_energy: ``(B,)`` at ``w = 0``.
        iterations: ``(B,)`` int, accepted LM steps.
    """

    w_R: torch.Tensor
    w_S: torch.Tensor
    energy: torch.Tensor
    initial_energy: torch.Tensor
    iterations: torch.Tensor


def fit_combination(
    dr_basis: torch.Tensor,
    ring: RingData,
    targets: torch.Tensor | None,
    *,
    target_edges: torch.Tensor | None = None,
    max_iter: int = 10,
    rtol: float = 1e-3,
    damping: float = 1e-4,
    max_tries: int = 8,
    hessian_every: int = 1,
    basis: CombinationBasis | None = None,
) -> WeightFit:
    """Levenberg-Marquardt on Eq. 5 for a batch of targets, from ``w = 0``.

    Args:
        dr_basis: ``(n, V, 9)`` float64 DRs of the reference meshes.
        ring: template one-ring data (``RingData``), ``V`` vertices.
        targets: ``(B, V, 3)`` float64 target vertices, template units (any translation); or None and
        target_edges: ``(B, E, 3)`` target edge vectors ``d_ij`` in ``ring``'s edge order.
        max_iter: most outer (Jacobian) iterations per mesh.
        rtol: stop a mesh once a step lowers its energy by less than ``rtol`` times the energy.
        damping: initial Marquardt factor (relative to ``diag(J^T J)``).
        max_tries: damping increases tried per outer iteration before a mesh is declared converged.
        hessian_every: rebuild ``J^T J`` every this many iterations (1: exact Gauss-Newton
            matrix each step; the gradient is always exact, and the first matrix, at ``w = 0``,
            is shared by all targets).
        basis: a prepared :class:`CombinationBasis` for ``dr_basis`` (saves its set-up cost).
    Returns:
        ``WeightFit``; a target outside the span simply ends with a positive energy.
    """
    if dr_basis.ndim != 3 or dr_basis.shape[-1] != 9 or dr_basis.shape[1] != ring.num_vertices:
        raise ValueError(f"dr_basis must be (n, {ring.num_vertices}, 9), got {tuple(dr_basis.shape)}")
    if targets is not None:
        if targets.ndim != 3 or targets.shape[1:] != (ring.num_vertices, 3):
            raise ValueError(f"targets must be (B, {ring.num_vertices}, 3), got {tuple(targets.shape)}")
        data = targets = targets.double()
    else:
        ne = ring.edge_index.shape[1]
        if target_edges is None or target_edges.ndim != 3 or target_edges.shape[1:] != (ne, 3):
            got = None if target_edges is None else tuple(target_edges.shape)
            raise ValueError(f"give targets (B, V, 3) or target_edges (B, {ne}, 3); got target_edges {got}")
        data = target_edges = target_edges.double()
    if not torch.isfinite(data).all():
        raise ValueError("targets contain NaN or inf")
    basis = CombinationBasis(dr_basis.double(), ring) if basis is None else basis
    gram = basis.gram
    a, bm = target_statistics(ring, targets, target_edges=target_edges)
    bsz, n = data.shape[0], basis.n
    w = torch.zeros(bsz, 2 * n, dtype=torch.float64)
    lam = torch.full((bsz,), float(damping), dtype=torch.float64)
    active = torch.ones(bsz, dtype=torch.bool)
    iters = torch.zeros(bsz, dtype=torch.int64)
    energy = e0 = None
    jtj_all = basis.hessian_at_zero().expand(bsz, -1, -1).clone()
    # Eq. 4 pieces at the current weights, kept from the accepted trial (w = 0: identity).
    eye3 = torch.eye(3, dtype=torch.float64)
    cur_phi = torch.zeros(bsz, basis.nv, 3, dtype=torch.float64)
    cur_rot = eye3.expand(bsz, basis.nv, 3, 3).clone()
    cur_s = cur_rot.clone()
    for it in range(max_iter):
        idx = active.nonzero()[:, 0]
        if idx.numel() == 0:
            break
        fresh = it > 0 and it % max(1, int(hessian_every)) == 0
        jtj, jtr, en = _normal_equations(basis, w[idx, :n], w[idx, n:], a[idx], bm[idx], hessian=fresh,
                                         transforms=(cur_phi[idx], cur_rot[idx], cur_s[idx]))
        if fresh:
            jtj_all[idx] = jtj
        jtj = jtj_all[idx]
        if energy is None:
            energy, e0 = en.clone(), en.clone()
        scale = torch.diagonal(jtj, dim1=1, dim2=2)
        # Floor on the scaling: a reference mesh with r = 0 (or S = I) has a zero diagonal entry.
        scale = scale + 1e-12 * scale.mean(1, keepdim=True) + 1e-300

        def trial(mi, step):
            w_try = w[mi] + step
            phi, rot, s = basis.transforms(w_try[:, :n], w_try[:, n:])
            return _energy(rot, s, gram, a[mi], bm[mi]), (phi, rot, s)

        def accept(good, ok, step, payload):
            phi, rot, s = payload
            w[good] += step[ok]
            cur_phi[good], cur_rot[good], cur_s[good] = phi[ok], rot[ok], s[ok]

        state = {"energy": energy, "lam": lam, "iters": iters, "active": active}
        marquardt_steps(jtj, jtr, scale, idx, state, trial, accept, max_tries=max_tries, rtol=rtol, lam_floor=1e-12)
    if energy is None:
        _, rot, s = basis.transforms(w[:, :n], w[:, n:])
        energy = e0 = _energy(rot, s, gram, a, bm)
    return WeightFit(w[:, :n].clone(), w[:, n:].clone(), energy, e0, iters)


@dataclass
class FitResult:
    """Eq. 5 fit of target meshes with the vertex check of the fitted combination.

    Attributes:
        w_R, w_S: ``(B, n)`` float64 weights.
        dr: ``(B, V, 9)`` float64 DR of the fitted combination (the mesh's representation).
        vertices: ``(B, V, 3)`` float64 ``dm.decode(dr)``, centred, template units.
        energy, initial_energy: ``(B,)`` Eq. 5 energy after the fit and at ``w = 0``.
        rmse: ``(B,)`` vertex RMSE of ``vertices`` against the centred target, template units.
        rel_rmse: ``(B,)`` ``rmse`` divided by the target's bounding-box diagonal.
        iterations: ``(B,)`` int accepted LM steps.
    """

    w_R: torch.Tensor
    w_S: torch.Tensor
    dr: torch.Tensor
    vertices: torch.Tensor
    energy: torch.Tensor
    initial_energy: torch.Tensor
    rmse: torch.Tensor
    rel_rmse: torch.Tensor
    iterations: torch.Tensor


def fit_meshes(
    targets,
    reference,
    dm=None,
    *,
    batch_size: int = 4,
    max_iter: int = 10,
    rtol: float = 1e-3,
    hessian_every: int = 1,
    basis: CombinationBasis | None = None,
) -> FitResult:
    """Fit Eq. 5 weights to target meshes and report how well the combination reproduces them.

    Args:
        targets: ``(B, V, 3)`` array or tensor of target vertices (template units, any
            translation), or a sequence accepted by ``reference_set.load_vertices``.
        reference: a ``ReferenceSet`` or its ``(n, V, 9)`` DR array / tensor.
        dm: the template's ``DeformationModel`` (built from ``reference.template`` when None;
            required when ``reference`` is a bare array).
        batch_size: meshes solved together (memory is about ``batch_size * V * n * 100`` bytes).
        max_iter, rtol, hessian_every: see :func:`fit_combination`.
        basis: a prepared :class:`CombinationBasis` of this reference set (built when None).
    Returns:
        FitResult (all float64 CPU tensors).
    """
    if isinstance(reference, ReferenceSet):
        basis_dr = reference.dr_tensor()
        if dm is None:
            dm = DeformationModel(reference.template)
    else:
        basis_dr = torch.as_tensor(np.asarray(reference) if not isinstance(reference, torch.Tensor) else reference)
        basis_dr = basis_dr.double().cpu()
        if dm is None:
            raise ValueError("fit_meshes: pass dm (the template's DeformationModel) with a bare DR basis")
    nv = int(dm.num_vertices)
    if isinstance(targets, torch.Tensor):
        tg = targets.detach().double().cpu()
    elif isinstance(targets, np.ndarray) and targets.ndim in (2, 3):
        tg = torch.as_tensor(targets, dtype=torch.float64)
    else:
        tg = torch.as_tensor(np.stack([load_vertices(t, nv, f"targets[{k}]") for k, t in enumerate(targets)]))
    if tg.ndim == 2:
        tg = tg[None]
    if tg.ndim != 3 or tg.shape[1:] != (nv, 3):
        raise ValueError(f"targets must have shape (B, {nv}, 3), got {tuple(tg.shape)}")
    ring = RingData.from_model(dm)
    prepared = CombinationBasis(basis_dr, ring) if basis is None else basis
    parts = []
    for k in range(0, tg.shape[0], max(1, int(batch_size))):
        chunk = tg[k : k + batch_size]
        wf = fit_combination(basis_dr, ring, chunk, max_iter=max_iter, rtol=rtol, hessian_every=hessian_every,
                             basis=prepared)
        dr = combination_dr(basis_dr, wf.w_R, wf.w_S)
        verts = dm.decode(dr)
        ref = chunk - chunk.mean(1, keepdim=True)
        verts = verts - verts.mean(1, keepdim=True)
        rmse = ((verts - ref) ** 2).sum(-1).mean(-1).sqrt()
        diag = (ref.amax(1) - ref.amin(1)).norm(dim=-1)
        parts.append((wf.w_R, wf.w_S, dr, verts, wf.energy.clamp_min(0), wf.initial_energy, rmse, rmse / diag, wf.iterations))
    cols = [torch.cat(c) for c in zip(*parts)]
    return FitResult(*cols)
