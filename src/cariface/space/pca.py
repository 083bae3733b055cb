"""PCA of deformation representations (DRs): the decoder's last layer and the DR-PCA baseline.

The paper runs PCA over the DRs of its training caricatures (each one the DR of
its Eq. 5 fit, see :mod:`cariface.space.reference_weights`); the first 500 components
initialise the decoder's last layer and the first 210 make the DR-PCA baseline.
Here the DRs can also come straight from encoding the meshes
(``source="encoded"``).

A DR ``(V, 9)`` is flattened vertex-major to ``(9V,)`` (``dr.reshape(N, -1)``).
Everything is float64; no ``9V x 9V`` matrix is ever formed (SVD of the centred
``N x 9V`` data, or the ``N x N`` Gram matrix when N is large).
"""

from __future__ import annotations

import json
import logging
import os
import warnings
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import torch

from cariface.assets import load_face_model
from cariface.geometry import DeformationModel, Template
from cariface.utils.cache import ContentHash, load_npz, user_cache_root
from cariface.utils.files import atomic_save_npz, file_lock

from .reference_set import builtin_reference_set, encode_meshes, load_vertices
from .reference_weights import CombinationBasis, RingData, fit_meshes

__all__ = ["DRPCA", "dataset_vertex_files", "drpca_representation", "load_or_build_pca"]

log = logging.getLogger(__name__)

_VERSION = "drpca-v1"
_SVD_MAX_SAMPLES = 2048  # above this the N x N Gram route needs less memory than LAPACK's SVD


def _as_numpy(x) -> tuple[np.ndarray, bool]:
    if isinstance(x, torch.Tensor):
        return x.detach().cpu().numpy().astype(np.float64, copy=False), True
    return np.asarray(x, dtype=np.float64), False


