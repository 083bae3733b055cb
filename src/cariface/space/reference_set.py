"""The reference set of the nonlinear parametric model: a template and n deformed meshes, as DRs.

The paper takes FaceWarehouse's mean face and n = 99 meshes far from it (75
identities, 24 expressions). Here the built-in set pushes the built-in face
model's 40 identity and 10 expression directions to +-``sigma`` standard
deviations (n = 100), optionally with random combinations on top; any list of
meshes on the template topology (arrays, ``.npy`` or ``.obj`` files) works too,
for example the training meshes of the CaricatureFace release.

DRs are cached in ``$CARIFACE_CACHE/reference_sets/refset_<hash>.npz`` (or
platformdirs' user cache dir), keyed by the template, the meshes and the DR
settings.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from cariface.assets import load_face_model
from cariface.geometry import DeformationModel, Template
from cariface.geometry.template import read_obj
from cariface.utils.cache import ContentHash, load_npz, user_cache_root
from cariface.utils.files import atomic_save_npz

__all__ = [
    "ReferenceSet",
    "builtin_reference_meshes",
    "builtin_reference_set",
    "encode_meshes",
    "load_vertices",
    "reference_set_from_meshes",
]

_VERSION = "refset-v1"


@dataclass
class ReferenceSet:
    """Reference mesh plus n deformed meshes, stored as their DRs.

    Attributes:
        template: the reference mesh ``q`` (``V`` vertices).
        dr: ``(n, V, 9)`` float64 DRs of the deformed meshes relative to the template.
        names: n labels, e.g. ``"id03+3.0"``.
        key: content hash of what produced ``dr`` (cache key).
        source: cache file the DRs were read from, or None when computed in this call.
    """

    template: Template
    dr: np.ndarray
    names: list[str] = field(default_factory=list)
    key: str = ""
    source: Path | None = None

    @property
    def num_meshes(self) -> int:
        return int(self.dr.shape[0])

    @property
    def num_vertices(self) -> int:
        return int(self.dr.shape[1])

    def dr_tensor(self, device: str | torch.device = "cpu") -> torch.Tensor:
        """``(n, V, 9)`` float64 tensor of the DRs."""
        return torch.as_tensor(self.dr, dtype=torch.float64, device=device)


def load_vertices(item, num_vertices: int, name: str = "mesh") -> np.ndarray:
    """One mesh's vertices as ``(V, 3)`` float64.

    Args:
        item: array ``(V, 3)`` or ``(3, V)`` (the CaricatureFace release layout), or a path to a
            ``.npy`` file holding one of those, or to an ``.obj`` on the template topology.
        num_vertices: expected ``V``.
        name: used in error messages.
    Raises:
        FileNotFoundError: a missing file. ValueError: wrong shape, NaN, unknown file type.
    """
    if isinstance(item, (str, os.PathLike)):
        path = Path(item)
        name = str(path)
        if not path.is_file():
            raise FileNotFoundError(f"mesh file {path} does not exist")
        suffix = path.suffix.lower()
        if suffix == ".npy":
            try:
                arr = np.load(path, allow_pickle=False)
            except (OSError, ValueError) as err:
                raise ValueError(f"{path} is not a readable .npy array: {err}") from err
        elif suffix == ".obj":
            arr = read_obj(path)[0]  # a malformed file: ValueError naming it and the line
        else:
            raise ValueError(f"{path}: expected a .npy or .obj mesh file, got suffix {suffix!r}")
    else:
        arr = item.detach().cpu().numpy() if isinstance(item, torch.Tensor) else np.asarray(item)
    arr = np.asarray(arr, dtype=np.float64)
    if arr.shape == (3, num_vertices) and num_vertices != 3:
        arr = arr.T
    if arr.shape != (num_vertices, 3):
        raise ValueError(f"{name}: expected vertices of shape ({num_vertices}, 3) or (3, {num_vertices}), got {arr.shape}")
    if not np.isfinite(arr).all():
        raise ValueError(f"{name}: vertices contain NaN or inf")
    return np.ascontiguousarray(arr)


def encode_meshes(dm: DeformationModel, vertices: np.ndarray, batch_size: int = 16) -> np.ndarray:
    """DRs of meshes: ``(N, V, 3)`` -> ``(N, V, 9)`` float64, encoded in chunks to bound memory."""
    out = np.empty((len(vertices), vertices.shape[1], 9))
    for k in range(0, len(vertices), batch_size):
        x = torch.as_tensor(vertices[k : k + batch_size], dtype=torch.float64)
        out[k : k + batch_size] = dm.encode(x).numpy()
    return out


def _dm_settings(dm: DeformationModel) -> dict:
    return {
        "class": type(dm).__name__,
        "normal_weight": getattr(dm, "normal_weight", None),
        "max_condition": getattr(dm, "max_condition", None),
    }


def _cache_file(key: str, cache_dir) -> Path:
    root = Path(cache_dir).expanduser() if cache_dir is not None else user_cache_root() / "reference_sets"
    return root / f"refset_{key}.npz"


def reference_set_from_meshes(
    meshes: Sequence | np.ndarray,
    template: Template,
    *,
    names: Sequence[str] | None = None,
    dm: DeformationModel | None = None,
    cache: bool = True,
    cache_dir: str | os.PathLike | None = None,
) -> ReferenceSet:
    """A reference set from meshes on the template's topology.

    Args:
        meshes: ``(n, V, 3)`` array, or a sequence of arrays ``(V, 3)`` / ``(3, V)`` or ``.npy`` /
            ``.obj`` paths.
        template: the reference mesh (``V`` vertices).
        names: optional n labels (default: file stems or ``mesh000``...).
        dm: the DeformationModel of ``template`` (built when None).
        cache: read / write the DRs in the cache (keyed by their content).
        cache_dir: cache folder (default ``$CARIFACE_CACHE/reference_sets``).
    Returns:
        ReferenceSet with ``dr`` ``(n, V, 9)``.
    """
    nv = template.num_vertices
    items = list(meshes) if not isinstance(meshes, np.ndarray) or meshes.ndim == 3 else None
    if items is None or len(items) == 0:
        raise ValueError(f"meshes: expected a non-empty (n, {nv}, 3) array or list of meshes")
    if names is None:
        names = [Path(m).stem if isinstance(m, (str, os.PathLike)) else f"mesh{k:03d}" for k, m in enumerate(items)]
    names = [str(x) for x in names]
    if len(names) != len(items):
        raise ValueError(f"names: expected {len(items)} labels, got {len(names)}")
    verts = np.stack([load_vertices(m, nv, f"meshes[{k}]") for k, m in enumerate(items)])
    dm = DeformationModel(template) if dm is None else dm
    key = (
        ContentHash(_VERSION)
        .array(np.asarray(template.vertices, dtype=np.float64))
        .array(np.asarray(template.faces, dtype=np.int64))
        .array(verts)
        .settings(_dm_settings(dm))
    )
    edges = getattr(dm, "edges", None)
    if edges is not None:  # the cotangent clamp changes the weights, hence the DRs
        key = key.array(np.asarray(edges.weight, dtype=np.float64))
    key = key.hexdigest()
    path = _cache_file(key, cache_dir)
    if cache and path.is_file():
        z = load_npz(path)
        if z["dr"].shape == (len(items), nv, 9):
            return ReferenceSet(template, z["dr"], [str(x) for x in z["names"]], key, path)
    dr = encode_meshes(dm, verts)
    if cache:
        atomic_save_npz(path, dr=dr, names=np.array(names))
    return ReferenceSet(template, dr, names, key, None)


def builtin_reference_meshes(
    face_model=None,
    *,
    sigma: float = 3.0,
    exp_sigma: float = 3.0,
    num_random: int = 0,
    random_sigma: float = 2.0,
    seed: int = 0,
) -> tuple[np.ndarray, list[str], Template]:
    """Deformed meshes of the built-in face model, far from the mean.

    Every identity direction at ``+-sigma`` std and every expression direction at
    ``+-exp_sigma`` std (2 * (40 + 10) = 100 meshes), then ``num_random`` faces with all
    coefficients ``~ N(0, random_sigma^2)``.

    Returns:
        ``vertices`` ``(n, V, 3)`` float64, template units; ``names`` (n,); the template.
    """
    if face_model is None:
        face_model = load_face_model()
    fm = face_model
    nid, nex = len(fm.id_std), len(fm.exp_std)
    coefs, names = [], []
    for k in range(nid):
        for sgn in (1.0, -1.0):
            c = np.zeros(nid + nex)
            c[k] = sgn * sigma
            coefs.append(c)
            names.append(f"id{k:02d}{sgn * sigma:+.1f}")
    for k in range(nex):
        for sgn in (1.0, -1.0):
            c = np.zeros(nid + nex)
            c[nid + k] = sgn * exp_sigma
            coefs.append(c)
            names.append(f"exp{k:02d}{sgn * exp_sigma:+.1f}")
    rng = np.random.default_rng(seed)
    for k in range(num_random):
        coefs.append(rng.standard_normal(nid + nex) * random_sigma)
        names.append(f"random{k:03d}")
    c = np.stack(coefs)
    return fm.compose(c[:, :nid], c[:, nid:]), names, fm.template


def builtin_reference_set(
    face_model=None,
    *,
    sigma: float = 3.0,
    exp_sigma: float = 3.0,
    num_random: int = 0,
    random_sigma: float = 2.0,
    seed: int = 0,
    dm: DeformationModel | None = None,
    cache: bool = True,
    cache_dir: str | os.PathLike | None = None,
) -> ReferenceSet:
    """The paper's reference set rebuilt on the built-in face model (n = 100 by default).

    See :func:`builtin_reference_meshes` for the meshes and :func:`reference_set_from_meshes`
    for caching. ``face_model`` defaults to ``cariface.assets.load_face_model()``.
    """
    verts, names, tpl = builtin_reference_meshes(
        face_model, sigma=sigma, exp_sigma=exp_sigma, num_random=num_random, random_sigma=random_sigma, seed=seed
    )
    return reference_set_from_meshes(verts, tpl, names=names, dm=dm, cache=cache, cache_dir=cache_dir)
