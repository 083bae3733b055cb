"""A model's meshes on a real set, scored against the set's 3D references (:mod:`cariface.eval.mesh3d`).

A real Caricature-Data folder may hold an ``alive/`` sub-folder of reference meshes
(``N.obj`` for picture ``N.jpg``, with the two landmark-map files): the development
caricatures do. :class:`MeshScorer` reads it once, scores the template's mean shape
against every reference once, and then scores each batch of predicted meshes; the
real-transfer callback, the test report, ``cariface.evaluate`` and
``benchmarks/score_mesh3d.py`` use it. A picture without a reference is counted as
skipped, never an error.

Also here: :func:`resolve_folder`, how the commands and the callbacks find a folder
named relative to the repository (``../shared/...``) whatever the working directory.
"""

from __future__ import annotations

import logging
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from cariface.eval.mesh3d import MeshScore, mesh_figures, read_references, score_mesh
from cariface.inference.consistency import resolve_mesh_fit

log = logging.getLogger(__name__)

REFERENCE_SUBFOLDER = "alive"
"""The sub-folder of a real set that holds its reference meshes."""


def repository_root() -> Path | None:
    """The checkout the package runs from (the folder with ``pyproject.toml`` above ``src/cariface``), or None
    for an installed copy."""
    root = Path(__file__).resolve().parents[3]
    return root if (root / "pyproject.toml").is_file() and (root / "src" / "cariface").is_dir() else None


def resolve_folder(folder: str | os.PathLike | None) -> Path | None:
    """Where a configured folder is.

    An absolute path (``~`` expanded) is taken as it is. A relative one is looked up, in
    order, in the current directory and in the repository's root (:func:`repository_root`),
    so the default ``../shared/reference/caricature_data_dev`` finds the workspace's shared
    folder beside the checkout whether a command runs from the checkout, a run folder or
    anywhere else. The first that exists is returned; if none does, the path under the
    current directory (for the caller's "not found" message). None stays None.
    """
    if folder is None or str(folder) == "":
        return None
    p = Path(folder).expanduser()
    if p.is_absolute():
        return p
    candidates = [Path.cwd() / p]
    root = repository_root()
    if root is not None:
        candidates.append(root / p)
    return next((c for c in candidates if c.exists()), candidates[0])


def reference_folder(real_folder: str | os.PathLike | None, reference: str | os.PathLike | None = "auto"
                     ) -> Path | None:
    """The reference folder of a real set.

    Args:
        real_folder: the Caricature-Data folder (may be None when ``reference`` names a folder).
        reference: "auto": ``real_folder/alive`` when it exists, else None; None, "" or "off": None;
            anything else: that folder (:func:`resolve_folder`), which must exist.
    Raises:
        FileNotFoundError: a named reference folder that does not exist.
    """
    if reference is None or str(reference) in ("", "off", "none", "None"):
        return None
    if str(reference) == "auto":
        if real_folder is None:
            return None
        p = Path(real_folder) / REFERENCE_SUBFOLDER
        return p if p.is_dir() and any(p.glob("*.obj")) else None
    p = resolve_folder(reference)
    if p is None or not p.is_dir():
        raise FileNotFoundError(f"mesh reference folder {reference} not found (looked for {p})")
    return p


def reference_key(name: str) -> str:
    """The reference stem of a sample name: ``"12.jpg" -> "12"``, ``"sub/3.png" -> "sub/3"``."""
    return Path(str(name)).with_suffix("").as_posix()


@dataclass(frozen=True)
class MeshRow:
    """One scored picture: its sample name, our mesh's score and the mean shape's."""

    name: str
    ours: MeshScore
    mean_shape: MeshScore


class MeshScorer:
    """The references of one folder, read once, and the mean shape scored against each, once per template.

    Args:
        folder: the reference folder (:mod:`cariface.eval.mesh3d` describes its files).
    Raises:
        FileNotFoundError / ValueError: a missing or malformed folder (the message names the file).
    """

    def __init__(self, folder: str | os.PathLike):
        self.folder = Path(folder)
        self.references = read_references(self.folder)
        self._mean: dict[tuple, dict[str, MeshScore]] = {}

    def has(self, name: str) -> bool:
        """Whether sample ``name`` has a reference."""
        return reference_key(name) in self.references

    def mean_shape(self, vertices: np.ndarray, faces: np.ndarray, landmark_ids: np.ndarray) -> dict[str, MeshScore]:
        """The baseline's score against every reference: the template's own vertices (V, 3) and landmark
        ids (68,), cached by the template's arrays."""
        v = np.asarray(vertices, dtype=np.float64)
        ids = np.asarray(landmark_ids, dtype=np.int64)
        key = (v.shape, hash(v.tobytes()), hash(ids.tobytes()))
        if key not in self._mean:
            self._mean[key] = {n: score_mesh(v, faces, ids, r) for n, r in self.references.items()}
        return self._mean[key]

    def score(self, names: list[str], vertices: np.ndarray, landmark_ids: np.ndarray, faces: np.ndarray,
              template) -> tuple[list[MeshRow], int]:
        """Score predicted meshes against their references.

        Args:
            names: N sample names (``reference_key`` finds each one's reference).
            vertices: (N, V, 3) predicted meshes, template units (any pose).
            landmark_ids: (N, 68) each prediction's landmark vertex ids.
            faces: (F, 3) the template's triangles.
            template: the :class:`~cariface.geometry.template.Template` whose mean shape is the baseline.
        Returns:
            (rows of the pictures with a reference, in order; how many had none).
        """
        base = self.mean_shape(template.vertices, template.faces, template.landmarks)
        rows, skipped = [], 0
        for i, n in enumerate(names):
            key = reference_key(n)
            if key not in self.references:
                skipped += 1
                continue
            ours = score_mesh(vertices[i], faces, landmark_ids[i], self.references[key])
            rows.append(MeshRow(str(n), ours, base[key]))
        return rows, skipped


