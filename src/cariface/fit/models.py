"""Shape models that fitting to 2D landmarks can drive: their landmark points and Jacobians.

Every model maps shape parameters ``theta`` (B, P) to 3D points at chosen
vertices, template frame and units, and gives the derivative of those points:

``LinearShapeModel`` (Table 3's 3DMM-like and FaceWarehouse-like rows)
    ``x = mean + sum_p theta_p basis_p``; ``basis`` in template units per unit
    coefficient, the built-in model's identity (40) or identity + expression
    (50) directions times their standard deviations, so ``theta`` counts
    standard deviations. Linear: the Jacobian is the basis itself.
``DRShapeModel`` (the paper's nonlinear space, Eq. 4)
    ``theta = [w_R (n), w_S (n)]`` over a reference set of n DRs,
    ``T_i = exp(sum w_R,l r_l,i) (I + sum w_S,l (S_l,i - I))``, mesh = the
    prefactored solve of T. Only a few vertices (landmarks and contour
    candidates) are ever needed, and the solve is linear in T, so the model
    keeps ``H = DeformationModel.vertex_operator(ids)`` ((m, V, 3), one solve
    at set-up) and evaluates ``x_k = sum_j T_j H_kj``; the Jacobian follows in
    closed form (``dT/dw_S,l = R D_l``, ``dT/dw_R,l = [J_left(phi) r_l]x T``).

``points(theta, ids)``: theta (B, P), ids (B, m) vertex ids -> (B, m, 3).
``jacobian(theta, ids)``: -> (B, m, 3, P).
``vertices(theta)``: -> (B, V, 3), the whole mesh (centred for the DR model).
"""

from __future__ import annotations

import numpy as np
import torch

from cariface.geometry.deformation import sym_to_matrix
from cariface.geometry.rotation import exp_so3, left_jacobian_matrix
from cariface.space.pca import DRPCA

__all__ = ["DRPCAShapeModel", "DRShapeModel", "LinearDRShapeModel", "LinearShapeModel", "face_model_linear",
           "fit_vertex_ids"]


def fit_vertex_ids(template) -> np.ndarray:
    """Sorted unique vertex ids a landmark fit can touch: the 68 landmarks and every contour candidate."""
    ids = [np.asarray(template.landmarks).ravel()]
    if template.contour_candidates is not None:
        ids.append(np.asarray(template.contour_candidates).ravel())
    return np.unique(np.concatenate(ids))


class LinearShapeModel:
    """``x = mean + theta @ basis``.

    Args:
        mean: (V, 3) mean vertices, template units.
        basis: (P, V, 3) directions, template units per unit of theta.
        name: label used in reports.
    """

    def __init__(self, mean, basis, name: str = "linear"):
        self.mean = torch.as_tensor(np.asarray(mean), dtype=torch.float64)
        self.basis = torch.as_tensor(np.asarray(basis), dtype=torch.float64)
        if self.mean.dim() != 2 or self.basis.dim() != 3 or self.basis.shape[1:] != self.mean.shape:
            raise ValueError(f"linear model needs mean (V,3) and basis (P,V,3), got {tuple(self.mean.shape)} "
                             f"and {tuple(self.basis.shape)}")
        self.name = name
        self._basis_t = self.basis.permute(1, 2, 0).contiguous()  # (V, 3, P)

    @property
    def num_params(self) -> int:
        return int(self.basis.shape[0])

    def points(self, theta: torch.Tensor, ids: torch.Tensor) -> torch.Tensor:
        return self.mean[ids] + torch.einsum("bmcp,bp->bmc", self._basis_t[ids], theta)

    def jacobian(self, theta: torch.Tensor, ids: torch.Tensor) -> torch.Tensor:
        return self._basis_t[ids]

    def vertices(self, theta: torch.Tensor) -> torch.Tensor:
        return self.mean + torch.einsum("bp,pvc->bvc", theta.double(), self.basis)


def face_model_linear(face_model, expression: bool) -> LinearShapeModel:
    """The built-in face model as a linear model: identity only (40), or identity + expression (50)."""
    basis = face_model.id_basis * face_model.id_std[:, None, None]
    name = "linear_id"
    if expression:
        basis = np.concatenate([basis, face_model.exp_basis * face_model.exp_std[:, None, None]])
        name = "linear_id_exp"
    return LinearShapeModel(face_model.template.vertices, basis, name)


