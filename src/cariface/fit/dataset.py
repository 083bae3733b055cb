"""A landmark-only dataset (Caricature-Data layout) -> the release layout, by fitting a 3D model.

``build_model(name, face_model, dm=None)`` gives one of the fitting models
(``dr``, ``linear_id``, ``linear_id_exp``). ``fit_folder(root, out, ...)`` fits
every image's 68 landmarks and writes, under ``out``::

    images/NAME.EXT          a copy of each image (NAME = its relative path, '/' -> '__')
    landmarks/NAME.npy       its 68 landmarks (68, 2) pixels, as given
    vertices/NAME.npy        the fitted mesh (3, V), centred, template units (release format)
    fits/NAME.npz            theta, pose, landmark ids, rmse_px, iterations, seconds (the resume marker)
    template/                the template the meshes live on (``data.template: dataset``)
    train_*.txt, test_*.txt  the release list files (the Caricature-Data train / test split)
    fit_residuals.csv        one row per image: split, model, rmse_px, iterations, seconds

so that ``python -m cariface.train data=release data.root=OUT`` trains on it.
A fit is committed by its ``fits/NAME.npz``, written atomically after the
mesh; a rerun skips committed images (resumable), and the lists and the CSV are
rebuilt from what is committed.
"""

from __future__ import annotations

import csv
import io
import shutil
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from cariface.assets import load_face_model
from cariface.data.formats import read_caricature_data, read_image, write_landmarks, write_release_lists, write_vertices
from cariface.geometry import DeformationModel
from cariface.geometry.template import write_template_folder
from cariface.space.reference_set import builtin_reference_set
from cariface.utils.cache import load_npz
from cariface.utils.files import atomic_save_npz, atomic_write_text

from .models import DRPCAShapeModel, DRShapeModel, face_model_linear
from .solver import fit_landmarks

MODELS = ("dr", "dr_pca", "linear_id", "linear_id_exp")
DR_PCA_COMPONENTS = 40
"""Components of the ``dr_pca`` model: the DR PCA of the built-in reference set (docs/fitting.md)."""


def build_model(name: str, face_model, dm=None, reference: dict | None = None):
    """The fitting model ``name`` on the built-in face model.

    Args:
        name: "dr" (Eq. 4 over the built-in reference set), "dr_pca" (the first ``DR_PCA_COMPONENTS``
            DR PCA components of that set: fewer unknowns, but it fits exaggerated faces worse, see
            docs/fitting.md), "linear_id" (identity basis, 3DMM-like) or "linear_id_exp" (identity +
            expression, FaceWarehouse-like).
        face_model: ``cariface.assets.load_face_model()``.
        dm: its DeformationModel (built when None; DR only).
        reference: ``builtin_reference_set`` keyword options (DR only).
    """
    if name == "linear_id":
        return face_model_linear(face_model, expression=False)
    if name == "linear_id_exp":
        return face_model_linear(face_model, expression=True)
    if name in ("dr", "dr_pca"):
        dm = DeformationModel(face_model.template) if dm is None else dm
        ref = builtin_reference_set(face_model, dm=dm, **(reference or {}))
        if name == "dr":
            return DRShapeModel(ref.dr, dm, template=face_model.template, name="dr")
        return DRPCAShapeModel(ref.dr, dm, k=DR_PCA_COMPONENTS, template=face_model.template, name="dr_pca")
    raise ValueError(f"fit model must be one of {', '.join(MODELS)}, got {name!r}")


def _safe_name(name: str) -> str:
    return Path(name).with_suffix("").as_posix().replace("/", "__")


def _fit_file(out: Path, stem: str) -> Path:
    return out / "fits" / f"{stem}.npz"


def _committed(out: Path, stem: str, model_name: str) -> bool:
    """True when ``stem`` was already fitted with ``model_name`` (another model's fit is redone)."""
    path = _fit_file(out, stem)
    return path.is_file() and str(load_npz(path)["model"]) == model_name


