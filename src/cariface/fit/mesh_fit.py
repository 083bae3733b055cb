"""The mesh consistency step: the network's mesh fitted to the landmarks it writes.

A prediction has two answers for where the 68 landmarks are: the points it writes (the
2D landmark head's, or flip-averaged projections) and the projections of the decoded
mesh's landmark vertices under the predicted pose. They disagree, and the mesh is the
worse of the two. This step moves the mesh and its pose until its projections land on
the written landmarks, starting from the network's own DR and pose and staying in the
space the decoder spans:

    dr(theta) = dr_net + sum_p theta_p d_p,   d_p = sigma_p u_p

with ``u_p`` / ``sigma_p`` the leading left singular vectors / values of the decoder's
last (PCA) layer. A unit of ``theta_p`` moves the DR as far as a unit change of the
decoder's PCA activations along that direction, which for a PCA-initialised decoder is
one standard deviation of the training DRs. The energy per face is

    E = sum_k |project(x_k(theta), pose) - y_k|^2 / d^2 + lambda |theta|^2

(``d`` = the target landmarks' box side / 100, as in :mod:`cariface.fit.solver`).

Why it is cheap enough for every prediction: the mesh solve is linear in the per-vertex
transforms T, so a landmark vertex is ``x_k = sum_j H_kj T_j`` with ``H`` the rows of the
solve for the few vertices a landmark can sit on (``DeformationModel.vertex_operator``,
once per network). The shape Jacobian ``dx / dtheta`` at the network's DR is one matrix
product per face, ``(3 * 68, 3V) x (3V, 3P)``, and is kept for every iteration (a chord
Gauss-Newton: the moves are small and regularised); each Levenberg-Marquardt iteration
re-evaluates the exact residuals, the pose Jacobian and the 17 contour landmarks
(the paper's silhouette update: each goes to the candidate vertex projecting closest
to its target; with the template Jacobian a re-assigned one takes its new vertex's row, with
the per-face one it keeps its first vertex's). A first
iteration fits the pose to the 51 inner landmarks alone, so the contour is assigned
under a sensible pose. The mesh written is one full solve of the fitted DR, and the
landmarks written are its projections: the two files agree by construction.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
import torch

from cariface.fit.solver import _jacobian, _pose_from, _residual
from cariface.geometry.camera import project
from cariface.geometry.deformation import sym_to_matrix
from cariface.geometry.landmarks import NUM_CONTOUR, NUM_LANDMARKS
from cariface.geometry.rotation import exp_so3, left_jacobian_matrix
from cariface.model.input_spec import JACOBIANS, MESH_FIT_DEFAULTS
from cariface.model.silhouette import update_landmark_ids
from cariface.utils.levenberg_marquardt import marquardt_steps

__all__ = ["JACOBIANS", "MESH_FIT_DEFAULTS", "MeshFit", "MeshFitResult", "decoder_directions"]


@dataclass
class MeshFitResult:
    """The fitted meshes of B faces (float32 tensors on the input's device).

    Attributes:
        vertices: (B, V, 3) template units, centred (one full solve of the fitted DR).
        pose: (B, 6) ``[s, r, t]`` (cariface.geometry.camera layout), crop pixels.
        landmark_ids: (B, 68) the vertex of each landmark (contour ids re-assigned to the target).
        landmarks: (B, 68, 2) projections of those vertices under ``pose``, crop pixels.
        theta: (B, P) the shape move from the network's DR, in decoder units.
        rmse_px: (B,) root mean squared distance between ``landmarks`` and the target, crop pixels.
        seconds: wall time of the batch.
    """

    vertices: torch.Tensor
    pose: torch.Tensor
    landmark_ids: torch.Tensor
    landmarks: torch.Tensor
    theta: torch.Tensor
    rmse_px: torch.Tensor
    seconds: float


def decoder_directions(weight: torch.Tensor, num: int) -> torch.Tensor:
    """The ``num`` leading directions of a decoder's last layer as DR moves.

    Args:
        weight: (9V, H) the PCA layer's weight (``ShapeDecoder.last.weight``).
        num: how many directions (at most H).
    Returns:
        (num, V, 9) float64: ``sigma_p u_p`` reshaped, largest singular value first.
    """
    w = torch.as_tensor(weight).detach().to("cpu", torch.float64)
    if w.dim() != 2 or w.shape[0] % 9:
        raise ValueError(f"decoder weight must be (9V, H), got {tuple(w.shape)}")
    num = int(num)
    if not 1 <= num <= w.shape[1]:
        raise ValueError(f"directions must be in [1, {w.shape[1]}], got {num}")
    # eigen-decomposition of the small (H, H) Gram instead of an SVD of the tall matrix
    # (the Gram in float32: a 9V x H x H product, the costly part, once per network)
    gram = (w.T.to(torch.float32) @ w.to(torch.float32)).to(torch.float64)
    evals, evecs = torch.linalg.eigh(gram)
    order = torch.argsort(evals, descending=True)[:num]
    # w v_p = sigma_p u_p: the direction already carries its singular value
    return (w @ evecs[:, order]).T.reshape(num, -1, 9).contiguous()


class _Faces:
    """Points and chord Jacobians of some faces, in the interface :mod:`cariface.fit.solver` reads.

    ``points(theta (b, P), ids (b, m))`` -> (b, m, 3) template-frame vertices of the DR
    ``dr_face + theta . directions``; ``jacobian(theta, ids)`` -> (b, m, 3, P) the chord
    Jacobian (the one at ``theta = 0``, rows of the ids it was built for). ``view(idx)`` is the
    same for some of the faces (the LM search evaluates subsets); every view shares one cache of
    each face's last points, so a pose-only trial or a repeated evaluation costs nothing.
    """

    def __init__(self, fit: MeshFit, phi0, s0, jac, rows: torch.Tensor | None = None, cache: dict | None = None):
        self.fit, self.phi0, self.s0, self.jac = fit, phi0, s0, jac
        self.rows = torch.arange(phi0.shape[0]) if rows is None else rows  # these faces' rows of the batch
        if cache is None:
            B = phi0.shape[0]
            cache = {"theta": torch.full((B, fit.P), float("nan"), dtype=torch.float64),
                     "x": torch.zeros(B, len(fit.ids), 3, dtype=torch.float64)}
        self.cache = cache

    def view(self, idx: torch.Tensor) -> _Faces:
        jac = None if self.jac is None else self.jac[idx]
        return _Faces(self.fit, self.phi0[idx], self.s0[idx], jac, self.rows[idx], self.cache)

    def transforms(self, theta: torch.Tensor) -> torch.Tensor:
        """(b, V, 3, 3) float32 T = exp(phi) S at ``theta`` (b, P)."""
        f = self.fit
        b, V = theta.shape[0], self.phi0.shape[1]
        th = theta.to(torch.float32)
        phi = self.phi0 + (th @ f.rho.T).reshape(b, V, 3)
        s = self.s0 + (th @ f.sig.T).reshape(b, V, 3, 3)
        return exp_so3(phi) @ s

    def points(self, theta: torch.Tensor, ids: torch.Tensor) -> torch.Tensor:
        return torch.gather(self.all_points(theta), 1, self.fit.rows[ids][..., None].expand(*ids.shape, 3))

    def all_points(self, theta: torch.Tensor) -> torch.Tensor:
        """(b, M, 3) float64, every vertex a landmark can sit on (``MeshFit.ids``), cached per face.

        One product ``H (M, 3V) x T (3V, 3b)`` for the faces whose theta changed: reading H is
        what a residual costs, so it is read once, in float32 (1e-7 relative is far below a pixel).
        """
        c = self.cache
        stale = ~(c["theta"][self.rows] == theta).all(1)
        if bool(stale.any()):
            todo = stale.nonzero()[:, 0]
            sub = self if bool(stale.all()) else _Faces(self.fit, self.phi0[todo], self.s0[todo], None,
                                                       self.rows[todo], c)
            T = sub.transforms(theta[todo])
            b, V = T.shape[:2]
            cols = T.transpose(-1, -2).reshape(b, V * 3, 3).permute(1, 0, 2).reshape(V * 3, b * 3)
            x = (self.fit.H_lo @ cols).reshape(-1, b, 3).transpose(0, 1).double()
            c["x"][self.rows[todo]] = x
            c["theta"][self.rows[todo]] = theta[todo]
        return c["x"][self.rows]

    def jacobian(self, theta: torch.Tensor, ids: torch.Tensor) -> torch.Tensor:
        return self.jac


class MeshFit:
    """Fit a network's meshes and poses to target landmarks (see the module docstring).

    Args:
        deformation: the network's :class:`~cariface.geometry.deformation.DeformationModel`.
        template: its Template (landmark ids, contour candidates).
        decoder_weight: (9V, H) the decoder's last layer weight.
        directions: P, how many decoder directions the shape may move along.
        regulariser: ``lambda``: a shape move of one decoder unit costs as much as ``sqrt(lambda)`` %
            of the face size of landmark error.
        iterations: Levenberg-Marquardt iterations with the shape (after one pose-only iteration).
        silhouette: re-assign the contour landmarks to the candidates closest to their targets.
        jacobian: "template" or "start" (:data:`MESH_FIT_DEFAULTS`).
    """

    def __init__(self, deformation, template, decoder_weight: torch.Tensor, directions: int = 40,
                 regulariser: float = 1000.0, iterations: int = 5, silhouette: bool = True,
                 jacobian: str = "template"):
        if not float(regulariser) >= 0 or int(iterations) < 1:
            raise ValueError(f"mesh fit needs regulariser >= 0 and iterations >= 1, got {regulariser}, {iterations}")
        if jacobian not in JACOBIANS:
            raise ValueError(f"mesh fit jacobian must be one of {JACOBIANS}, got {jacobian!r}")
        self.jacobian = jacobian
        self.dm, self.template = deformation, template
        basis = decoder_directions(decoder_weight, directions)  # (P, V, 9)
        V = deformation.num_vertices
        if basis.shape[1] != V:
            raise ValueError(f"decoder weight is for {basis.shape[1]} vertices, the mesh has {V}")
        self.P = int(basis.shape[0])
        # float32 from here on: the fit is a few pixels' correction, float32 is exact enough
        self.rho = basis[..., :3].permute(1, 2, 0).reshape(V * 3, self.P).to(torch.float32).contiguous()  # (3V, P)
        sig = sym_to_matrix(basis[..., 3:])  # (P, V, 3, 3)
        self.sig = sig.permute(1, 2, 3, 0).reshape(V * 9, self.P).to(torch.float32).contiguous()  # (9V, P)
        self._rho_v = basis[..., :3].permute(1, 2, 0).to(torch.float32).contiguous()  # (V, 3, P)
        self._sig_v = sig.permute(1, 2, 3, 0).to(torch.float32).contiguous()  # (V, 3, 3, P)
        self.regulariser = float(regulariser)
        self.iterations = int(iterations)
        self.tids = torch.as_tensor(np.asarray(template.landmarks), dtype=torch.long)
        cand = template.contour_candidates
        self.cand = torch.as_tensor(np.asarray(cand), dtype=torch.long) if cand is not None and silhouette else None
        ids = [self.tids] + ([self.cand.reshape(-1)] if self.cand is not None else [])
        self.ids = torch.unique(torch.cat(ids))
        self.rows = torch.full((V,), -1, dtype=torch.long)
        self.rows[self.ids] = torch.arange(len(self.ids))
        self.H_lo = deformation.vertex_operator(self.ids).reshape(len(self.ids), V * 3).to(torch.float32)
        self._J0 = None
        if jacobian == "template":  # every fit vertex's Jacobian at the identity DR, for all faces
            ident = torch.zeros(1, V, 9, dtype=torch.float64)
            ident[..., [3, 6, 8]] = 1.0
            self._J0 = self._shape_jacobian(ident[..., :3], sym_to_matrix(ident[..., 3:]), self.ids[None])[0]

    @classmethod
    def from_network(cls, network, **settings) -> MeshFit:
        """The step for a network with ``deformation``, ``template`` and a DR decoder (``decoder.last``)."""
        last = getattr(getattr(network, "decoder", None), "last", None)
        if not isinstance(last, torch.nn.Linear):
            raise ValueError(f"the mesh fit needs a DR decoder with a linear last layer; "
                             f"{type(network).__name__} has none")
        unknown = set(settings) - set(MESH_FIT_DEFAULTS)
        if unknown:
            raise ValueError(f"unknown mesh fit settings {sorted(unknown)}; known: {sorted(MESH_FIT_DEFAULTS)}")
        settings = {**MESH_FIT_DEFAULTS, **settings}
        # a small decoder (a test's) has fewer directions than the default asks for
        settings["directions"] = min(int(settings["directions"]), last.weight.shape[1])
        return cls(network.deformation, network.template, last.weight, **settings)

    def _shape_jacobian(self, phi0: torch.Tensor, s0: torch.Tensor, ids: torch.Tensor) -> torch.Tensor:
        """(b, m, 3, P) ``dx_k / dtheta`` at theta = 0 for the vertices ``ids`` (b, m).

        ``dT_j = [J_l(phi_j) rho_pj]x T_j + R_j Sigma_pj`` per direction, then one product with
        the rows of H per face (float32: the step is a chord anyway).
        """
        b, V = phi0.shape[:2]
        lo = torch.float32
        rot = exp_so3(phi0)
        T = (rot @ s0).to(lo)  # (b, V, 3, 3)
        g = left_jacobian_matrix(phi0).to(lo) @ self._rho_v  # (b, V, 3, P)
        # [g]x T: the cross product of g with each column c of T -> (b, V, a, c, P)
        gi = [g[:, :, i, None, :] for i in range(3)]  # (b, V, 1, P)
        ti = [T[:, :, i, :, None] for i in range(3)]  # (b, V, 3c, 1)
        cross = torch.stack([gi[1] * ti[2] - gi[2] * ti[1], gi[2] * ti[0] - gi[0] * ti[2],
                             gi[0] * ti[1] - gi[1] * ti[0]], 2)
        dT = cross + torch.einsum("bvae,vecp->bvacp", rot.to(lo), self._sig_v)
        # x_k[a] = sum_{j,c} H[k, 3j + c] T_j[a, c]
        d = dT.permute(0, 1, 3, 2, 4).reshape(b, V * 3, 3 * self.P)  # rows (j, c), columns (a, p)
        h = self.H_lo[self.rows[ids]]  # (b, m, 3V)
        return torch.bmm(h, d).reshape(b, ids.shape[1], 3, self.P).double()

    def _contour_ids(self, faces: _Faces, theta: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
        b = theta.shape[0]
        pts = faces.all_points(theta[:, 6:])
        verts = torch.zeros(b, int(self.ids.max()) + 1, 3, dtype=pts.dtype)
        verts[:, self.ids] = pts
        return update_landmark_ids(verts, _pose_from(theta[:, :6]), self.tids, self.cand, target, "label")

    @torch.no_grad()
    def __call__(self, dr: torch.Tensor, pose: torch.Tensor, target: torch.Tensor) -> MeshFitResult:
        """Fit B faces.

        Args:
            dr: (B, V, 9) the network's DR (the start of the shape).
            pose: (B, 6) the network's pose (the start of the pose).
            target: (B, 68, 2) landmarks to fit, crop pixels.
        Returns:
            :class:`MeshFitResult` on ``dr``'s device, float32.
        """
        start = time.perf_counter()
        B = dr.shape[0]
        if dr.dim() != 3 or dr.shape[1:] != (self.dm.num_vertices, 9):
            raise ValueError(f"dr must be (B, {self.dm.num_vertices}, 9), got {tuple(dr.shape)}")
        if pose.shape != (B, 6) or target.shape != (B, NUM_LANDMARKS, 2):
            raise ValueError(f"pose must be (B, 6) and target (B, 68, 2) for B={B}, got {tuple(pose.shape)}, "
                             f"{tuple(target.shape)}")
        device = dr.device
        y = target.detach().to("cpu", torch.float64)
        p0 = pose.detach().to("cpu", torch.float64)
        if not (torch.isfinite(y).all() and torch.isfinite(p0).all() and bool((p0[:, 0] > 0).all())):
            raise ValueError("mesh fit: target landmarks and pose must be finite, the pose scale positive")
        d0 = dr.detach().to("cpu", torch.float32)
        faces = _Faces(self, d0[..., :3].contiguous(), sym_to_matrix(d0[..., 3:]).contiguous(), None)
        P = self.P
        theta = torch.zeros(B, 6 + P, dtype=torch.float64)
        theta[:, 0], theta[:, 1:6] = p0[:, 0].log(), p0[:, 1:]
        norm = (y.amax(1) - y.amin(1)).amax(-1).clamp_min(1e-9) / 100.0
        reg = torch.full((B,), float(np.sqrt(self.regulariser)), dtype=torch.float64)
        ids = self.tids.expand(B, NUM_LANDMARKS).clone()
        state = {"energy": torch.full((B,), float("inf"), dtype=torch.float64),
                 "lam": torch.full((B,), 1e-3, dtype=torch.float64),
                 "iters": torch.zeros(B, dtype=torch.long), "active": torch.ones(B, dtype=torch.bool)}
        # iteration 0: the pose alone on the inner landmarks (the shape's Jacobian is not needed yet)
        inner = torch.ones(NUM_LANDMARKS, dtype=torch.float64)
        inner[:NUM_CONTOUR] = 0.0
        faces.jac = torch.zeros(B, NUM_LANDMARKS, 3, P, dtype=torch.float64)
        self._lm_iteration(faces, theta, ids, y, norm, reg, inner, state, pose_only=True)
        if self.cand is not None:
            ids = self._contour_ids(faces, theta, y)
        if self._J0 is not None:
            faces.jac = self._J0[self.rows[ids]]  # (B, 68, 3, P)
        else:
            faces.jac = self._shape_jacobian(faces.phi0, faces.s0, ids)
        state["active"][:] = True
        state["energy"][:] = float("inf")
        full = torch.ones(NUM_LANDMARKS, dtype=torch.float64)
        for it in range(self.iterations):
            if not bool(state["active"].any()):
                break
            if self.cand is not None and it > 0:
                idx = state["active"].nonzero()[:, 0]
                ids[idx] = self._contour_ids(faces.view(idx), theta[idx], y[idx])
                if self._J0 is not None:  # the template Jacobian has every candidate's row
                    faces.jac = self._J0[self.rows[ids]]
            self._lm_iteration(faces, theta, ids, y, norm, reg, full, state)
        T = faces.transforms(theta[:, 6:])
        vertices = self.dm.solve(T)
        fitted_pose = _pose_from(theta[:, :6])
        lm = project(torch.gather(vertices.double(), 1, ids[..., None].expand(B, NUM_LANDMARKS, 3)), fitted_pose)
        rmse = (lm - y).square().sum(-1).mean(-1).sqrt()
        f = {"device": device, "dtype": torch.float32}
        return MeshFitResult(vertices.to(**f), fitted_pose.to(**f), ids.to(device), lm.to(**f), theta[:, 6:].to(**f),
                             rmse.to(**f), time.perf_counter() - start)

    def _lm_iteration(self, faces, theta, ids, y, norm, reg, weight, state, pose_only: bool = False) -> None:
        """One damped Gauss-Newton iteration of the active faces (``theta``, ``state`` updated in place)."""
        idx = state["active"].nonzero()[:, 0]
        if idx.numel() == 0:
            return
        sub = faces.view(idx)
        r, _ = _residual(sub, theta[idx], ids[idx], y[idx], norm[idx], reg[idx], weight)
        state["energy"][idx] = (r * r).sum(1)
        J = _jacobian(sub, theta[idx], ids[idx], norm[idx], reg[idx], weight)
        if pose_only:
            J = J[..., :6]
        jtj = J.transpose(1, 2) @ J
        jtr = (J.transpose(1, 2) @ r[..., None])[..., 0]
        diag = torch.diagonal(jtj, dim1=1, dim2=2)
        diag = diag + 1e-9 * diag.mean(1, keepdim=True) + 1e-12
        width = jtj.shape[-1]

        def trial(mi, step):
            moved = theta[mi].clone()
            moved[:, :width] += step
            r_try, _ = _residual(faces.view(mi), moved, ids[mi], y[mi], norm[mi], reg[mi], weight)
            return (r_try * r_try).sum(1), None

        def accept(good, ok, step, _payload):
            theta[good, :width] += step[ok]

        marquardt_steps(jtj, jtr, diag, idx, state, trial, accept, max_tries=4, rtol=1e-5, lam_floor=1e-9)
