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
a non-finite vertex is redrawn with the same random numbers at 0.6x strength
(at most four times, then the plain model face is used).
Each vertex's rotation angle and log-stretch (Frobenius norm) are soft-capped
(tanh) before decoding: without the cap a gain of 1.5 already crumples most
meshes, since a few vertices (lips, rim) carry large basis DRs.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from cariface.geometry import DeformationModel
from cariface.geometry.deformation import matrix_to_sym, sym_to_matrix
from cariface.geometry.normals import face_cross, face_normals, vertex_normals
from cariface.geometry.rotation import rodrigues_rows
from cariface.utils.cache import ContentHash
from cariface.utils.files import atomic_save_npz

from .regions import PAIRS, REGION_NAMES, _gauss_to_points, _landmarks, inter_ocular, region_weights, side_field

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

# Caricature proportions (Exaggeration.proportions): smooth warps of the decoded mesh,
# name -> (lo, hi) uniform range of the warp's log-scale (times proportion_scale).
# Caricaturists widen noses and mouths, enlarge eyes and lengthen the lower face
# and chin well beyond what the face model's identity space spans, and the DR's
# region stretches hardly move the landmark ratios (the solve spreads a local
# stretch over the whole face). The ranges were widened until the landmark ratios of
# the generated faces (nose, mouth and eye width, face height and jaw width over the
# inter-ocular distance) came near the spread of real caricatures (docs/sim2real.md,
# "Caricature proportions"); the dev set was a check of ranges only.
PROPORTION_WARPS: dict[str, tuple[float, float]] = {
    "nose_width": (0.0, 1.0),    # x about the nose's midline, lower nose
    "mouth_width": (-0.1, 0.7),  # x about the mouth's centre, mouth region
    "eye_size": (-0.1, 0.5),     # x and y about each eye's centre
    "lower_face": (-0.1, 0.5),   # y of everything below the eyes, about the eye line
    "chin_length": (-0.1, 0.5),  # y of the chin region, about the lower lip
    "jaw_width": (-0.2, 0.4),    # x of the jaw below the nose, about the face's midline
}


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
    focus: (lo, hi) inclusive range of the number of focus regions, the one or two
        features a caricaturist plays up: their log-scale gets an extra
        uniform(focus_scale) (with a random sign, mostly growing them).
    mouth_open: probability of an open mouth (synth-3): the model's expression
        component that opens the lips most gets an extra U(mouth_open_sd) standard
        deviations towards opening, and the one that widens the mouth most an extra
        U(grin_sd) (a grin). 0 draws nothing (synth-2's samples).
    proportions: probability of caricature proportions: smooth warps of the decoded
        mesh with log-scales drawn from :data:`PROPORTION_WARPS` times
        ``proportion_scale`` (wide noses and mouths, big eyes, long lower faces).
        0 draws nothing (synth-3's samples).
    """

    global_gain: tuple = (1.6, 2.8)
    region_gain: float = 0.8
    region_scale: float = 0.45
    asymmetry: float = 0.25
    bumps: tuple = (2, 6)
    bump_stretch: float = 0.2
    bump_rotation: float = 0.12
    bump_width: tuple = (0.3, 0.8)
    id_scale: float = 1.0
    exp_scale: float = 1.0
    focus: tuple = (1, 2)
    focus_scale: tuple = (0.4, 1.0)
    mouth_open: float = 0.7
    mouth_open_sd: tuple = (2.5, 6.0)
    grin_sd: tuple = (1.0, 3.0)
    proportions: float = 0.0
    proportion_scale: float = 1.0


DEFAULT_EXAGGERATION: dict[str, Exaggeration] = {
    "artist": Exaggeration(),
    "augmented": Exaggeration(
        global_gain=(1.0, 1.6), region_gain=0.3, region_scale=0.1, asymmetry=0.08,
        bumps=(0, 2), bump_stretch=0.08, bump_rotation=0.04, focus=(0, 1), focus_scale=(0.1, 0.3),
        mouth_open=0.4, mouth_open_sd=(1.5, 4.0), grin_sd=(0.5, 2.0),
    ),
}


# fields added after synth-3, left out of a set's settings record at these values so the
# sets made before them keep their cache keys (cariface.synth.dataset)
LATE_EXAGGERATION = {"proportions": 0.0, "proportion_scale": 1.0}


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
    warps: log-scales of the proportion warps by name (:data:`PROPORTION_WARPS`); empty for none.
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
    warps: dict = field(default_factory=dict)

    def summary(self) -> dict:
        """JSON-friendly summary for the sample's meta file."""
        return {
            "gain": round(float(self.gain), 4),
            "region_gain": {n: round(float(g), 4) for n, g in zip(REGION_NAMES, self.region_gain)},
            "region_scale": {n: round(float(s), 4) for n, s in zip(REGION_NAMES, self.region_scale)},
            "num_bumps": int(len(self.bump_centre)),
            "strength": float(self.strength),
            **({"warps": {k: round(v, 4) for k, v in self.warps.items()}} if self.warps else {}),
        }


def _warp_fields(template, region_w: dict) -> dict[str, torch.Tensor]:
    """(V,) weight fields of the proportion warps, mostly off each other's landmarks (a
    wider nose must not push the eyes apart): the lower nose, the mouth and chin regions,
    the eyes (corners and lids, not the brows) and the jaw below the nose.

    Each eye's field still reaches the other eye's inner corner (weight about 0.25 at a
    real face's spacing), so growing the eyes also narrows the gap between them a little
    (the ``transfer`` run of docs/sim2real.md was trained with these fields)."""
    lm = _landmarks(template)
    v = np.asarray(template.vertices, dtype=np.float64)
    iod = inter_ocular(template)
    below_nose = 1.0 / (1.0 + np.exp((v[:, 1] - v[lm[33], 1]) / (0.1 * iod)))
    out = {k: region_w[k] for k in ("mouth", "chin")}
    out["nose"] = _gauss_to_points(v, v[lm[30:36]], 0.2 * iod)
    out["eye_l"] = _gauss_to_points(v, v[lm[36:42]], 0.2 * iod)
    out["eye_r"] = _gauss_to_points(v, v[lm[42:48]], 0.2 * iod)
    out["jaw"] = _gauss_to_points(v, v[lm[3:14]], 0.3 * iod) * below_nose
    return {k: torch.as_tensor(w, dtype=torch.float64) for k, w in out.items()}


_SUB_BATCH = 16  # shapes per DR assembly and solve in decode
_SYM_IDX = ((0, 1, 2), (1, 3, 4), (2, 4, 5))  # full (i, j) -> sym layout [xx, xy, xz, yy, yz, zz]
_UPPER = ((0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2))


def _sym_mul(A: np.ndarray, B: np.ndarray) -> np.ndarray:
    """Product of two commuting symmetric matrices (6, ...) x (6, ...) -> (6, ...)."""
    a0, a1, a2, a3, a4, a5 = A
    b0, b1, b2, b3, b4, b5 = B
    out = np.empty_like(A)
    out[0] = a0 * b0 + a1 * b1 + a2 * b2
    out[1] = a0 * b1 + a1 * b3 + a2 * b4
    out[2] = a0 * b2 + a1 * b4 + a2 * b5
    out[3] = a1 * b1 + a3 * b3 + a4 * b4
    out[4] = a1 * b2 + a3 * b4 + a4 * b5
    out[5] = a2 * b2 + a4 * b4 + a5 * b5
    return out


def _sym_expm(L: np.ndarray, order: int = 6) -> np.ndarray:
    """exp of symmetric matrices (6, ...), Frobenius norm <= about 1; Taylor on L/2, squared.

    Truncation error about 1e-6 for |L| <= 1 (every power of L commutes with L).
    """
    X = 0.5 * L
    S = X / order
    for k in range(order - 1, 0, -1):
        for d in (0, 3, 5):  # S <- I + X S / k, Horner
            S[d] += 1.0
        S = _sym_mul(X, S)
        S /= k
    for d in (0, 3, 5):
        S[d] += 1.0
    return _sym_mul(S, S)


def _mat_mul_sym(R: np.ndarray, S: np.ndarray) -> np.ndarray:
    """R (9, ...) row-major times symmetric S (6, ...) -> (9, ...)."""
    out = np.empty((9,) + R.shape[1:], dtype=R.dtype)
    for i in range(3):
        r0, r1, r2 = R[3 * i], R[3 * i + 1], R[3 * i + 2]
        for j in range(3):
            out[3 * i + j] = r0 * S[_SYM_IDX[0][j]] + r1 * S[_SYM_IDX[1][j]] + r2 * S[_SYM_IDX[2][j]]
    return out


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
        max_log_stretch: soft cap of the Frobenius norm of each vertex's log-stretch (tanh).
        basis_cache: folder to keep the encoded basis DRs in (keyed by a hash of the
            template and bases), or None to encode them every time.
    """

    def __init__(self, face_model, exaggeration: dict | None = None, deformation: DeformationModel | None = None,
                 encode: str = "basis", max_rotation: float = 1.0, max_log_stretch: float = 1.0,
                 basis_cache=None):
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
        # The per-batch DR assembly runs in float32: it is memory bound on
        # (6, B, V) arrays, and float32 halves the traffic; the solve keeps
        # the result to about 1e-7 of the face size.
        self._verts_np = self._verts.numpy().astype(np.float32)
        self._verts_cols = np.ascontiguousarray(self._verts_np.T)  # (3, V)
        self._w_np = self._w.numpy().astype(np.float32)
        self._side_np = self._side.numpy().astype(np.float32)
        self._style_dir_np = self._style_dir.numpy().astype(np.float32)
        faces = np.asarray(self.template.faces, dtype=np.int64)
        self._faces = torch.as_tensor(faces)
        self._ref_normals = face_normals(self._verts, self._faces)
        self._ref_normals_np = self._ref_normals.numpy().astype(np.float32)
        self._face_columns = tuple(np.ascontiguousarray(faces[:, k]) for k in range(3))
        self._front = np.nonzero(self._vertex_normal_z() > 0.2)[0]
        self._mouth_components = mouth_components(face_model)
        self._warp_fields = _warp_fields(self.template, w)
        self._landmark_ids = torch.as_tensor(np.asarray(self.template.landmarks, dtype=np.int64))
        self._warp_soft = 0.1 * self.iod  # width of the lower-face warp's step at the eye line
        self._basis_r = self._basis_L = None
        self._basis32 = None
        if encode == "basis":
            self._load_or_encode_basis(basis_cache)

    # ------------------------------------------------------------ setup
    def _vertex_normal_z(self) -> np.ndarray:
        # each incident triangle counts once, whatever its area (the rule the front set was tuned with)
        verts = np.asarray(self.template.vertices, dtype=np.float64)
        return vertex_normals(verts, self.template.faces, area_weighted=False)[:, 2]

    def _load_or_encode_basis(self, cache) -> None:
        if cache is None:
            self._encode_basis()
            return
        h = ContentHash("synth-basis-1")
        for a in (self.template.vertices, self.template.faces, self.fm.id_basis, self.fm.id_std,
                  self.fm.exp_basis, self.fm.exp_std):
            h.raw(a)
        path = Path(cache) / f"basis-{h.hexdigest()}.npz"
        if path.is_file():
            try:
                with np.load(path, allow_pickle=False) as z:
                    self._basis_r, self._basis_L = z["r"], z["L"]
                return
            except (OSError, ValueError, KeyError):
                pass  # unreadable: encode again and overwrite
        self._encode_basis()
        atomic_save_npz(path, r=self._basis_r, L=self._basis_L)

    def _encode_basis(self) -> None:
        fm = self.fm
        basis = np.concatenate([fm.id_basis * fm.id_std[:, None, None], fm.exp_basis * fm.exp_std[:, None, None]])
        meshes = torch.as_tensor(self.template.vertices[None] + basis)
        dr = torch.cat([self.dm.encode(meshes[i:i + 25]) for i in range(0, len(meshes), 25)])
        K, V = dr.shape[:2]
        # (K, 3*V) and (K, 6*V), component-major, for one matmul per batch
        self._basis_r = dr[..., :3].permute(0, 2, 1).reshape(K, 3 * V).numpy().copy()
        L = matrix_to_sym(_sym_exp_log(sym_to_matrix(dr[..., 3:])))
        self._basis_L = L.permute(0, 2, 1).reshape(K, 6 * V).numpy().copy()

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
        nf = int(rng.integers(ex.focus[0], ex.focus[1] + 1))
        groups = list(_REGION_STYLE)
        for g_name in rng.choice(groups, size=min(nf, len(groups)), replace=False):
            extra = rng.uniform(*ex.focus_scale) * (1.0 if rng.uniform() < 0.8 else -0.7)
            for k, n in enumerate(REGION_NAMES):
                if n == g_name or n.rsplit("_", 1)[0] == g_name:
                    region_scale[k] += extra
        nb = int(rng.integers(ex.bumps[0], ex.bumps[1] + 1))
        centre = self._front[rng.integers(0, len(self._front), nb)]
        width = rng.uniform(*ex.bump_width, nb) * self.iod
        stretch = rng.standard_normal((nb, 6)) * ex.bump_stretch
        stretch[:, [1, 2, 4]] *= 0.5  # shears milder than stretches
        rotation = rng.standard_normal((nb, 3)) * ex.bump_rotation
        if ex.mouth_open > 0 and rng.uniform() < ex.mouth_open:  # drawn last: synth-2 streams stay as they were
            k_open, s_open, k_wide, s_wide = self._mouth_components
            exp_coef = exp_coef.copy()
            exp_coef[k_open] += s_open * rng.uniform(*ex.mouth_open_sd)
            exp_coef[k_wide] += s_wide * rng.uniform(*ex.grin_sd)
        warps = {}
        if ex.proportions > 0 and rng.uniform() < ex.proportions:  # drawn last: synth-3 streams stay as they were
            warps = {n: float(rng.uniform(lo, hi)) * ex.proportion_scale for n, (lo, hi) in PROPORTION_WARPS.items()}
        return ShapeParams(id_coef, exp_coef, gain, region_gain, region_scale, tilt, centre, width, stretch, rotation,
                           warps=warps)

    def _log_dr(self, params: list[ShapeParams]) -> tuple[np.ndarray, np.ndarray]:
        """Capped rotation (3, B, V) and log-stretch (6, B, V, sym layout) of a batch.

        Component-wise (structure of arrays) numpy: far cheaper than batched
        3x3 tensor ops for a few hundred thousand vertices.
        """
        B, V = len(params), self.template.num_vertices
        f32 = np.float32
        coef = np.stack([np.concatenate([p.id_coef, p.exp_coef]) for p in params]).astype(f32)  # (B, K)
        strength = np.array([p.strength for p in params], dtype=f32)
        if self.encode_mode == "basis":
            if self._basis32 is None:
                self._basis32 = (self._basis_r.astype(f32), self._basis_L.astype(f32))
            r0 = (coef @ self._basis32[0]).reshape(B, 3, V)
            L0 = (coef @ self._basis32[1]).reshape(B, 6, V)
        else:
            meshes = torch.as_tensor(np.stack([self.fm.compose(p.id_coef, p.exp_coef) for p in params]))
            dr0 = self.dm.encode(meshes)
            r0 = dr0[..., :3].permute(0, 2, 1).numpy().astype(f32)
            L0 = matrix_to_sym(_sym_exp_log(sym_to_matrix(dr0[..., 3:]))).permute(0, 2, 1).numpy().astype(f32)
        rg = np.stack([p.region_gain for p in params]).astype(f32)  # (B, R)
        rs = np.stack([p.region_scale for p in params]).astype(f32)
        tilt = np.stack([p.tilt for p in params]).astype(f32)
        w, side = self._w_np, self._side_np  # (R, V), (V,)
        gain = np.array([p.gain for p in params], dtype=f32)
        # sum_r c_r w_r (1 + tilt_r side) without forming (B, R, V)
        g = 1.0 + rg @ w + side[None] * ((rg * tilt) @ w)
        g = np.maximum(g, 0.25) * gain[:, None]
        g = 1.0 + strength[:, None] * (g - 1.0)
        r = g[:, None] * r0
        L = g[:, None] * L0
        for k, comp in enumerate((0, 3, 5)):  # xx, yy, zz
            c = rs * self._style_dir_np[None, :, k] * strength[:, None]
            L[:, comp] += c @ w + side[None] * ((c * tilt) @ w)
        for b, p in enumerate(params):
            if len(p.bump_centre) == 0:
                continue
            cen = self._verts_np[p.bump_centre]  # (nb, 3)
            x, y, z = self._verts_cols
            # squared distances per coordinate: a sum over a trailing axis of 3 is slow in numpy
            d2 = (x - cen[:, :1]) ** 2 + (y - cen[:, 1:2]) ** 2 + (z - cen[:, 2:]) ** 2  # (nb, V)
            wb = np.exp(-0.5 * d2 / p.bump_width[:, None].astype(f32) ** 2) * f32(p.strength)
            L[b] += p.bump_stretch.T.astype(f32) @ wb
            r[b] += p.bump_rotation.T.astype(f32) @ wb
        r = r.transpose(1, 0, 2)  # (3, B, V)
        L = L.transpose(1, 0, 2)  # (6, B, V)
        # Soft caps: a few vertices (the rim, the lips) carry large basis DRs;
        # scaled up they wrap past pi or collapse a stretch and crumple the mesh.
        # The log-stretch cap acts on its Frobenius norm (bounds every eigenvalue).
        n = np.sqrt((r**2).sum(0))
        r = r * (self.max_rotation * np.tanh(n / self.max_rotation) / np.maximum(n, 1e-12))
        nL = np.sqrt(L[0] ** 2 + L[3] ** 2 + L[5] ** 2 + 2 * (L[1] ** 2 + L[2] ** 2 + L[4] ** 2))
        L = L * (self.max_log_stretch * np.tanh(nL / self.max_log_stretch) / np.maximum(nL, 1e-12))
        return r, L

    def build_dr(self, params: list[ShapeParams]) -> torch.Tensor:
        """DRs of a batch of shapes.

        Args:
            params: B shape parameter sets.
        Returns:
            (B, V, 9) float64 DR (layout of :mod:`cariface.geometry`), assembled in float32.
        """
        r, L = self._log_dr(params)
        S = _sym_expm(L)
        return torch.as_tensor(np.concatenate([r, S]).transpose(1, 2, 0).astype(np.float64))

    def build_transforms(self, params: list[ShapeParams]) -> torch.Tensor:
        """Local transforms T = exp(r) exp(L) of a batch, (B, V, 3, 3) float32."""
        r, L = self._log_dr(params)
        rot = torch.stack(rodrigues_rows(*torch.from_numpy(np.ascontiguousarray(r)))).numpy()  # (9, B, V)
        T = _mat_mul_sym(rot, _sym_expm(L))
        return torch.as_tensor(T.reshape(3, 3, *T.shape[1:]).transpose(2, 3, 0, 1).copy())

    def decode(self, params: list[ShapeParams], max_retries: int = 4) -> np.ndarray:
        """Decode a batch of shapes, redrawing degenerate ones at lower strength.

        Args:
            params: B shape parameter sets (their ``strength`` is updated in place).
            max_retries: after this many 0.6x reductions a still degenerate shape is
                replaced by the plain model face (``strength`` 0).
        Returns:
            (B, V, 3) float64 vertices, centred, template units, canonical frame.
        """
        # Sub-batches keep the (6, b, V) float32 work arrays near the size of
        # a core's L2 cache: faster per shape than one batch of 64.
        parts = [self._warp(self.dm.solve(self.build_transforms(params[k:k + _SUB_BATCH])), params[k:k + _SUB_BATCH])
                 for k in range(0, len(params), _SUB_BATCH)]
        out = torch.cat(parts)
        todo = torch.nonzero(torch.cat([self._degenerate(x) for x in parts])).flatten().tolist()
        for _ in range(max_retries):
            if not todo:
                break
            for i in todo:
                params[i].strength *= 0.6
            redo = self._warp(self.dm.solve(self.build_transforms([params[i] for i in todo])), [params[i] for i in todo])
            out[todo] = redo
            bad = self._degenerate(redo)
            todo = [i for i, b in zip(todo, bad.tolist()) if b]
        for i in todo:  # the model's own face: valid by construction
            params[i].strength = 0.0
            face = torch.as_tensor(self.fm.compose(params[i].id_coef, params[i].exp_coef))
            out[i] = (face - face.mean(dim=0, keepdim=True)).to(out.dtype)
        v = out.numpy().astype(np.float64)
        return v - v.mean(axis=1, keepdims=True)  # zero mean in float64, as the release stores meshes

    def _warp(self, verts: torch.Tensor, params: list[ShapeParams]) -> torch.Tensor:
        """Apply each shape's proportion warps (in place) to its solved (V, 3) vertices.

        A warp scales one coordinate about a centre taken from the solved mesh's
        landmark vertices, blended by a smooth weight field w in [0, 1]:
        x' = x + w (s - 1)(x - c). With Gaussian-like fields it stays one-to-one
        for s up to about 3; the log-scale is multiplied by the shape's strength,
        so a redraw at lower strength also softens it.
        """
        if not any(p.warps for p in params):
            return verts
        lm = self._landmark_ids
        f = self._warp_fields
        for b, p in enumerate(params):
            if not p.warps or p.strength == 0:
                continue
            v = verts[b]
            P = v[lm]
            def scale(name, axis, weight, centre):
                k = math.exp(p.warps.get(name, 0.0) * p.strength) - 1.0
                if k != 0.0:
                    v[:, axis] += weight.to(v.dtype) * k * (v[:, axis] - centre)
            scale("nose_width", 0, f["nose"], P[27:36, 0].mean())
            scale("mouth_width", 0, f["mouth"], P[48:60, 0].mean())
            for side, ids in (("eye_l", slice(36, 42)), ("eye_r", slice(42, 48))):
                c = P[ids].mean(dim=0)
                scale("eye_size", 0, f[side], c[0])
                scale("eye_size", 1, f[side], c[1])
            P = v[lm]
            eye_y = P[36:48, 1].mean()
            scale("lower_face", 1, torch.sigmoid((eye_y - v[:, 1]) / self._warp_soft), eye_y)
            P = v[lm]
            scale("chin_length", 1, f["chin"], P[57, 1])
            scale("jaw_width", 0, f["jaw"], P[27:31, 0].mean())
        return verts

    def _degenerate(self, verts: torch.Tensor) -> torch.Tensor:
        """(B, V, 3) -> (B,) bool: non-finite or any triangle flipped against the template."""
        cols = np.ascontiguousarray(verts.numpy().astype(np.float32, copy=False).transpose(2, 0, 1))  # (3, B, V)
        cx, cy, cz = face_cross(cols, self._face_columns)
        n = self._ref_normals_np
        dot = cx * n[:, 0] + cy * n[:, 1] + cz * n[:, 2]
        finite = np.isfinite(cols).all(axis=(0, 2))
        return torch.as_tensor(~finite | (dot <= 0).any(axis=1))


def mouth_components(face_model) -> tuple[int, float, int, float]:
    """The expression components that open and widen the mouth most, with the sign that does it.

    Measured on the template's landmark vertices for +1 standard deviation:
    opening = rise of the upper inner lip (62) minus that of the lower one (66)
    (y up), widening = x of the right mouth corner (54) minus the left one (48).
    Returns:
        (k_open, sign_open, k_wide, sign_wide); k_wide differs from k_open.
    """
    lm = np.asarray(face_model.template.landmarks)
    d = face_model.exp_std[:, None, None] * face_model.exp_basis[:, lm]  # (K, 68, 3)
    opening = d[:, 62, 1] - d[:, 66, 1]
    widening = d[:, 54, 0] - d[:, 48, 0]
    k_open = int(np.argmax(np.abs(opening)))
    order = [int(k) for k in np.argsort(-np.abs(widening)) if k != k_open] or [k_open]
    k_wide = order[0]
    return k_open, float(np.sign(opening[k_open]) or 1.0), k_wide, float(np.sign(widening[k_wide]) or 1.0)


def flipped_triangles(vertices: np.ndarray, template) -> int:
    """Number of triangles of ``vertices`` (V, 3) whose normal points against the template's."""
    f = np.asarray(template.faces)
    n_def = face_normals(np.asarray(vertices), f, unit=False)
    n_ref = face_normals(np.asarray(template.vertices), f, unit=False)
    return int(((n_def * n_ref).sum(-1) <= 0).sum())
