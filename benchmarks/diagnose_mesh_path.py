"""Split the mesh path's landmark error into pose and shape, on a training run's test split.

    python benchmarks/diagnose_mesh_path.py RUN_DIR [CKPT]

RUN_DIR is a ``cariface.train`` run folder (its ``.hydra/config.yaml`` names the data; CKPT
defaults to its ``checkpoints/last.ckpt``). Five ways of placing 68 landmarks are scored
against the labels, per region, in inter-ocular NME (percent):

* A: the predicted mesh under the predicted pose (what the network's mesh path scores);
* B: the true mesh under the predicted pose (the pose's share of the error);
* C: the predicted mesh under the true pose (the shape's share, in the true frame);
* D: the predicted mesh under its own best pose (the shape alone: any frame offset removed);
* E: the true mesh under the true pose (the floor: the pose fit and the label-free contour rule);
* F: case A with the contour vertices the labels choose (the paper's training update at test: what
  a perfect contour choice on the predicted mesh would give);
* G: case A with the contour vertices the label-free rule picks on the *true* mesh under the
  predicted pose (whether the rule's choice on the predicted mesh is what loses, or the mesh's
  contour itself).

The "true pose" is the weak-perspective pose that best maps the true mesh's inner landmark
vertices onto the labelled inner landmarks (a least-squares fit, so its own error is E's);
the "best pose" of a predicted mesh is the same fit for that mesh. The contour always follows
the label-free rule of the network's ``eval_contour`` (no label chooses a vertex; the labels
only score, and fit the reference poses of B-E, which are diagnoses, never predictions).
Also prints the vertex RMSE before and after removing a rigid map or a similarity, and the
pose errors (scale ratio, rotation angle, landmark-centroid offset). Writes
RUN_DIR/diagnosis.json.
"""
from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import roma
import torch
from hydra.utils import instantiate
from omegaconf import OmegaConf

from cariface.geometry.camera import project
from cariface.model.checkpoint import load_network
from cariface.model.silhouette import gather_landmarks, update_landmark_ids
from cariface.utils.files import atomic_write_text

REGIONS = {"contour": range(0, 17), "brows": range(17, 27), "nose": range(27, 36), "eyes": range(36, 48),
           "mouth": range(48, 68), "inner": range(17, 68), "all": range(0, 68)}


def fit_pose(points3d: torch.Tensor, target: torch.Tensor, pose0: torch.Tensor, steps: int = 60) -> torch.Tensor:
    """Weak-perspective pose (B,6) minimising the squared pixel error of project(points3d) to target (B,n,2)."""
    p = pose0.detach().clone().double().requires_grad_(True)
    opt = torch.optim.LBFGS([p], lr=1, max_iter=steps, line_search_fn="strong_wolfe")
    X, y = points3d.double(), target.double()

    def closure():
        opt.zero_grad()
        loss = (project(X, p) - y).square().sum()
        loss.backward()
        return loss

    opt.step(closure)
    return p.detach().to(points3d.dtype)


def similarity_rmse(a: np.ndarray, b: np.ndarray, scale: bool = True) -> float:
    """RMSE between (V,3) a and b after the best similarity (or rigid) map of a onto b."""
    am, bm = a - a.mean(0), b - b.mean(0)
    u, s, vt = np.linalg.svd(am.T @ bm)
    d = np.sign(np.linalg.det(u @ vt))
    D = np.diag([1, 1, d])
    R = u @ D @ vt
    c = (s * np.diag(D)).sum() / (am ** 2).sum() if scale else 1.0
    return float(np.sqrt(((c * am @ R - bm) ** 2).sum(1).mean()))