class LinearDRShapeModel:
    """Meshes whose DR is affine in ``theta``, decoded through the mesh solve, at a few vertices.

    ``dr(theta) = dr0 + sum_p theta_p basis_p`` (per vertex: axis-angle ``phi`` and the
    symmetric stretch ``S``), ``T_j = exp(phi_j) S_j``, mesh = the prefactored solve of T.
    The solve is linear in T, so for the vertices a fit looks at the model keeps
    ``H = DeformationModel.vertex_operator(ids)`` ((m, V, 3), one solve at set-up) and
    evaluates ``x_k = sum_j T_j h_kj``. With ``g_pj = J_left(phi_j) rho_pj`` (``rho`` the
    axis-angle part of ``basis_p``, ``Sigma`` its stretch part),

        dx_k / dtheta_p = sum_j [g_pj]x (T_j h_kj) + sum_j R_j Sigma_pj h_kj,

    two matrix products per face over the 3V axis, ``(3m, 3V) x (3V, P_rot)`` and
    ``(m, 3V) x (3V, 3 P_str)``; basis directions with no rotation (or no stretch) part are
    left out of the corresponding product (Eq. 4's blocks).

    Args:
        dr0: (V, 9) DR at ``theta = 0``. basis: (P, V, 9) DR per unit of theta.
        dm: the template's ``DeformationModel``.
        ids: vertex ids the fit may ask for (default: :func:`fit_vertex_ids` of ``template``).
        template: the Template (for the default ``ids``).
        dtype: dtype of the Jacobian contractions (float32 halves their cost; residuals stay float64).
    """

    def __init__(self, dr0, basis, dm, ids=None, template=None, name: str = "dr", dtype=torch.float32):
        basis = torch.as_tensor(np.asarray(basis), dtype=torch.float64)
        dr0 = torch.as_tensor(np.asarray(dr0), dtype=torch.float64)
        V = dm.num_vertices
        if basis.dim() != 3 or basis.shape[1:] != (V, 9) or dr0.shape != (V, 9):
            raise ValueError(f"DR model needs dr0 ({V}, 9) and basis (P, {V}, 9), got {tuple(dr0.shape)} "
                             f"and {tuple(basis.shape)}")
        if ids is None:
            if template is None:
                raise ValueError("a DR shape model needs ids or the template")
            ids = fit_vertex_ids(template)
        self.dm, self.name, self.dtype = dm, name, dtype
        self.P = int(basis.shape[0])
        self.phi0 = dr0[:, :3].contiguous()  # (V, 3)
        self.s0 = sym_to_matrix(dr0[:, 3:]).contiguous()  # (V, 3, 3)
        rho = basis[..., :3]  # (P, V, 3)
        sig = sym_to_matrix(basis[..., 3:])  # (P, V, 3, 3)
        self._rho = rho.permute(1, 2, 0).reshape(V * 3, self.P).contiguous()  # [j, k] x p
        self._sig = sig.permute(1, 2, 3, 0).reshape(V * 9, self.P).contiguous()  # [j, e, c] x p
        # which directions have a rotation / a stretch part (Eq. 4: the first / second half)
        self._rot_cols = rho.flatten(1).abs().amax(1).gt(0).nonzero()[:, 0]
        self._str_cols = sig.flatten(1).abs().amax(1).gt(0).nonzero()[:, 0]
        self._rho_lo = rho[self._rot_cols].permute(1, 2, 0).to(dtype).contiguous()  # (V, 3, Pr)
        self._sig_c = sig[self._str_cols].permute(3, 1, 2, 0).to(dtype).contiguous()  # (3c, V, 3e, Ps)
        ids = np.asarray(ids, dtype=np.int64)
        self.row = torch.full((V,), -1, dtype=torch.long)
        self.row[torch.as_tensor(ids)] = torch.arange(len(ids))
        self.H = dm.vertex_operator(ids)  # (M, V, 3)
        self._H_flat = self.H.reshape(len(ids), V * 3)
        self._H_c = self.H.permute(2, 0, 1).to(dtype).contiguous()  # (3, M, V)
        self._cache: dict = {}

    @property
    def num_params(self) -> int:
        return self.P

    def _rows(self, ids: torch.Tensor) -> torch.Tensor:
        rows = self.row[ids]
        if bool((rows < 0).any()):
            raise ValueError("DR shape model asked for a vertex outside the ids it was built for")
        return rows

    def _gather(self, ids: torch.Tensor) -> torch.Tensor:
        """Low-precision H rows of ``ids`` (B, m), by component: (3, B, m, V); the last gather is kept."""
        hit = self._cache.get("lo")
        if hit is not None and hit[0].shape == ids.shape and torch.equal(hit[0], ids):
            return hit[1]
        h = self._H_c[:, self._rows(ids)]
        self._cache["lo"] = (ids.clone(), h)
        return h

    def transforms(self, theta: torch.Tensor):
        """phi (B,V,3), T (B,V,3,3), R (B,V,3,3) at theta (B, P); the last evaluation is kept
        (a fit asks for the same theta's points, contour update and Jacobian in turn)."""
        theta = theta.double()
        hit = self._cache.get("T")
        if hit is not None and hit[0].shape == theta.shape and torch.equal(hit[0], theta):
            return hit[1]
        B, V = theta.shape[0], self.dm.num_vertices
        phi = self.phi0 + (theta @ self._rho.T).reshape(B, V, 3)
        s = self.s0 + (theta @ self._sig.T).reshape(B, V, 3, 3)
        rot = exp_so3(phi)
        out = (phi, rot @ s, rot)
        self._cache["T"] = (theta.clone(), out)
        return out

    def points(self, theta: torch.Tensor, ids: torch.Tensor) -> torch.Tensor:
        """(B, m, 3) points at ``ids``: every fit vertex at once, ``H (M, 3V) x T^T (3V, 3)`` per face
        (cheaper than gathering the (B, m, 3V) rows of changing contour ids), kept per theta."""
        phi, T, rot = self.transforms(theta)
        hit = self._cache.get("X")
        if hit is None or hit[0] is not T:
            B, V = T.shape[:2]
            x_all = torch.matmul(self._H_flat, T.transpose(-1, -2).reshape(B, V * 3, 3))  # (B, M, 3)
            self._cache["X"] = hit = (T, x_all)
        return torch.gather(hit[1], 1, self._rows(ids)[..., None].expand(*ids.shape, 3))

    def jacobian(self, theta: torch.Tensor, ids: torch.Tensor) -> torch.Tensor:
        """(B, m, 3, P): ``[g]x (T h)`` as ``-[T h]x g`` and ``R Sigma h`` as ``h . (R Sigma)``, each one
        batched product over the 3V axis (class docstring); the per-vertex factors cost ``O(V P)``."""
        phi, T, rot = self.transforms(theta)
        B, V = T.shape[:2]
        lo = self.dtype
        h = self._gather(ids)  # (3, B, m, V): h[c, b, k, j] = H[ids[b, k], j, c]
        m = h.shape[2]
        out = torch.zeros(B, m, 3, self.P, dtype=lo)
        if self._rot_cols.numel():
            # (B, V, 3, Pr): g[b, j, :, p] = J_j rho_pj
            g = torch.matmul(left_jacobian_matrix(phi).to(lo), self._rho_lo)
            # a_kj = T_j h_kj by component (3, B, m, V); [g]x a = g x a, one (m, V) x (V, Pr) product per term
            Tl = T.to(lo)
            a = torch.stack([h[0] * Tl[:, None, :, x, 0] + h[1] * Tl[:, None, :, x, 1] + h[2] * Tl[:, None, :, x, 2]
                             for x in range(3)])
            gc = g.permute(2, 0, 1, 3).contiguous()  # (3, B, V, Pr)
            out[..., self._rot_cols] = torch.stack(
                [torch.bmm(a[z], gc[y]) - torch.bmm(a[y], gc[z]) for y, z in ((1, 2), (2, 0), (0, 1))], 2)
        if self._str_cols.numel():
            ps = self._str_cols.numel()
            rl = rot.to(lo)
            js = torch.zeros(B, m, 3 * ps, dtype=lo)
            for c in range(3):  # E_c[b, j, a, p] = (R_j Sigma_pj)[a, c]; sum_j h_kj[c] E_c
                e = torch.matmul(rl, self._sig_c[c]).reshape(B, V, 3 * ps)
                js.baddbmm_(h[c], e)
            out[..., self._str_cols] += js.reshape(B, m, 3, ps)  # DR PCA directions have both parts
        return out.double()

    def vertices(self, theta: torch.Tensor) -> torch.Tensor:
        _, T, _ = self.transforms(theta)
        return self.dm.solve(T)


