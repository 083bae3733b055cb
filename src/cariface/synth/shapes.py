"""Caricature shapes: faces of the built-in model, exaggerated in DR space.

A sample starts as a face of the linear model (identity and expression
coefficients ~ N(0, 1)). Its DR is built from the DRs of the model's basis
directions (each basis mesh ``template + std_k basis_k`` encoded once per
process with :meth:`DeformationModel.encode`), combined in the log domain:

    r(c) = sum_k c_k r_k,      L(c) = sum_k c_k log(S_k)        (per vertex)

which is the paper's nonlinear parametric model (Eq. 4) with a log-Euclidean
blend of the stretches, and costs no per-sample encode. (``encode="exact"``
encodes every sampled mesh instead: the same kind of face, about ten times
slower.) The DR is then exaggerated:

* a global gain on the deviation from the reference (r and log S scaled),
* independent gains and anisotropic log-scales of the soft regions of
  :mod:`cariface.synth.regions` (nose, mouth, chin, jaw, cheeks, eyes,
  forehead), drawn separately for the left and right side,
* a few random smooth DR bumps (Gaussian in template distance) of stretch and
  rotation, which no linear basis of the model spans,

and decoded in batches with one sparse solve (:meth:`DeformationModel.decode`).
A decoded mesh with a flipped triangle (its normal against the template's) or
a non-finite vertex is redrawn with the same random numbers at 0.6x strength.
Each vertex's rotation angle and log-stretch eigenvalues are soft-capped
(tanh) before decoding: without the cap a gain of 1.5 already crumples most
meshes, since a few vertices (lips, rim) carry large basis DRs.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import torch

from cariface.geometry import DeformationModel
from cariface.geometry.deformation import matrix_to_sym

from .regions import PAIRS, REGION_NAMES, inter_ocular, region_weights, side_field

DOMAINS = ("artist", "augmented")

# Per-region direction of the log-scale (x, y, z) and its mean: what
# caricaturists do to that part (wide mouths, long chins, big noses...).
_REGION_STYLE: dict[str, tuple[tuple[float, float, float], float]] = {
    "nose": ((1.0, 1.0, 1.4), 0.6),
    "mouth": ((1.2, 0.6, 0.5), 0.3),
    "chin": ((0.5, 1.3, 0.9), 0.3),
    "jaw": ((1.3, 0.5, 0.6), 0.2),
    "cheek": ((1.0, 0.5, 1.0), 0.1),
    "eye": ((1.0, 1.0, 0.7), 0.0),
    "forehead": ((0.6, 1.2, 0.6), 0.1),
}
_CENTRAL = ("nose", "mouth", "chin", "forehead")


@dataclass
class Exaggeration:
    """How strongly one domain exaggerates (all dimensionless).

    global_gain: (lo, hi) uniform range of the gain on the DR deviation.
    region_gain: std of each region's extra gain (added to 1, times the weight).
    region_scale: std of each region's log-scale along its style direction.
    asymmetry: std of the left/right difference of paired regions (and the tilt of central ones).
    bumps: (lo, hi) inclusive range of the number of random smooth bumps.
    bump_stretch: std of a bump's log-stretch entries; bump_rotation: std of its rotation (radians).
    bump_width: (lo, hi) range of the bump width, in inter-ocular distances.
    id_scale, exp_scale: std of the model's identity / expression coefficients.
    """

    global_gain: tuple = (1.5, 2.5)
    region_gain: float = 0.8
    region_scale: float = 0.3
    asymmetry: float = 0.25
    bumps: tuple = (2, 6)
    bump_stretch: float = 0.2
    bump_rotation: float = 0.12
    bump_width: tuple = (0.3, 0.8)
    id_scale: float = 1.0
    exp_scale: float = 1.0


DEFAULT_EXAGGERATION: dict[str, Exaggeration] = {
    "artist": Exaggeration(),
    "augmented": Exaggeration(
        global_gain=(1.0, 1.6), region_gain=0.3, region_scale=0.1, asymmetry=0.08,
        bumps=(0, 2), bump_stretch=0.08, bump_rotation=0.04,
    ),
}


def exaggeration_from_dict(d: dict | None) -> dict[str, Exaggeration]:
    """Per-domain settings from a plain dict ``{domain: {field: value}}`` over the defaults."""
    out = {k: Exaggeration(**vars(v)) for k, v in DEFAULT_EXAGGERATION.items()}
    for dom, fields in (d or {}).items():
        if dom not in out:
            raise ValueError(f"exaggeration: unknown domain {dom!r}; expected one of {DOMAINS}")
        for k, v in dict(fields).items():
            if not hasattr(out[dom], k):
                raise ValueError(f"exaggeration.{dom}: unknown field {k!r}")
            setattr(out[dom], k, tuple(v) if isinstance(v, (list, tuple)) else v)
    return out


@dataclass
class ShapeParams:
    """Random numbers of one shape (all float64 arrays, fixed sizes except the bumps).

    id_coef (K_id,), exp_coef (K_exp,): model coefficients (in standard deviations).
    gain: global gain; region_gain, region_scale: (R,) per region of REGION_NAMES;
    tilt: (R,) left/right tilt of each region's weight.
    bump_centre (nb,) vertex ids, bump_width (nb,) template units,
    bump_stretch (nb, 6) log-stretch upper triangles, bump_rotation (nb, 3) axis-angle.
    """

    id_coef: np.ndarray
    exp_coef: np.ndarray
    gain: float
    region_gain: np.ndarray
    region_scale: np.ndarray
    tilt: np.ndarray
    bump_centre: np.ndarray
    bump_width: np.ndarray
    bump_stretch: np.ndarray
    bump_rotation: np.ndarray
    strength: float = 1.0
    extras: dict = field(default_factory=dict)

    def summary(self) -> dict:
        """JSON-friendly summary for the sample's meta file."""
        return {
            "gain": round(float(self.gain), 4),
            "region_gain": {n: round(float(g), 4) for n, g in zip(REGION_NAMES, self.region_gain)},
            "region_scale": {n: round(float(s), 4) for n, s in zip(REGION_NAMES, self.region_scale)},
            "num_bumps": int(len(self.bump_centre)),
            "strength": float(self.strength),
        }


