"""Table 3 of the paper on data whose true meshes are known: fit each model to the landmarks, score it.

    python -m cariface.fit.table3 root=DIR [num=40] [split=test] [network=RUN_DIR] [out=table3.md]

(Hydra, ``conf/table3.yaml``; ``--help`` lists the options, e.g.
``models=[linear_id,linear_id_exp,dr,dr_pca]``, ``batch_size=8``, ``max_iter=20``.)

``DIR`` is a release-layout folder with vertex files (a ``cariface.synth``
set: synthetic caricatures, so the true mesh of every image is known). For
each model (``linear_id`` 3DMM-like, ``linear_id_exp`` FaceWarehouse-like,
``dr`` the paper's space) the same ``num`` images (evenly spread over the
split) are fitted with :func:`cariface.fit.solver.fit_landmarks` and the
table gives, per model:

* landmark error after fitting: mean squared point distance (px^2, image
  pixels), mean point distance (px) and the same divided by the landmark box
  diagonal (``nme_diag``, %, comparable with the network's test figure);
* seconds per face (wall clock of the batched fit, this machine), CPU seconds per face
  (``time.process_time``, all threads, fit plus whole-mesh decoding: the steadier figure on
  a shared machine) and the model's set-up seconds apart;
* vertex error against the true mesh: RMSE after the best similarity
  alignment (rotation, translation, scale: the weak-perspective fit cannot
  know the mesh's absolute size), template units and % of the true mesh's
  bounding-box diagonal.

``network=RUN_DIR`` adds the trained network's row from that run's
``metrics.json`` (it sees the image, never the landmarks; its landmark error is
on its own test crops and its vertex error is unaligned, so the row is labelled).
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import hydra
import numpy as np
import torch
from omegaconf import DictConfig

from cariface.assets import load_face_model
from cariface.data.formats import read_release, read_vertices
from cariface.eval.metrics import landmark_errors
from cariface.fit.dataset import build_model
from cariface.fit.solver import fit_landmarks
from cariface.utils.files import atomic_write_text

__all__ = ["aligned_vertex_rmse", "table3"]


def aligned_vertex_rmse(pred: np.ndarray, true: np.ndarray) -> np.ndarray:
    """RMSE after the best similarity transform of ``pred`` onto ``true`` (Umeyama): (B,V,3),(B,V,3) -> (B,)."""
    out = np.empty(len(pred))
    for i, (p, q) in enumerate(zip(np.asarray(pred, np.float64), np.asarray(true, np.float64))):
        p0, q0 = p - p.mean(0), q - q.mean(0)
        u, s, vt = np.linalg.svd(q0.T @ p0)
        d = np.sign(np.linalg.det(u @ vt))
        s[-1] *= d
        u[:, -1] *= d
        rot = u @ vt
        scale = s.sum() / (p0 * p0).sum()
        out[i] = np.sqrt((((scale * p0 @ rot.T) - q0) ** 2).sum(1).mean())
    return out


def table3(data, num: int = 40, split: str = "test", models=("linear_id", "linear_id_exp", "dr"),
           batch_size: int = 8, fit_options: dict | None = None, network: str | None = None) -> tuple[str, list[dict]]:
    """Fit every model to the same images of ``data`` and tabulate (module docstring).

    Returns:
        (markdown table, rows) with one dict per model (and the network when given).
    """
    recs = [r for r in read_release(data, split)[0] if r.vertex_path is not None]
    if not recs:
        raise ValueError(f"{data}: the {split} split lists no vertex files; Table 3 needs the true meshes")
    pick = np.unique(np.linspace(0, len(recs) - 1, min(int(num), len(recs))).round().astype(int))
    recs = [recs[i] for i in pick]
    target = np.stack([r.landmarks for r in recs])
    true = np.stack([read_vertices(r.vertex_path) for r in recs])
    fm = load_face_model()
    if true.shape[1] != fm.template.num_vertices:
        raise ValueError(f"{data}: meshes have {true.shape[1]} vertices, the built-in template "
                         f"{fm.template.num_vertices}: fitting needs data on the built-in template")
    rows = []
    for name in models:
        start = time.perf_counter()
        model = build_model(name, fm)
        setup = time.perf_counter() - start
        preds, verts, secs = [], [], 0.0
        cpu0 = time.process_time()
        for k in range(0, len(recs), batch_size):
            res = fit_landmarks(model, torch.as_tensor(target[k : k + batch_size]), fm.template, **(fit_options or {}))
            secs += res.seconds
            preds.append(res.landmarks.numpy())
            verts.append(model.vertices(res.theta).detach().numpy())
        cpu = time.process_time() - cpu0  # includes decoding the whole meshes for the vertex error
        pred, vert = np.concatenate(preds), np.concatenate(verts)
        errs = landmark_errors(pred, target)
        sq = ((pred - target) ** 2).sum(-1).mean(-1)
        v_rmse = aligned_vertex_rmse(vert, true)
        diag = np.linalg.norm(true.max(1) - true.min(1), axis=1)
        rows.append({"method": name, "images": len(recs), "landmark_mse_px2": float(sq.mean()),
                     "mean_px": float(errs["mean_px"].mean()), "nme_diag_pct": 100 * float(errs["nme_diag"].mean()),
                     "s_per_face": secs / len(recs), "cpu_s_per_face": cpu / len(recs), "setup_s": setup, "vertex_rmse": float(v_rmse.mean()),
                     "vertex_rmse_pct_diag": 100 * float((v_rmse / diag).mean())})
    if network:
        m = json.loads((Path(network) / "metrics.json").read_text())
        rows.append({"method": "network (image only; own test crops, unaligned vertices)",
                     "images": int(m.get("test/num_images", 0)), "landmark_mse_px2": float("nan"),
                     "mean_px": m.get("test/mean_px", float("nan")),
                     "nme_diag_pct": 100 * m.get("test/nme_diag", float("nan")),
                     "s_per_face": m.get("test/ms_per_image", float("nan")) / 1000.0, "cpu_s_per_face": float("nan"),
                     "setup_s": float("nan"),
                     "vertex_rmse": m.get("test/vertex_rmse", float("nan")), "vertex_rmse_pct_diag": float("nan")})
    head = ("| method | images | landmark MSE (px^2) | mean error (px) | NME diag (%) | s / face | CPU s / face | "
            "set-up s | vertex RMSE (aligned, template units) | vertex RMSE (% diag) |\n"
            "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|\n")
    body = "".join(
        f"| {r['method']} | {r['images']} | {r['landmark_mse_px2']:.3f} | {r['mean_px']:.3f} | {r['nme_diag_pct']:.2f} | "
        f"{r['s_per_face']:.3f} | {r['cpu_s_per_face']:.3f} | {r['setup_s']:.2f} | {r['vertex_rmse']:.4f} | "
        f"{r['vertex_rmse_pct_diag']:.2f} |\n" for r in rows)
    return head + body, rows


def run(cfg: DictConfig) -> list[dict]:
    """:func:`table3` with the config's options; prints the table (and writes it to ``cfg.out`` when set)."""
    md, rows = table3(cfg.root, int(cfg.num), str(cfg.split), tuple(str(m) for m in cfg.models), int(cfg.batch_size),
                      {"max_iter": int(cfg.max_iter)}, cfg.network)
    print(md)
    if cfg.out:
        atomic_write_text(cfg.out, md)
    return rows


@hydra.main(config_path="../conf", config_name="table3", version_base="1.3")
def main(cfg: DictConfig) -> None:
    run(cfg)


if __name__ == "__main__":
    main()