def fit_folder(
    root,
    out,
    model_name: str = "dr",
    *,
    face_model=None,
    batch_size: int = 8,
    test_fraction: float = 0.2,
    test_list=None,
    on_bad_sample: str = "error",
    progress: bool = True,
    fit_options: dict | None = None,
    reference: dict | None = None,
) -> dict:
    """Fit every image of a Caricature-Data folder and write the release layout (module docstring).

    Args:
        root: the Caricature-Data folder (images with same-stem ``.txt`` landmark files).
        out: output folder (created; a rerun resumes).
        model_name: see :func:`build_model`.
        face_model: the built-in face model (loaded when None).
        batch_size: images fitted together.
        test_fraction, test_list, on_bad_sample: the Caricature-Data split (``read_caricature_data``).
        progress: tqdm progress bar.
        fit_options: keyword options of :func:`cariface.fit.solver.fit_landmarks`.
        reference: DR reference set options.
    Returns:
        dict with ``fitted`` (this call), ``skipped_existing``, ``bad`` ("name: reason"), ``train``, ``test``.
    """
    if model_name not in MODELS:
        raise ValueError(f"fit model must be one of {', '.join(MODELS)}, got {model_name!r}")
    root, out = Path(root), Path(out)
    splits = {}
    bad: list[str] = []
    for split in ("train", "test"):
        recs, skipped = read_caricature_data(root, split, test_fraction, test_list, on_bad_sample)
        splits[split] = recs
        bad += skipped
    for sub in ("images", "landmarks", "vertices", "fits"):
        (out / sub).mkdir(parents=True, exist_ok=True)
    if face_model is None:
        face_model = load_face_model()
    tpl = face_model.template
    write_template_folder(tpl, out / "template")
    todo = [(s, r) for s in ("train", "test") for r in splits[s] if not _committed(out, _safe_name(r.name), model_name)]
    done_before = sum(len(v) for v in splits.values()) - len(todo)
    bar = None
    if progress and todo:
        bar = tqdm(total=len(todo), desc=f"fit {model_name}", unit="face")
    model = build_model(model_name, face_model, reference=reference) if todo else None
    for k in range(0, len(todo), max(1, int(batch_size))):
        chunk = todo[k : k + batch_size]
        target = torch.as_tensor(np.stack([r.landmarks for _, r in chunk]), dtype=torch.float64)
        res = fit_landmarks(model, target, tpl, **(fit_options or {}))
        verts = model.vertices(res.theta)
        verts = (verts - verts.mean(1, keepdim=True)).detach().numpy()
        per_face = res.seconds / len(chunk)
        for i, (_, rec) in enumerate(chunk):
            stem = _safe_name(rec.name)
            read_image(rec.image_path)  # a corrupt image fails here, named, before anything is committed
            shutil.copyfile(rec.image_path, out / "images" / f"{stem}{Path(rec.name).suffix.lower()}")
            write_landmarks(out / "landmarks" / f"{stem}.npy", rec.landmarks)
            write_vertices(out / "vertices" / f"{stem}.npy", verts[i])
            atomic_save_npz(_fit_file(out, stem), theta=res.theta[i].numpy(), pose=res.pose[i].numpy(),
                            landmark_ids=res.landmark_ids[i].numpy(), rmse_px=np.float64(res.rmse_px[i]),
                            iterations=np.int64(res.iterations[i]), seconds=np.float64(per_face),
                            model=np.array(model_name))
        if bar is not None:
            bar.update(len(chunk))
    if bar is not None:
        bar.close()
    _write_lists_and_csv(out, splits)
    return {"fitted": len(todo), "skipped_existing": done_before, "bad": bad,
            "train": len(splits["train"]), "test": len(splits["test"])}


def _write_lists_and_csv(out: Path, splits: dict) -> None:
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(["name", "split", "model", "rmse_px", "iterations", "seconds"])
    for split, recs in splits.items():
        imgs, lms, verts = [], [], []
        for rec in recs:
            stem = _safe_name(rec.name)
            fit = _fit_file(out, stem)
            if not fit.is_file():
                continue
            z = load_npz(fit)
            imgs.append(f"images/{stem}{Path(rec.name).suffix.lower()}")
            lms.append(f"landmarks/{stem}.npy")
            verts.append(f"vertices/{stem}.npy")
            writer.writerow([rec.name, split, str(z["model"]), repr(float(z["rmse_px"])), int(z["iterations"]),
                             repr(float(z["seconds"]))])
        write_release_lists(out, split, imgs, lms, verts)
    atomic_write_text(out / "fit_residuals.csv", buf.getvalue())