def _sym_exp_log(S: torch.Tensor) -> torch.Tensor:
    """Matrix log of symmetric positive definite (..., 3, 3) matrices (eigenvalues clamped)."""
    lam, Q = torch.linalg.eigh(0.5 * (S + S.transpose(-1, -2)))
    return (Q * torch.log(lam.clamp_min(1e-6))[..., None, :]) @ Q.transpose(-1, -2)


class ShapeSampler:
    """Samples and decodes exaggerated face meshes.

    Args:
        face_model: a :class:`cariface.assets.FaceModel` (template with 68 landmarks, bases).
        exaggeration: per-domain :class:`Exaggeration` (default :data:`DEFAULT_EXAGGERATION`).
        deformation: a DeformationModel of the same template (built if None).
        encode: "basis" (combine per-basis DRs, fast) or "exact" (encode every sampled mesh).
        max_rotation: soft cap (radians) of each vertex's DR rotation angle (tanh).
        max_log_stretch: soft cap of each eigenvalue of each vertex's log-stretch (tanh).
    """

    def __init__(self, face_model, exaggeration: dict | None = None, deformation: DeformationModel | None = None,
                 encode: str = "basis", max_rotation: float = 1.0, max_log_stretch: float = 1.0):
        if encode not in ("basis", "exact"):
            raise ValueError(f"encode must be 'basis' or 'exact', got {encode!r}")
        self.fm = face_model
        self.template = face_model.template
        self.exaggeration = exaggeration if exaggeration is not None else DEFAULT_EXAGGERATION
        self.dm = deformation if deformation is not None else DeformationModel(self.template)
        self.encode_mode = encode
        self.max_rotation = float(max_rotation)
        self.max_log_stretch = float(max_log_stretch)
        self.iod = inter_ocular(self.template)
        w = region_weights(self.template)
        side = side_field(self.template)
        self._w = torch.as_tensor(np.stack([w[n] for n in REGION_NAMES]))  # (R, V)
        # central regions get tilted by the side field; paired ones are already one-sided
        self._side = torch.as_tensor(side)
        self._is_central = torch.tensor([n in _CENTRAL for n in REGION_NAMES], dtype=torch.float64)
        dirs = []
        for n in REGION_NAMES:
            key = n if n in _REGION_STYLE else n.rsplit("_", 1)[0]
            dirs.append(_REGION_STYLE[key][0])
        self._style_dir = torch.tensor(dirs, dtype=torch.float64)  # (R, 3)
        self._style_mean = np.array(
            [_REGION_STYLE[n if n in _REGION_STYLE else n.rsplit("_", 1)[0]][1] for n in REGION_NAMES]
        )
        self._verts = torch.as_tensor(np.asarray(self.template.vertices, dtype=np.float64))
        faces = np.asarray(self.template.faces, dtype=np.int64)
        self._faces = torch.as_tensor(faces)
        self._ref_normals = self._face_normals(self._verts[None])[0]
        self._front = np.nonzero(self._vertex_normal_z() > 0.2)[0]
        self._basis_r = self._basis_L = None
        if encode == "basis":
            self._encode_basis()

    # ------------------------------------------------------------ setup
    def _vertex_normal_z(self) -> np.ndarray:
        fn = self._ref_normals.numpy()
        n = np.zeros((self.template.num_vertices, 3))
        for k in range(3):
            np.add.at(n, self.template.faces[:, k], fn)
        return n[:, 2] / np.maximum(np.linalg.norm(n, axis=1), 1e-12)

    def _encode_basis(self) -> None:
        fm = self.fm
        basis = np.concatenate([fm.id_basis * fm.id_std[:, None, None], fm.exp_basis * fm.exp_std[:, None, None]])
        meshes = torch.as_tensor(self.template.vertices[None] + basis)
        dr = torch.cat([self.dm.encode(meshes[i:i + 25]) for i in range(0, len(meshes), 25)])
        from cariface.geometry.deformation import sym_to_matrix

        self._basis_r = dr[..., :3].contiguous()  # (K, V, 3)
        self._basis_L = _sym_exp_log(sym_to_matrix(dr[..., 3:]))  # (K, V, 3, 3)

    @staticmethod
    def _face_normals_of(verts: torch.Tensor, faces: torch.Tensor) -> torch.Tensor:
        p = verts[:, faces]
        n = torch.cross(p[:, :, 1] - p[:, :, 0], p[:, :, 2] - p[:, :, 0], dim=-1)
        return n / n.norm(dim=-1, keepdim=True).clamp_min(1e-300)

    def _face_normals(self, verts: torch.Tensor) -> torch.Tensor:
        return self._face_normals_of(verts, self._faces)

    # ------------------------------------------------------------ sampling
    def sample_params(self, rng: np.random.Generator, domain: str) -> ShapeParams:
        """Draw the random numbers of one shape.

        Args:
            rng: the sample's generator (consumed in a fixed order).
            domain: "artist" or "augmented".
        """
        if domain not in self.exaggeration:
            raise ValueError(f"domain must be one of {tuple(self.exaggeration)}, got {domain!r}")
        ex = self.exaggeration[domain]
        R = len(REGION_NAMES)
        id_coef = rng.standard_normal(len(self.fm.id_std)) * ex.id_scale
        exp_coef = rng.standard_normal(len(self.fm.exp_std)) * ex.exp_scale
        gain = rng.uniform(*ex.global_gain)
        z_gain = rng.standard_normal(R)
        z_scale = rng.standard_normal(R)
        z_asym = rng.standard_normal(R)
        region_gain = ex.region_gain * z_gain
        region_scale = ex.region_scale * (z_scale + self._style_mean)
        # paired regions share a draw plus a one-sided difference
        idx = {n: i for i, n in enumerate(REGION_NAMES)}
        for left, right in PAIRS.values():
            i, j = idx[left], idx[right]
            region_gain[j] = region_gain[i] + ex.asymmetry * z_asym[j]
            region_scale[j] = region_scale[i] + ex.asymmetry * z_asym[i]
        tilt = ex.asymmetry * z_asym * self._is_central.numpy()
        nb = int(rng.integers(ex.bumps[0], ex.bumps[1] + 1))
        centre = self._front[rng.integers(0, len(self._front), nb)]
        width = rng.uniform(*ex.bump_width, nb) * self.iod
        stretch = rng.standard_normal((nb, 6)) * ex.bump_stretch
        stretch[:, [1, 2, 4]] *= 0.5  # shears milder than stretches
        rotation = rng.standard_normal((nb, 3)) * ex.bump_rotation
        return ShapeParams(id_coef, exp_coef, gain, region_gain, region_scale, tilt, centre, width, stretch, rotation)

    def build_dr(self, params: list[ShapeParams]) -> torch.Tensor:
        """DRs of a batch of shapes.

        Args:
            params: B shape parameter sets.
        Returns:
            (B, V, 9) float64 DR.
        """
        B = len(params)
        from cariface.geometry.deformation import sym_to_matrix

        coef = torch.as_tensor(np.stack([np.concatenate([p.id_coef, p.exp_coef]) for p in params]))
        strength = torch.tensor([p.strength for p in params], dtype=torch.float64)
        if self.encode_mode == "basis":
            r0 = torch.einsum("bk,kvi->bvi", coef, self._basis_r)
            L0 = torch.einsum("bk,kvij->bvij", coef, self._basis_L)
        else:
            meshes = torch.as_tensor(np.stack([self.fm.compose(p.id_coef, p.exp_coef) for p in params]))
            dr0 = self.dm.encode(meshes)
            r0, L0 = dr0[..., :3], _sym_exp_log(sym_to_matrix(dr0[..., 3:]))
        rg = torch.as_tensor(np.stack([p.region_gain for p in params]))  # (B, R)
        rs = torch.as_tensor(np.stack([p.region_scale for p in params]))
        tilt = torch.as_tensor(np.stack([p.tilt for p in params]))
        w = self._w[None] * (1.0 + tilt[..., None] * self._side[None, None])  # (B, R, V)
        gain = torch.tensor([p.gain for p in params], dtype=torch.float64)
        g = (1.0 + torch.einsum("br,brv->bv", rg, w)).clamp_min(0.25) * gain[:, None]
        g = 1.0 + strength[:, None] * (g - 1.0)
        r = g[..., None] * r0
        L = g[..., None, None] * L0
        diag = torch.einsum("br,brv,rk->bvk", rs * strength[:, None], w, self._style_dir)
        L = L + torch.diag_embed(diag)
        for b, p in enumerate(params):
            if len(p.bump_centre) == 0:
                continue
            c = self._verts[torch.as_tensor(p.bump_centre)]  # (nb, 3)
            d2 = ((self._verts[None] - c[:, None]) ** 2).sum(-1)  # (nb, V)
            wb = torch.exp(-0.5 * d2 / torch.as_tensor(p.bump_width)[:, None] ** 2) * p.strength
            A = sym_to_matrix(torch.as_tensor(p.bump_stretch))  # (nb, 3, 3)
            L[b] += torch.einsum("nv,nij->vij", wb, A)
            r[b] += torch.einsum("nv,ni->vi", wb, torch.as_tensor(p.bump_rotation))
        # Soft caps: a few vertices (the rim, the lips) carry large basis DRs;
        # scaled up they wrap past pi or collapse a stretch and crumple the mesh.
        n = r.norm(dim=-1, keepdim=True)
        r = r / n.clamp_min(1e-12) * self.max_rotation * torch.tanh(n / self.max_rotation)
        lam, Q = torch.linalg.eigh(L)
        lam = self.max_log_stretch * torch.tanh(lam / self.max_log_stretch)
        S = (Q * torch.exp(lam)[..., None, :]) @ Q.transpose(-1, -2)
        return torch.cat([r, matrix_to_sym(S)], dim=-1)

    def decode(self, params: list[ShapeParams], max_retries: int = 4) -> np.ndarray:
        """Decode a batch of shapes, redrawing degenerate ones at lower strength.

        Args:
            params: B shape parameter sets (their ``strength`` is updated in place).
            max_retries: after this many halvings, the plain model face (strength 0) is used.
        Returns:
            (B, V, 3) float64 vertices, centred, template units, canonical frame.
        """
        out = self.dm.decode(self.build_dr(params))
        todo = self._degenerate(out)
        tries = 0
        while todo.any():
            tries += 1
            ids = torch.nonzero(todo).flatten().tolist()
            for i in ids:
                params[i].strength = 0.0 if tries > max_retries else params[i].strength * 0.6
            redo = self.dm.decode(self.build_dr([params[i] for i in ids]))
            out[ids] = redo
            todo = torch.zeros_like(todo)
            todo[ids] = self._degenerate(redo)
            if tries > max_retries:
                break
        return out.numpy()

    def _degenerate(self, verts: torch.Tensor) -> torch.Tensor:
        """(B, V, 3) -> (B,) bool: non-finite or any triangle flipped against the template."""
        finite = torch.isfinite(verts).flatten(1).all(dim=1)
        n = self._face_normals(torch.nan_to_num(verts))
        flipped = ((n * self._ref_normals[None]).sum(-1) <= 0.0).any(dim=1)
        return ~finite | flipped


def flipped_triangles(vertices: np.ndarray, template) -> int:
    """Number of triangles of ``vertices`` (V, 3) whose normal points against the template's."""
    f = np.asarray(template.faces)
    def normals(p):
        q = p[f]
        return np.cross(q[:, 1] - q[:, 0], q[:, 2] - q[:, 0])
    return int(((normals(np.asarray(vertices)) * normals(np.asarray(template.vertices))).sum(-1) <= 0).sum())
