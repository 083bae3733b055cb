"""Seconds per face of fitting each model to 68 landmarks, against the 1 s goal and Alive's 12.5 s.

    .venv/bin/python benchmarks/bench_landmark_fit.py [--faces 16] [--batch-size 8] [--threads 2] [--max-iter 20]

Targets: the 68 landmarks of exaggerated faces (built-in model coefficients at
2.5 std, DR scaled by 1.4, so partly outside every model's span) under random
poses (yaw/pitch/roll up to 0.4 rad), projected at about 200 px face size.
Every model fits the same targets with the silhouette update and its default
regulariser (cariface.fit.solver). Printed per model: set-up seconds (basis,
DR models: reference set, PCA and vertex operator), wall seconds per face of the
batched fit, CPU seconds per face (all threads; the honest figure on a loaded machine), its ratio to the linear identity model measured in the same run, to the
1 s goal and to Alive's 12.5 s, and the landmark RMSE after the fit.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch

GOAL_S = 1.0
ALIVE_S = 12.5


def targets(fm, dm, n: int, seed: int) -> torch.Tensor:
    from cariface.geometry.camera import euler_to_matrix, make_pose, project

    rng = np.random.default_rng(seed)
    faces = torch.as_tensor(fm.sample(rng, n, id_scale=2.5, exp_scale=2.0))
    dr = dm.encode(faces)
    ident = dm.identity_dr(1, dtype=torch.float64)
    verts = dm.decode(ident + 1.4 * (dr - ident))  # exaggerate beyond the linear span
    ang = torch.as_tensor(rng.uniform(-0.4, 0.4, (n, 3)))
    rot = euler_to_matrix(ang[:, 0], ang[:, 1], ang[:, 2]).double()
    lm = verts[:, fm.template.landmarks]
    size = float((lm[0, :, :2].amax(0) - lm[0, :, :2].amin(0)).max())
    pose = make_pose(torch.full((n,), 200.0 / size, dtype=torch.float64), rot, torch.full((n, 2), 150.0).double())
    return project(lm, pose)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--faces", type=int, default=16)
    ap.add_argument("--batch-size", type=int, default=8)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--max-iter", type=int, default=20)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--models", default="linear_id,linear_id_exp,dr,dr_pca",
                    help="comma-separated (dr: Eq. 4 weights; dr_pca: the reference set's DR PCA)")
    a = ap.parse_args()
    torch.set_num_threads(a.threads)
    from cariface.assets import load_face_model
    from cariface.fit.dataset import build_model
    from cariface.fit.solver import fit_landmarks
    from cariface.geometry import DeformationModel

    fm = load_face_model()
    dm = DeformationModel(fm.template)
    y = targets(fm, dm, a.faces, a.seed)
    print(f"{a.faces} faces, batches of {a.batch_size}, {a.threads} threads, max {a.max_iter} iterations")
    print(f"{'model':<15}{'set-up s':>10}{'s / face':>10}{'cpu s/face':>11}{'x linear_id':>13}{'x 1 s goal':>12}"
          f"{'x Alive':>10}{'rmse px':>10}")
    base = None
    for name in a.models.split(","):
        t0 = time.perf_counter()
        model = build_model(name, fm, dm=dm)
        setup = time.perf_counter() - t0
        t0, c0 = time.perf_counter(), time.process_time()
        rmse = []
        for k in range(0, a.faces, a.batch_size):
            rmse.append(fit_landmarks(model, y[k : k + a.batch_size], fm.template, max_iter=a.max_iter).rmse_px)
        per = (time.perf_counter() - t0) / a.faces
        cpu = (time.process_time() - c0) / a.faces
        base = per if base is None else base
        print(f"{name:<15}{setup:>10.2f}{per:>10.3f}{cpu:>11.3f}{per / base:>13.2f}{per / GOAL_S:>12.2f}{per / ALIVE_S:>10.3f}"
              f"{float(torch.cat(rmse).mean()):>10.3f}")


if __name__ == "__main__":
    main()
