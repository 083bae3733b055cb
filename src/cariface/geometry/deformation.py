"""The deformation representation (DR) of meshes that share one template topology.

For vertex i with one-ring N(i) and cotangent weights c_ij, the local transform
T_i minimises sum_j c_ij |(p_i - p_j) - T_i (q_i - q_j)|^2 (paper Eq. 1; q the
template, p the deformed mesh). T_i = R_i S_i (polar), and the DR of the vertex
is ``[r (axis-angle of R), S_xx, S_xy, S_xz, S_yy, S_yz, S_zz]``. The mesh comes
back from T by one sparse SPD solve (see :mod:`cariface.geometry.laplacian`).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import scipy.sparse as sp
import torch

from . import laplacian as lap
from .normals import vertex_normals
from .block_cholesky import BlockCholesky
from .rotation import bfs_levels, exp_so3, log_so3, make_consistent, polar, rodrigues_rows
from .solve import DenseInverse, SparseCholesky, SPDSolver, csr_tensor, transform_solve, transform_solve_rows
from .template import Template

DR_DIM = 9
_SYM = ((0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2))
_BACKENDS = ("auto", "sparse", "cholmod", "dense")

# What backend="auto" uses per device type: the fastest solve fwd+bwd measured by
# benchmarks/bench_solve.py (CPU) and benchmarks/gpu_check.py (CUDA), figures in
# docs/benchmarks.md. On the CPU the sparse block solver wins clearly; CUDA has not been
# measured yet: "dense" stays the unmeasured choice until gpu_check.py prints the entry to put here.
AUTO_BACKEND = {"cpu": "sparse", "cuda": "dense"}
# ...except for a few faces at a time (prediction at batch 1): the block solver's per-front
# loop has a fixed cost whatever the number of right-hand sides, several times CHOLMOD's for
# one face (benchmarks/bench_predict.py, docs/benchmarks.md). Up to this many faces on
# the CPU, backend="auto" solves with "cholmod"; the two agree to float32 round-off (1e-5).
AUTO_SMALL_BATCH = {"cpu": ("cholmod", 4)}


class _DeviceState(NamedTuple):
    q: torch.Tensor
    src: torch.Tensor
    dst: torch.Tensor
    weight: torch.Tensor
    gram_inv: torch.Tensor
    gram: torch.Tensor
    normal: torch.Tensor
    parent: torch.Tensor
    levels: list
    face_index: torch.Tensor


def sym_to_matrix(s: torch.Tensor) -> torch.Tensor:
    """Upper-triangle layout (..., 6) ``[xx, xy, xz, yy, yz, zz]`` -> symmetric (..., 3, 3)."""
    xx, xy, xz, yy, yz, zz = s.unbind(-1)
    rows = [torch.stack(r, dim=-1) for r in ((xx, xy, xz), (xy, yy, yz), (xz, yz, zz))]
    return torch.stack(rows, dim=-2)


# S's upper-triangle slots (3 + the layout of sym_to_matrix) at each (row, column) of the 3 x 3 matrix
_S_SLOTS = torch.tensor([3, 4, 5, 4, 6, 7, 5, 7, 8])


# R's entries (a, b) in the order b, a: the stacked rows are R transposed
_RT_ORDER = (0, 3, 6, 1, 4, 7, 2, 5, 8)


def transform_rows(dr: torch.Tensor) -> torch.Tensor:
    """``exp(r) S`` of DRs (B, V, 9) without autograd, one entry per row: (3, 3, B, V) ``[c, a, b, j] = T[b, j, a, c]``.

    The same numbers as the differentiable path to float rounding. Laid out entry by entry,
    every step is an elementwise operation on long contiguous rows; on the interleaved
    (B, V, 3) layout the rotation alone took about a millisecond for one face. T transposed
    (``S R^T``, S symmetric) is the order the solve's right-hand side reads (see
    :func:`~cariface.geometry.solve.transform_solve_rows`).
    """
    B, V = dr.shape[:2]
    if torch.onnx.is_in_onnx_export():  # a graph has no in-place copy into a view
        comp = dr.reshape(B * V, DR_DIM).t()
    else:
        comp = dr.new_empty(DR_DIM, B * V)
        comp.t().copy_(dr.reshape(B * V, DR_DIM))  # a strided write reads dr in order: faster than .t().contiguous()
    R = rodrigues_rows(comp[0], comp[1], comp[2])
    Rt = torch.stack([R[k] for k in _RT_ORDER]).view(3, 3, -1)  # [b, a, n]
    S = comp.index_select(0, _S_SLOTS.to(comp.device)).view(3, 3, 1, -1)  # [c, b, -, n]
    # sum over b of S[c, b] R[a, b], term by term: a sum over the middle axis of the (3, 3, 3, n)
    # products took a third of this function's time
    out = torch.addcmul(torch.addcmul(S[:, 0] * Rt[0], S[:, 1], Rt[1]), S[:, 2], Rt[2])
    return out.view(3, 3, B, V)


def matrix_to_sym(S: torch.Tensor) -> torch.Tensor:
    """Symmetric (..., 3, 3) -> upper-triangle layout (..., 6)."""
    return torch.stack([S[..., a, b] for a, b in _SYM], dim=-1)


def combination_dr(dr_basis: torch.Tensor, w_R: torch.Tensor, w_S: torch.Tensor) -> torch.Tensor:
    """The DR of paper Eq. 4's combination: ``r = sum_l w_R,l r_l``, ``S = I + sum_l w_S,l (S_l - I)``.

    Args:
        dr_basis: (n, V, 9) DRs of the n basis meshes.
        w_R, w_S: (B, n) rotation and scale/shear weights.
    Returns:
        (B, V, 9) in the DR layout; ``T = exp(r) S`` of it is Eq. 4's transform
        (:meth:`DeformationModel.combine`). The axis-angle stays unwrapped, so the
        combination is linear in the log space the paper combines in.
    """
    r = torch.einsum("bn,nvk->bvk", w_R, dr_basis[..., :3])
    eye = torch.tensor([1.0, 0, 0, 1, 0, 1], dtype=dr_basis.dtype, device=dr_basis.device)
    s = eye + torch.einsum("bn,nvk->bvk", w_S, dr_basis[..., 3:] - eye)
    return torch.cat((r, s), -1)


class DeformationModel(torch.nn.Module):
    """Encode meshes to DR, decode DR to meshes, combine basis DRs (paper Eqs. 1-4).

    Holds no parameters: everything is a function of the template, kept as
    float64 per device and built lazily on first use on that device.

    Args:
        template: the reference mesh (only ``vertices`` and ``faces`` are used).
        backend: ``"auto"`` (sparse Cholesky on CPU, CHOLMOD there for solves of at most
            :data:`AUTO_SMALL_BATCH` meshes, dense inverse on CUDA),
            ``"sparse"`` (block sparse Cholesky with dense fronts, see
            :mod:`cariface.geometry.block_cholesky`), ``"cholmod"`` (CHOLMOD
            through cholespy) or ``"dense"`` (a precomputed inverse).
        min_weight: cotangent weight clamp, relative to the mean weight.
        normal_weight: weight of the vertex-normal term used where the plain
            one-ring fit is ill-conditioned or reflected, relative to the mean
            edge term of that vertex.
        max_condition: the plain fit is used only where the one-ring's 3x3
            Gram matrix has a condition number below this.
    """

    def __init__(
        self,
        template: Template,
        backend: str = "auto",
        min_weight: float = 1e-2,
        normal_weight: float = 0.1,
        max_condition: float = 1e6,
    ):
        super().__init__()
        if backend not in _BACKENDS:
            raise ValueError(f"backend must be one of {', '.join(map(repr, _BACKENDS))}, got {backend!r}")
        verts = np.asarray(template.vertices, dtype=np.float64)
        faces = np.asarray(template.faces, dtype=np.int64)
        self.backend = backend
        self.num_vertices = int(verts.shape[0])
        self.faces = faces
        self.normal_weight = float(normal_weight)
        self.max_condition = float(max_condition)
        self.edges = lap.cotangent_edges(verts, faces, min_weight=min_weight)
        self._verts = verts
        laplacian = lap.laplacian_matrix(self.num_vertices, self.edges)
        d, M = lap.rhs_matrices(verts, self.edges)
        order, parent = lap.bfs_order(self.num_vertices, self.edges)
        self._parent = parent
        self._levels = bfs_levels(order, parent)
        self._pins = np.nonzero(parent < 0)[0]  # one per connected component
        # Pinned vertices keep their rows as identity rows with a zero right-hand
        # side, so the system stays V x V and no row gather/scatter is needed.
        free = np.ones(self.num_vertices)
        free[self._pins] = 0.0
        self._d, self._free = d, free  # for rhs_parts
        F = sp.diags(free)
        self._system = (F @ laplacian @ F + sp.diags(1.0 - free)).tocsc()
        # b = 1/2 (T_i d_i + sum_j c_ij T_j e_ij) as one sparse (V, 3V) matrix on T.
        D = sp.coo_matrix(
            (d.reshape(-1), (np.repeat(np.arange(self.num_vertices), 3), np.arange(3 * self.num_vertices))),
            shape=M.shape,
        )
        self._rhs = (0.5 * (F @ (M + D))).tocsr()
        e = verts[self.edges.src] - verts[self.edges.dst]
        self._gram = lap.ring_gram(self.edges.src, self.edges.weight, e, self.num_vertices)
        self._normals = vertex_normals(verts, faces)
        self._states: dict = {}
        self._solvers: dict = {}
        self._rhs_mats: dict = {}

    @property
    def template_vertices(self) -> np.ndarray:
        """(V, 3) float64 template positions q (read-only view)."""
        v = self._verts.view()
        v.flags.writeable = False
        return v

    # ------------------------------------------------------------------ state
    def _state(self, device: torch.device) -> _DeviceState:
        key = str(device)
        if key not in self._states:
            t = lambda a, dt=torch.float64: torch.as_tensor(a, dtype=dt, device=device)  # noqa: E731
            self._states[key] = _DeviceState(
                q=t(self._verts),
                src=t(self.edges.src, torch.int64),
                dst=t(self.edges.dst, torch.int64),
                weight=t(self.edges.weight),
                gram_inv=t(np.linalg.pinv(self._gram)),
                gram=t(self._gram),
                normal=t(self._normals),
                parent=t(self._parent, torch.int64),
                levels=[t(ids, torch.int64) for ids in self._levels],
                face_index=t(self.faces, torch.int64),
            )
        return self._states[key]

    def resolved_backend(self, device: torch.device, batch: int | None = None) -> str:
        """The solve backend used on ``device`` ("sparse", "cholmod" or "dense") for ``batch`` meshes
        (None: the backend of wide solves)."""
        if self.backend != "auto":
            return self.backend
        kind = torch.device(device).type
        small = AUTO_SMALL_BATCH.get(kind)
        if small is not None and batch is not None and 0 < int(batch) <= small[1]:
            return small[0]
        return AUTO_BACKEND.get(kind, "sparse")

    def solver(self, device: torch.device | str = "cpu", batch: int | None = None) -> SPDSolver:
        """The prefactored reconstruction system on ``device`` for ``batch`` meshes (built on first use)."""
        device = torch.device(device)
        backend = self.resolved_backend(device, batch)
        key = (str(device), backend)
        if key not in self._solvers:
            if backend == "sparse":
                self._solvers[key] = BlockCholesky(self._system, self._verts, device=device)
            else:
                cls = SparseCholesky if backend == "cholmod" else DenseInverse
                self._solvers[key] = cls(self._system, device=device)
        return self._solvers[key]

    def _rhs_matrix(self, device: torch.device, dtype: torch.dtype):
        key = (str(device), dtype)
        if key not in self._rhs_mats:
            self._rhs_mats[key] = (csr_tensor(self._rhs, dtype, device), csr_tensor(self._rhs.T, dtype, device))
        return self._rhs_mats[key]

    # ---------------------------------------------------------------- checks
    def _check_vertices(self, vertices: torch.Tensor, name: str = "vertices") -> torch.Tensor:
        if not isinstance(vertices, torch.Tensor):
            raise ValueError(f"{name} must be a torch.Tensor, got {type(vertices).__name__}")
        if vertices.dim() == 2:
            vertices = vertices[None]
        if vertices.dim() != 3 or vertices.shape[1:] != (self.num_vertices, 3):
            raise ValueError(f"{name} must have shape (B, {self.num_vertices}, 3), got {tuple(vertices.shape)}")
        if not torch.isfinite(vertices).all():
            raise ValueError(f"{name} contain NaN or inf")
        return vertices

    def _check_last(self, x: torch.Tensor, tail: tuple, name: str) -> torch.Tensor:
        if not isinstance(x, torch.Tensor):
            raise ValueError(f"{name} must be a torch.Tensor, got {type(x).__name__}")
        if x.dim() == len(tail) + 1:
            x = x[None]
        if tuple(x.shape[1:]) != (self.num_vertices, *tail):
            raise ValueError(f"{name} must have shape (B, {self.num_vertices}, {', '.join(map(str, tail))}), got {tuple(x.shape)}")
        return x

    # ---------------------------------------------------------------- encode
    def fit_transforms(self, vertices: torch.Tensor) -> torch.Tensor:
        """Per-vertex local transforms of deformed meshes (paper Eq. 1), float64 internally.

        Args:
            vertices: (B, V, 3) or (V, 3) meshes on the template topology, template units.
        Returns:
            (B, V, 3, 3) transforms T_i, in the input dtype.
        """
        vertices = self._check_vertices(vertices)
        st = self._state(vertices.device)
        p = vertices.to(torch.float64)
        B, V = p.shape[:2]
        e_def = p[:, st.src] - p[:, st.dst]  # (B, E, 3)
        e_ref = st.q[st.src] - st.q[st.dst]  # (E, 3)
        outer = st.weight[None, :, None, None] * e_def[..., :, None] * e_ref[None, :, None, :]
        P = torch.zeros(B, V, 3, 3, dtype=p.dtype, device=p.device).index_add_(1, st.src, outer)
        T = P @ st.gram_inv

        # Where the plain fit is ill-conditioned or reflected, add a normal term:
        # the template normal (scaled to the one-ring size) should map to the
        # deformed normal scaled by the one-ring's stretch.
        ref_len2 = torch.zeros(V, dtype=p.dtype, device=p.device).index_add_(0, st.src, st.weight * (e_ref**2).sum(-1))
        def_len2 = torch.zeros(B, V, dtype=p.dtype, device=p.device).index_add_(1, st.src, st.weight * (e_def**2).sum(-1))
        stretch = (def_len2 / ref_len2.clamp_min(1e-300)).sqrt()
        n_ref = st.normal
        n_def = self._deformed_normals(p)
        w = self.normal_weight * ref_len2 / 3.0  # relative to the mean edge term (unit normals)
        P_reg = P + w[None, :, None, None] * (stretch[..., None, None] * n_def[..., :, None]) * n_ref[None, :, None, :]
        G_reg = st.gram + w[:, None, None] * n_ref[:, :, None] * n_ref[:, None, :]
        T_reg = P_reg @ torch.linalg.inv(G_reg)
        cond = torch.linalg.cond(st.gram)
        bad = (torch.linalg.det(T) <= 0) | (cond > self.max_condition)[None]
        return torch.where(bad[..., None, None], T_reg, T).to(vertices.dtype)

    def _deformed_normals(self, p: torch.Tensor) -> torch.Tensor:
        return vertex_normals(p, self._state(p.device).face_index)

    def transform_to_dr(self, T: torch.Tensor, consistent: bool = True) -> torch.Tensor:
        """Polar-decompose transforms into DR vectors.

        Args:
            T: (B, V, 3, 3) local transforms.
            consistent: choose each axis-angle's 2 pi branch to agree with its
                neighbours' (needed once regions rotate by about pi or more).
        Returns:
            (B, V, 9) DR in the layout of :mod:`cariface.geometry` (r, then S upper triangle).
        """
        T = self._check_last(T, (3, 3), "T")
        R, S = polar(T.to(torch.float64))
        r = log_so3(R)
        if consistent and bool((r.norm(dim=-1) > 0.5 * np.pi).any()):
            st = self._state(T.device)
            r = make_consistent(r, st.parent, st.levels)
        return torch.cat([r, matrix_to_sym(S)], dim=-1).to(T.dtype)

    def encode(self, vertices: torch.Tensor) -> torch.Tensor:
        """Meshes -> DR (paper Eq. 1 and the polar/log map).

        Args:
            vertices: (B, V, 3) or (V, 3) meshes, template units (any translation).
        Returns:
            (B, V, 9) DR, same dtype as the input (computed in float64).
        """
        return self.transform_to_dr(self.fit_transforms(vertices).to(torch.float64)).to(vertices.dtype)

    # ---------------------------------------------------------------- decode
    def dr_to_transform(self, dr: torch.Tensor) -> torch.Tensor:
        """DR (B, V, 9) -> transforms T = exp(r) S, (B, V, 3, 3) (without autograd a strided view)."""
        dr = self._check_last(dr, (DR_DIM,), "dr")
        if torch.is_grad_enabled() and dr.requires_grad:
            return exp_so3(dr[..., :3]) @ sym_to_matrix(dr[..., 3:])
        return transform_rows(dr).permute(2, 3, 1, 0)  # a strided view: the solve copies it anyway

    def solve(self, T: torch.Tensor) -> torch.Tensor:
        """Reconstruct vertices from local transforms by one prefactored SPD solve.

        Minimises sum_ij c_ij |(p_i - p_j) - (T_i + T_j)/2 (q_i - q_j)|^2 with one
        vertex per connected component pinned, then removes the mean.

        Args:
            T: (B, V, 3, 3) transforms, float32 or float64, any device.
        Returns:
            (B, V, 3) vertices centred at the origin, template units, dtype of T;
            differentiable in T.
        """
        T = self._check_last(T, (3, 3), "T")
        N, Nt = self._rhs_matrix(T.device, T.dtype)
        return transform_solve(T, N, Nt, self.solver(T.device, batch=T.shape[0]))

    def vertex_operator(self, ids) -> torch.Tensor:
        """The rows of the linear map ``T -> solve(T)`` for some vertices.

        ``solve(T)[:, ids[k], a] == sum_{j,c} H[k, j, c] T[:, j, a, c]`` (centring included),
        so a few vertices of a decoded mesh cost one small contraction instead of a
        solve, and their derivative in T is ``H`` itself (fitting to landmarks uses this).

        Args:
            ids: (m,) int vertex indices.
        Returns:
            H: (m, V, 3) float64 CPU tensor (one solve with m right-hand sides).
        """
        ids = self._vertex_ids(ids)
        V = self.num_vertices
        y = self._centred_inverse_columns(ids)
        _, nt = self._rhs_matrix(torch.device("cpu"), torch.float64)
        return torch.mm(nt, y).t().reshape(ids.numel(), V, 3).contiguous()

    def _vertex_ids(self, ids) -> torch.Tensor:
        ids = torch.as_tensor(np.asarray(ids), dtype=torch.long).reshape(-1)
        V = self.num_vertices
        if ids.numel() and (int(ids.min()) < 0 or int(ids.max()) >= V):
            raise ValueError(f"vertex ids must lie in [0, {V}), got range [{int(ids.min())}, {int(ids.max())}]")
        return ids

    def _centred_inverse_columns(self, ids: torch.Tensor) -> torch.Tensor:
        """(m,) ids -> (V, m) float64: column k is ``A^-1 (e_k - 1/V)``, the centred row k of ``A^-1``."""
        # centred row k = (e_k - 1/V)^T A^-1; A is symmetric, so solve for the columns
        V = self.num_vertices
        e = torch.full((V, ids.numel()), -1.0 / V, dtype=torch.float64)
        e[ids, torch.arange(ids.numel())] += 1.0
        return self.solver("cpu").solve(e).to(torch.float64)

    def solve_rows(self, ids) -> np.ndarray:
        """The rows of the map from the right-hand side to the centred solution, for some vertices.

        ``solve(T)[:, ids[i], a] = sum_j C[i, j] b[j, a]`` with ``b = N vec(T)`` (:meth:`rhs_parts`):
        the same map as :meth:`vertex_rows` (``W = C N``), kept factored. C has V columns where W has
        3V, so a graph without sparse products (ONNX) reads a third of the bytes.

        Args:
            ids: (k,) int vertex indices.
        Returns:
            C: (k, V) float64 numpy (centring included).
        """
        return self._centred_inverse_columns(self._vertex_ids(ids)).t().contiguous().numpy()

    def rhs_parts(self) -> tuple[np.ndarray, np.ndarray, sp.csr_matrix, np.ndarray]:
        """The right-hand side ``b = N vec(T)`` of :meth:`solve` in per-vertex terms.

        ``b_i = 1/2 f_i (T_i d_i + (sum_j c_ij T_j) q_i - sum_j c_ij T_j q_j)``: the second and third
        terms are one neighbour sum (adjacency A, entries c_ij) of the 12 numbers (T_j, T_j q_j) of
        each vertex, which a graph without sparse products gathers in fewer, longer pieces than
        N's (V, 3V) entries.

        Returns:
            q (V, 3) template vertices; d (V, 3) with ``d_i = sum_j c_ij (q_i - q_j)``;
            A (V, V) scipy CSR of the cotangent weights c_ij; f (V,) 0 at pinned vertices, else 1.
        """
        A = sp.coo_matrix((self.edges.weight, (self.edges.src, self.edges.dst)), shape=(self.num_vertices,) * 2).tocsr()
        return self._verts.copy(), self._d.copy(), A, self._free.copy()

    def vertex_rows(self, ids) -> np.ndarray:
        """:meth:`vertex_operator` flattened for a dense product: (k,) ids -> W (k, 3V) float64 numpy,
        ``solve(T)[:, ids[i], a] = sum_{j,c} W[i, 3 j + c] * T[:, j, a, c]`` (e.g. an exported ONNX graph)."""
        ids = np.asarray(ids, dtype=np.int64).reshape(-1)
        return self.vertex_operator(ids).reshape(ids.size, -1).numpy()

    def decode(self, dr: torch.Tensor) -> torch.Tensor:
        """DR (B, V, 9) -> centred vertices (B, V, 3); ``solve(dr_to_transform(dr))``.

        Without autograd the transforms never take the (B, V, 3, 3) layout: they go from the
        DR's components to the solve's right-hand side in the order both read fastest.
        """
        if torch.is_grad_enabled() and dr.requires_grad:
            return self.solve(self.dr_to_transform(dr))
        dr = self._check_last(dr, (DR_DIM,), "dr")
        N, _ = self._rhs_matrix(dr.device, dr.dtype)
        return transform_solve_rows(transform_rows(dr), N, self.solver(dr.device, batch=dr.shape[0]))

    # --------------------------------------------------------------- combine
    def combine(self, w_R: torch.Tensor, w_S: torch.Tensor, dr_basis: torch.Tensor) -> torch.Tensor:
        """Paper Eq. 4: T_i(w) = exp(sum_l w_R,l r_l,i) (I + sum_l w_S,l (S_l,i - I)).

        Args:
            w_R: (B, n) rotation weights.
            w_S: (B, n) scale/shear weights.
            dr_basis: (n, V, 9) DRs of the n basis meshes.
        Returns:
            (B, V, 3, 3) transforms.
        """
        if dr_basis.dim() != 3 or dr_basis.shape[1:] != (self.num_vertices, DR_DIM):
            raise ValueError(f"dr_basis must have shape (n, {self.num_vertices}, 9), got {tuple(dr_basis.shape)}")
        n = dr_basis.shape[0]
        for name, w in (("w_R", w_R), ("w_S", w_S)):
            if w.dim() != 2 or w.shape[1] != n:
                raise ValueError(f"{name} must have shape (B, {n}), got {tuple(w.shape)}")
        dr = combination_dr(dr_basis, w_R, w_S)
        return exp_so3(dr[..., :3]) @ sym_to_matrix(dr[..., 3:])

    def identity_dr(self, batch: int = 1, dtype=torch.float32, device="cpu") -> torch.Tensor:
        """The DR of the template itself: r = 0, S = I; (batch, V, 9)."""
        dr = torch.zeros(batch, self.num_vertices, DR_DIM, dtype=dtype, device=device)
        dr[..., 3] = dr[..., 6] = dr[..., 8] = 1.0
        return dr