def main(run: str, ckpt: str | None = None) -> None:
    run_dir = Path(run)
    ckpt = ckpt or str(run_dir / "checkpoints" / "last.ckpt")
    cfg = OmegaConf.load(run_dir / ".hydra" / "config.yaml")
    model = load_network(ckpt).eval()
    dm = instantiate(cfg.data)
    if callable(getattr(dm, "use_template", None)):
        dm.use_template(model.template)
    dm.prepare_data()
    dm.setup("test")
    rows: dict[str, list] = {k: [] for k in ("A", "B", "C", "D", "E", "F", "G")}
    iods, vr, vr_sim, vr_rig, s_ratio, rot_err, t_err = [], [], [], [], [], [], []
    ids_fixed = model.landmark_ids
    inner = torch.arange(17, 68)

    def label_free_ids(vertices, pose):
        if model.visibility_contour:
            return update_landmark_ids(vertices, pose, model.landmark_ids, model.contour_candidates,
                                       mode="visibility", faces=model.faces)
        return model.landmark_ids.expand(vertices.shape[0], 68)

    def placed(vertices, ids, pose):
        return project(gather_landmarks(vertices, ids), pose).numpy()

    def label_free(vertices, pose):
        return placed(vertices, label_free_ids(vertices, pose), pose)
    with torch.no_grad():
        for batch in dm.test_dataloader():
            if "image" not in batch:
                continue
            gt = batch["landmarks"].float()
            gv = batch["vertices"].float()
            out = model(batch["image"])
            pv, pp = out["vertices"], out["pose"]
            B = gt.shape[0]
            # A: the mesh path as scored (label-free contour rule)
            rows["A"].append(label_free(pv, pp))
            # B: the true mesh under the predicted pose
            rows["B"].append(label_free(gv, pp))
            # the true pose: fitted to the true mesh's inner landmark vertices and the labels
            with torch.enable_grad():
                tp = fit_pose(gv[:, ids_fixed[inner]], gt[:, inner], pp)
                bp = fit_pose(pv[:, ids_fixed[inner]], gt[:, inner], pp)
            # C: predicted mesh, true pose; D: predicted mesh, its own best pose (shape alone)
            rows["C"].append(label_free(pv, tp))
            rows["D"].append(label_free(pv, bp))
            # E: true mesh, true pose (the floor: pose fit + label-free contour rule)
            rows["E"].append(label_free(gv, tp))
            # F: the labels choose the contour; G: the true mesh's label-free choice, on the predicted mesh
            by_label = update_landmark_ids(pv, pp, model.landmark_ids, model.contour_candidates, gt, mode="label")
            rows["F"].append(placed(pv, by_label, pp))
            rows["G"].append(placed(pv, label_free_ids(gv, pp), pp))
            g = gt.numpy()
            iods.append(np.linalg.norm(g[:, 36] - g[:, 45], axis=-1))
            for i in range(B):
                a, b = pv[i].double().numpy(), gv[i].double().numpy()
                vr.append(float(np.sqrt(((a - b) ** 2).sum(1).mean())))
                vr_sim.append(similarity_rmse(a, b, True))
                vr_rig.append(similarity_rmse(a, b, False))
            s_ratio.append((pp[:, 0] / tp[:, 0]).numpy())
            Rp = roma.rotvec_to_rotmat(pp[:, 1:4].double())
            Rt = roma.rotvec_to_rotmat(tp[:, 1:4].double())
            rot_err.append(np.degrees(roma.rotmat_geodesic_distance(Rp, Rt).numpy()))
            # translation compared where the template origin lands is not meaningful alone: use the
            # projected landmark centroid of the true mesh under both poses
            cp = project(gv[:, ids_fixed[inner]], pp).mean(1)
            ct = project(gv[:, ids_fixed[inner]], tp).mean(1)
            t_err.append((cp - ct).norm(dim=-1).numpy())
            gts = rows.setdefault("gt", [])
            gts.append(g)
    gt = np.concatenate(rows.pop("gt"))
    iod = np.concatenate(iods)
    res = {}
    names = {"A": "both predicted (as scored)", "B": "true mesh, predicted pose", "C": "predicted mesh, true pose",
             "D": "predicted mesh, its best pose (shape only)", "E": "true mesh, true pose (floor)",
             "F": "as A, contour chosen by the labels (diagnosis)",
             "G": "as A, contour ids the rule picks on the true mesh"}
    print(f"images: {len(gt)}")
    print("| case | " + " | ".join(REGIONS) + " |")
    print("| --- |" + " ---: |" * len(REGIONS))
    for key, parts in rows.items():
        pred = np.concatenate(parts)
        d = np.linalg.norm(pred - gt, axis=-1) / iod[:, None] * 100
        res[key] = {r: float(d[:, list(ix)].mean()) for r, ix in REGIONS.items()}
        print(f"| {names[key]} | " + " | ".join(f"{res[key][r]:.2f}" for r in REGIONS) + " |")
    res["vertex_rmse"] = float(np.mean(vr))
    res["vertex_rmse_similarity"] = float(np.mean(vr_sim))
    res["vertex_rmse_rigid"] = float(np.mean(vr_rig))
    s = np.concatenate(s_ratio)
    res["scale_ratio_median"] = float(np.median(s))
    res["scale_abs_log_err_mean"] = float(np.mean(np.abs(np.log(s))))
    res["rotation_err_deg_mean"] = float(np.mean(np.concatenate(rot_err)))
    res["centroid_err_px_mean"] = float(np.mean(np.concatenate(t_err)))
    res["centroid_err_iod_pct"] = float(np.mean(np.concatenate(t_err) / iod) * 100)
    for k in ("vertex_rmse", "vertex_rmse_similarity", "vertex_rmse_rigid", "scale_ratio_median",
              "scale_abs_log_err_mean", "rotation_err_deg_mean", "centroid_err_px_mean", "centroid_err_iod_pct"):
        print(f"{k}: {res[k]:.4f}")
    atomic_write_text(run_dir / "diagnosis.json", json.dumps(res, indent=1))


if __name__ == "__main__":
    main(*sys.argv[1:])