class DRPCA:
    """Principal components of DR vectors.

    Attributes (after :meth:`fit` or :meth:`load`):
        mean: ``(9V,)`` float64 mean DR.
        components: ``(k, 9V)`` float64 orthonormal rows, by decreasing variance.
        explained_variance: ``(k,)`` variance along each component (``/(N - 1)``).
        explained_variance_ratio: ``(k,)`` fraction of the total variance; sums to 1 when
            ``k`` is the full rank of the centred data.
        n_samples: N used in the fit. total_variance: sum of all per-coordinate variances.
        source: the cache file the basis was read from, or None.
        meta: dict of settings stored alongside (JSON-able).

    Args:
        n_components: most components kept (None: the full rank, at most ``N - 1``).
    """

    def __init__(self, n_components: int | None = None) -> None:
        if n_components is not None and int(n_components) < 1:
            raise ValueError(f"n_components must be >= 1 or None, got {n_components}")
        self.requested = None if n_components is None else int(n_components)
        self.mean: np.ndarray | None = None
        self.components: np.ndarray | None = None
        self.explained_variance: np.ndarray | None = None
        self.explained_variance_ratio: np.ndarray | None = None
        self.singular_values: np.ndarray | None = None
        self.n_samples = 0
        self.total_variance = 0.0
        self.source: Path | None = None
        self.meta: dict = {}

    # ------------------------------------------------------------------ fit
    @property
    def n_components(self) -> int:
        """Number of components held (may be fewer than requested: see :meth:`fit`)."""
        return 0 if self.components is None else int(self.components.shape[0])

    @property
    def num_vertices(self) -> int:
        return 0 if self.mean is None else int(self.mean.shape[0] // 9)

    def fit(self, dr) -> DRPCA:
        """Fit to DRs.

        Args:
            dr: ``(N, V, 9)`` or ``(N, 9V)`` float array or tensor.
        Returns:
            self. Holds ``min(n_components, rank)`` components, the rank of the centred data
            being at most ``N - 1``; a warning says so when that is fewer than requested.
        """
        x, _ = _as_numpy(dr)
        if x.ndim == 3:
            if x.shape[2] != 9:
                raise ValueError(f"dr must have shape (N, V, 9) or (N, 9V), got {x.shape}")
            x = x.reshape(x.shape[0], -1)
        if x.ndim != 2 or x.shape[1] % 9 != 0 or x.shape[0] < 1:
            raise ValueError(f"dr must have shape (N, V, 9) or (N, 9V) with N >= 1, got {x.shape}")
        if not np.isfinite(x).all():
            raise ValueError("dr contains NaN or inf")
        n, dim = x.shape
        mean = x.mean(0)
        xc = x - mean
        denom = max(n - 1, 1)
        total = float((xc * xc).sum() / denom)
        if n <= _SVD_MAX_SAMPLES:
            _, s, vt = np.linalg.svd(xc, full_matrices=False)
        else:
            # N x N Gram route: the 9V x 9V covariance is never formed.
            gram = xc @ xc.T
            evals, evecs = np.linalg.eigh(gram)
            order = np.argsort(evals)[::-1]
            s = np.sqrt(np.clip(evals[order], 0, None))
            keep = s > s[0] * 1e-7 if s.size and s[0] > 0 else np.zeros_like(s, dtype=bool)
            s = s[keep]
            vt = (evecs[:, order[keep]].T @ xc) / s[:, None]
        tol = (s[0] if s.size else 0.0) * max(n, dim) * np.finfo(np.float64).eps
        rank = int((s > tol).sum()) if s.size and s[0] > 0 else 0
        k = rank if self.requested is None else min(self.requested, rank)
        if self.requested is not None and k < self.requested:
            msg = (
                f"DRPCA: {k} components from {n} samples (rank of the centred data {rank}); "
                f"{self.requested} were requested - the caller pads the rest"
            )
            warnings.warn(msg, stacklevel=2)
            log.warning(msg)
        vt = vt[:k].copy()
        # Deterministic signs: the largest-magnitude entry of each component is positive.
        big = np.argmax(np.abs(vt), axis=1)
        vt *= np.sign(vt[np.arange(k), big])[:, None] if k else 1.0
        var = s[:k] ** 2 / denom
        self.mean, self.components = mean, vt
        self.singular_values = s[:k].copy()
        self.explained_variance = var
        self.explained_variance_ratio = var / total if total > 0 else np.zeros_like(var)
        self.n_samples, self.total_variance = n, total
        return self

    def _check_fitted(self) -> None:
        if self.mean is None:
            raise ValueError("DRPCA is not fitted: call fit() or DRPCA.load() first")

    # ------------------------------------------------------------ transform
    def transform(self, dr, n_components: int | None = None):
        """DRs -> PCA coefficients.

        Args:
            dr: ``(B, V, 9)`` or ``(B, 9V)`` array or tensor.
            n_components: use the first this many components (default all).
        Returns:
            ``(B, k)`` coefficients, a tensor (input dtype/device) if ``dr`` is one, else float64 array.
        """
        self._check_fitted()
        k = self.n_components if n_components is None else min(int(n_components), self.n_components)
        if isinstance(dr, torch.Tensor):
            flat = dr.reshape(dr.shape[0], -1)
            if flat.shape[1] != self.mean.shape[0]:
                raise ValueError(f"dr must have {self.num_vertices} vertices (9V = {self.mean.shape[0]}), got {tuple(dr.shape)}")
            mean = torch.as_tensor(self.mean, dtype=dr.dtype, device=dr.device)
            comp = torch.as_tensor(self.components[:k], dtype=dr.dtype, device=dr.device)
            return (flat - mean) @ comp.T
        x, _ = _as_numpy(dr)
        flat = x.reshape(x.shape[0], -1)
        if flat.shape[1] != self.mean.shape[0]:
            raise ValueError(f"dr must have {self.num_vertices} vertices (9V = {self.mean.shape[0]}), got {x.shape}")
        return (flat - self.mean) @ self.components[:k].T

    def inverse_transform(self, coefficients):
        """PCA coefficients -> DRs.

        Args:
            coefficients: ``(B, k')`` with ``k' <= n_components`` (the first ``k'`` components).
        Returns:
            ``(B, V, 9)`` DRs, a tensor if the input is one, else a float64 array.
        """
        self._check_fitted()
        k = coefficients.shape[-1]
        if coefficients.ndim != 2 or k > self.n_components:
            raise ValueError(f"coefficients must have shape (B, k <= {self.n_components}), got {tuple(coefficients.shape)}")
        if isinstance(coefficients, torch.Tensor):
            c = coefficients
            mean = torch.as_tensor(self.mean, dtype=c.dtype, device=c.device)
            comp = torch.as_tensor(self.components[:k], dtype=c.dtype, device=c.device)
            return (mean + c @ comp).reshape(c.shape[0], -1, 9)
        c, _ = _as_numpy(coefficients)
        return (self.mean + c @ self.components[:k]).reshape(c.shape[0], -1, 9)

    def project(self, dr, n_components: int | None = None):
        """Reconstruct DRs from their first ``n_components`` coefficients: ``(B, V, 9) -> (B, V, 9)``."""
        return self.inverse_transform(self.transform(dr, n_components))

    def n_components_for(self, fraction: float) -> int | None:
        """Smallest k whose cumulative explained-variance ratio reaches ``fraction`` (None: never)."""
        self._check_fitted()
        cum = np.cumsum(self.explained_variance_ratio)
        hit = np.nonzero(cum >= fraction - 1e-12)[0]
        return int(hit[0] + 1) if hit.size else None

    # ------------------------------------------------------------------ I/O
    def save(self, path: str | os.PathLike) -> Path:
        """Write the basis to ``path`` (.npz) atomically."""
        self._check_fitted()
        return atomic_save_npz(
            path,
            mean=self.mean,
            components=self.components,
            explained_variance=self.explained_variance,
            explained_variance_ratio=self.explained_variance_ratio,
            singular_values=self.singular_values,
            n_samples=np.int64(self.n_samples),
            total_variance=np.float64(self.total_variance),
            requested=np.int64(-1 if self.requested is None else self.requested),
            meta=np.array(json.dumps(self.meta, default=str)),
        )

    @classmethod
    def load(cls, path: str | os.PathLike) -> DRPCA:
        """Read a basis written by :meth:`save`."""
        z = load_npz(path)
        need = ("mean", "components", "explained_variance", "explained_variance_ratio")
        missing = [k for k in need if k not in z]
        if missing:
            raise ValueError(f"{path} is not a DRPCA file: it lacks {missing}")
        req = int(z.get("requested", -1))
        out = cls(None if req < 0 else req)
        out.mean, out.components = z["mean"], z["components"]
        out.explained_variance = z["explained_variance"]
        out.explained_variance_ratio = z["explained_variance_ratio"]
        out.singular_values = z.get("singular_values")
        out.n_samples = int(z.get("n_samples", 0))
        out.total_variance = float(z.get("total_variance", 0.0))
        out.meta = json.loads(str(z["meta"])) if "meta" in z else {}
        out.source = Path(path)
        return out


def dataset_vertex_files(dataset_dir: str | os.PathLike, split: str = "train") -> list[Path]:
    """Vertex files of a dataset in the CaricatureFace layout (``DIR/<split>_vertex.txt``).

    Paths in the list are relative to ``DIR`` (absolute ones are kept).
    Raises:
        FileNotFoundError: no list file, or a listed file is missing.
    """
    root = Path(dataset_dir)
    listing = root / f"{split}_vertex.txt"
    if not listing.is_file():
        raise FileNotFoundError(f"{listing} does not exist (expected the {split} vertex list of a dataset)")
    files = []
    for line in listing.read_text().splitlines():
        line = line.strip()
        if not line:
            continue
        p = Path(line)
        p = p if p.is_absolute() else root / p
        if not p.is_file():
            raise FileNotFoundError(f"{p} (listed in {listing}) does not exist")
        files.append(p)
    if not files:
        raise ValueError(f"{listing} lists no vertex files")
    return files


def _fitted_drs(verts: np.ndarray, reference, dm, work_dir: Path, chunk: int = 32) -> np.ndarray:
    """Eq. 5 DRs of ``verts`` (N, V, 3), chunk by chunk; finished chunks are kept in ``work_dir``."""
    basis = None
    out = np.empty((len(verts), verts.shape[1], 9))
    for k in range(0, len(verts), chunk):
        path = work_dir / f"chunk_{k // chunk:05d}.npz"
        if path.is_file():
            z = load_npz(path)
            if z["dr"].shape == (len(verts[k : k + chunk]), verts.shape[1], 9):
                out[k : k + chunk] = z["dr"]
                continue
        if basis is None:  # set up once, only when some chunk is left to fit
            basis = CombinationBasis(reference.dr_tensor(), RingData.from_model(dm))
        res = fit_meshes(verts[k : k + chunk], reference, dm, basis=basis)
        out[k : k + chunk] = res.dr.numpy()
        atomic_save_npz(path, dr=out[k : k + chunk], rmse=res.rmse.numpy())
    return out


def training_items(datamodule, max_meshes: int | None = None):
    """What a data module's DR PCA is built from: exactly the meshes the model trains on.

    Args:
        datamodule: anything with ``train_vertex_files()`` (the training split as the
            loader uses it: validation carved out, ``use_augmented`` applied) or
            ``train_meshes()`` (meshes in memory).
        max_meshes: at most this many, evenly spread over the split; None: all.
    Returns:
        the ``.npy`` paths of ``train_vertex_files()``, else the ``(N, V, 3)`` float64
        meshes of ``train_meshes()``.
    Raises:
        ValueError: the data module has neither method.
    """
    if hasattr(datamodule, "train_vertex_files"):
        items = list(datamodule.train_vertex_files())
    elif hasattr(datamodule, "train_meshes"):
        items = np.asarray(datamodule.train_meshes(), dtype=np.float64)
    else:
        raise ValueError(
            f"{type(datamodule).__name__} has neither train_vertex_files() nor train_meshes(): "
            "the DR PCA must be built from the training split"
        )
    if max_meshes is not None and len(items) > int(max_meshes):
        pick = np.linspace(0, len(items) - 1, int(max_meshes)).round().astype(int)
        items = items[pick] if isinstance(items, np.ndarray) else [items[i] for i in pick]
    return items


def load_or_build_pca(
    data,
    template: Template,
    n_components: int = 500,
    source: str = "encoded",
    cache_dir: str | os.PathLike | None = None,
    *,
    reference=None,
    dm: DeformationModel | None = None,
    split: str = "train",
) -> DRPCA:
    """The DR PCA of a training set, built once and then read from its cache.

    Args:
        data: a dataset folder in the CaricatureFace layout (``<split>_vertex.txt`` listing
            ``(3, V)`` .npy files), or a sequence of meshes (arrays ``(V, 3)`` / ``(3, V)``,
            .npy / .obj paths), or an ``(N, V, 3)`` array.
        template: the reference mesh (``V`` vertices).
        n_components: components wanted (fewer come back when ``N - 1`` is smaller: a
            warning says so and the caller pads).
        source: ``"encoded"`` (DR of each mesh) or ``"fitted"`` (DR of its Eq. 5 fit, as the
            paper; needs ``reference``, or the built-in reference set when the template is
            the built-in one).
        cache_dir: where ``pca_<hash>.npz`` lives (default ``DIR/cache`` for a dataset folder,
            else ``$CARIFACE_CACHE/pca``). The hash covers the vertex data (file bytes), the
            template and these settings.
        reference: a ``ReferenceSet`` for ``source="fitted"``.
        dm: the template's DeformationModel (built when None).
        split: list file prefix for a dataset folder.
    Returns:
        DRPCA with ``source`` set to the cache file when it was reused.
    """
    if source not in ("encoded", "fitted"):
        raise ValueError(f"source must be 'encoded' or 'fitted', got {source!r}")
    nv = template.num_vertices
    h = ContentHash(_VERSION).array(np.asarray(template.vertices, np.float64)).array(np.asarray(template.faces, np.int64))
    if isinstance(data, (str, os.PathLike)) and Path(data).is_dir():
        items: Sequence = dataset_vertex_files(data, split)
        default_dir = Path(data) / "cache"
    elif isinstance(data, (str, os.PathLike)):
        raise FileNotFoundError(f"dataset folder {data} does not exist")
    else:
        items = list(data) if not (isinstance(data, np.ndarray) and data.ndim == 3) else data
        default_dir = user_cache_root() / "pca"
        if len(items) == 0:
            raise ValueError("data: no meshes given")
    for it in items:
        if isinstance(it, (str, os.PathLike)):
            h.file(it)
        else:
            h.array(load_vertices(it, nv))
    dm = DeformationModel(template) if dm is None else dm
    if source == "fitted" and reference is None:
        fm = load_face_model()
        same = fm.template.vertices.shape == template.vertices.shape and np.allclose(fm.template.vertices, template.vertices)
        if not same:
            raise ValueError(
                "source='fitted' needs a reference set on this template (it is not the built-in one): "
                "pass reference=reference_set_from_meshes(meshes, template)"
            )
        reference = builtin_reference_set(fm, dm=dm)
    if source == "fitted" and reference.num_vertices != nv:
        raise ValueError(f"reference set has {reference.num_vertices} vertices, template {nv}")
    settings = {
        "n_components": int(n_components),
        "source": source,
        "reference": getattr(reference, "key", None) if source == "fitted" else None,
        "normal_weight": getattr(dm, "normal_weight", None),
    }
    edges = getattr(dm, "edges", None)
    if edges is not None:  # the cotangent clamp changes the weights, hence the DRs
        h.array(np.asarray(edges.weight, dtype=np.float64))
    # The fitted DRs do not depend on n_components: their resumable chunks get their own key.
    fit_key = h.copy().settings({**settings, "n_components": None}).hexdigest()
    key = h.settings(settings).hexdigest()
    folder = Path(cache_dir) if cache_dir is not None else default_dir
    path = folder / f"pca_{key}.npz"
    if not path.is_file():
        # one process builds, concurrent ones (DDP ranks) wait for it and then read its file
        with file_lock(folder / f"pca_{key}.lock"):
            if not path.is_file():
                verts = np.stack([load_vertices(it, nv, f"data[{k}]") for k, it in enumerate(items)])
                if source == "encoded":
                    dr = encode_meshes(dm, verts)
                else:
                    dr = _fitted_drs(verts, reference, dm, folder / f"fitted_{fit_key}")
                pca = DRPCA(n_components).fit(dr)
                pca.meta = {**settings, "num_meshes": len(verts), "key": key}
                pca.save(path)
                log.info("DR PCA with %d components saved to %s", pca.n_components, path)
                return pca
    pca = DRPCA.load(path)
    if pca.n_components < n_components:
        warnings.warn(f"DRPCA from {path}: {pca.n_components} of {n_components} components; the caller pads",
                      stacklevel=2)
    return pca


def drpca_representation(pca: DRPCA, dm: DeformationModel, vertices, n_components: int = 210) -> torch.Tensor:
    """DR-PCA representation error: a mesh's own DR projected on the first ``n_components`` components, decoded.

    This measures the basis (how well 210 components can hold a known mesh: it
    sees the ground truth), not a detector; the paper's DR-PCA *detector* row of
    Table 2 is ``cariface.model.baselines.modules.FixedDRPCAModule``
    (``+experiment=table2_drpca``).

    Args:
        pca: a fitted DRPCA on ``dm``'s template.
        dm: the template's DeformationModel.
        vertices: ``(B, V, 3)`` meshes, template units (array or tensor).
        n_components: components kept (the paper: 210).
    Returns:
        ``(B, V, 3)`` float64 centred vertices of the projected DR.
    """
    v = torch.as_tensor(np.asarray(vertices) if not isinstance(vertices, torch.Tensor) else vertices)
    v = v.detach().double().cpu()
    if v.ndim == 2:
        v = v[None]
    if v.ndim != 3 or v.shape[1:] != (pca.num_vertices, 3):
        raise ValueError(f"vertices must have shape (B, {pca.num_vertices}, 3), got {tuple(v.shape)}")
    dr = dm.encode(v)
    return dm.decode(pca.project(dr, n_components))