class DRShapeModel(LinearDRShapeModel):
    """Eq. 4 combinations of a reference set: ``theta = [w_R (n), w_S (n)]``,
    ``T_i = exp(sum w_R,l r_l,i) (I + sum w_S,l (S_l,i - I))``, an affine DR with the
    ``2n`` directions ``(r_l, 0)`` and ``(0, S_l - I)``.

    Args:
        dr_basis: (n, V, 9) reference DRs (a ``ReferenceSet.dr``). Others: :class:`LinearDRShapeModel`.
    """

    def __init__(self, dr_basis, dm, ids=None, template=None, name: str = "dr", dtype=torch.float32):
        basis = torch.as_tensor(np.asarray(dr_basis), dtype=torch.float64)
        if basis.dim() != 3 or basis.shape[1:] != (dm.num_vertices, 9):
            raise ValueError(f"dr_basis must be (n, {dm.num_vertices}, 9), got {tuple(basis.shape)}")
        self.dr_basis = basis
        self.n = int(basis.shape[0])
        eye = torch.tensor([1.0, 0, 0, 1, 0, 1], dtype=torch.float64)
        rot = torch.cat([basis[..., :3], torch.zeros_like(basis[..., 3:])], -1)
        stretch = torch.cat([torch.zeros_like(basis[..., :3]), basis[..., 3:] - eye], -1)
        dr0 = torch.cat([torch.zeros(dm.num_vertices, 3, dtype=torch.float64), eye.expand(dm.num_vertices, 6)], -1)
        super().__init__(dr0, torch.cat([rot, stretch]), dm, ids=ids, template=template, name=name, dtype=dtype)