def rows_figures(rows: list[MeshRow], prefix: str, num_skipped: int = 0) -> dict[str, float]:
    """:func:`cariface.eval.mesh3d.mesh_figures` of scored rows."""
    return mesh_figures([r.ours for r in rows], [r.mean_shape for r in rows], prefix, num_skipped)


def rows_columns(rows: list[MeshRow]) -> dict[str, np.ndarray]:
    """Per-picture columns (``mesh_<key>``, ``mesh_<key>_mean_shape``) for a per-image CSV."""
    cols: dict[str, np.ndarray] = {}
    for key in ("lm3d", "lm3d_all", "surface", "scale"):
        cols[f"mesh_{key}"] = np.array([getattr(r.ours, key) for r in rows], dtype=np.float64)
        cols[f"mesh_{key}_mean_shape"] = np.array([getattr(r.mean_shape, key) for r in rows], dtype=np.float64)
    return cols


def _network(model):
    """The object with the label-free inference call: ``model.net`` (a training module), the model itself
    (a :class:`~cariface.model.network.CariFaceNet`), or None."""
    for cand in (getattr(model, "net", None), model):
        if cand is not None and callable(getattr(cand, "infer", None)):
            return cand
    return None


def can_give_meshes(model) -> bool:
    """Whether ``model`` predicts meshes (the ERT row of Table 2 has none)."""
    if getattr(model, "template", None) is None:
        return False
    net = _network(model)
    if net is not None:
        return bool(getattr(net, "gives_mesh", True))  # L-PCA's "mesh" is its 68 landmarks
    return callable(getattr(model, "eval_landmarks", None))


def predict_meshes(model, images, batch_size: int = 16, mesh_fit="fit") -> tuple[np.ndarray, np.ndarray]:
    """The model's label-free meshes of prepared crops, as ``predict`` writes them.

    Args:
        model: a mesh network or the training module around one, in eval mode; its label-free
            inference call (the path of validation and Predictor) gives the meshes.
        images: (N, 3, S, S) normalised crops (torch).
        batch_size: crops per forward pass.
        mesh_fit: the Predictor's mesh consistency step ("fit", the default, with the settings of
            the module's ``predict_mesh_fit`` when it has one, or "network" / None for the raw
            network mesh; :func:`cariface.inference.consistency.resolve_mesh_fit`).
    Returns:
        ((N, V, 3) float64 vertices, template units, canonical frame (pose removed);
        (N, 68) int64 landmark vertex ids, the contour from the model's label-free rule or the fit's).
    """
    net = _network(model)
    device = next(model.parameters()).device
    # the fit settings the recipe recommends (model.predict_mesh_fit), as the Predictor reads them
    settings = dict(getattr(model, "hparams", None) or {}).get("predict_mesh_fit")
    step = resolve_mesh_fit(mesh_fit, net, settings) if net is not None else None
    verts, ids = [], []
    with torch.no_grad():
        for i in range(0, len(images), batch_size):
            x = images[i:i + batch_size].to(device)
            if net is not None:
                out = net.infer(x, mesh=True)
                if step is not None:
                    out = step(net, x, out)
                v, lid = out.vertices, out.landmark_ids
            else:  # a module with the older call
                out, _ = model.eval_landmarks(x)
                v, lid = out["vertices"], out["landmark_ids"]
            verts.append(v.double().cpu().numpy())
            ids.append(lid.cpu().numpy().astype(np.int64))
    if not verts:
        return np.zeros((0, 0, 3)), np.zeros((0, 68), dtype=np.int64)
    return np.concatenate(verts), np.concatenate(ids)


def summary_line(metrics: dict, prefix: str = "test/") -> str | None:
    """One line of a run summary for the ``<prefix>mesh_*`` figures, or None when there are none."""
    if f"{prefix}mesh_lm3d" not in metrics:
        return None
    n = int(metrics[f"{prefix}mesh_num_images"])
    return (f"  {prefix.rstrip('/')} 3D vs reference meshes ({n} pictures, outer-eye-corner units): landmarks "
            f"{100 * metrics[f'{prefix}mesh_lm3d']:.1f} % (mean shape {100 * metrics[f'{prefix}mesh_lm3d_mean_shape']:.1f} %), "
            f"surface {100 * metrics[f'{prefix}mesh_surface']:.1f} % "
            f"(mean shape {100 * metrics[f'{prefix}mesh_surface_mean_shape']:.1f} %), closer than the mean shape "
            f"on {int(metrics[f'{prefix}mesh_closer_than_mean'])} of {n}")