class DRPCAShapeModel(LinearDRShapeModel):
    """The DR PCA of a set of meshes: ``dr = mean + sum_p theta_p sqrt(var_p) c_p`` (``theta`` in
    standard deviations), decoded by the mesh solve.

    The paper's DR-PCA space (fitting model ``dr_pca``, over the built-in reference set): with
    ``k`` components instead of Eq. 4's ``2n`` weights the Jacobian products are ``2n / k`` times
    smaller, but rotation and stretch share one coefficient per direction, and on exaggerated
    targets it fits worse than Eq. 4 (docs/fitting.md). The PCA (:class:`cariface.space.pca.DRPCA`) is of the
    flat (V*9) DR vectors, unweighted.

    Args:
        drs: (N, V, 9) sample DRs (e.g. a ``ReferenceSet.dr``). k: components kept (at most N - 1).
        Others: :class:`LinearDRShapeModel`.
    """

    def __init__(self, drs, dm, k: int = 40, ids=None, template=None, name: str = "dr_pca", dtype=torch.float32):
        x = torch.as_tensor(np.asarray(drs), dtype=torch.float64)
        if x.dim() != 3 or x.shape[1:] != (dm.num_vertices, 9) or x.shape[0] < 2:
            raise ValueError(f"drs must be (N >= 2, {dm.num_vertices}, 9), got {tuple(x.shape)}")
        pca = DRPCA(min(int(k), len(x) - 1)).fit(x.numpy())
        k = pca.n_components
        self.explained_variance = torch.as_tensor(pca.explained_variance)
        std = self.explained_variance.sqrt()
        basis = torch.as_tensor(pca.components) * std[:, None]
        super().__init__(torch.as_tensor(pca.mean).reshape(dm.num_vertices, 9), basis.reshape(k, dm.num_vertices, 9),
                         dm, ids=ids, template=template, name=name, dtype=dtype)
