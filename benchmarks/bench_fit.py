"""Seconds per mesh of the Eq. 5 weight fit (Levenberg-Marquardt), against the 1 s goal.

    .venv/bin/python benchmarks/bench_fit.py [--targets 8] [--batch-size 4] [--threads 2] [--repeats 3]

Template and reference set: the built-in face model (about 6k vertices) with its
n = 100 reference meshes (+-3 std along each identity / expression direction);
targets are random faces at 2 std with a random per-region exaggeration
(coefficients scaled, then the DR scaled by 1.5), i.e. partly outside the span.
Without the face model it falls back to a 78 x 78 grid cap (6084 vertices) and
100 smooth random deformations. Prints seconds per mesh for the LM alone and with
the vertex check (``dm.decode``), and their ratio to the 1 s goal (< 1 is faster).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
import torch

GOAL_S = 1.0


def setup(num_targets: int, seed: int):
    from cariface.geometry import DeformationModel, Template
    from cariface.space.reference_set import builtin_reference_set, reference_set_from_meshes

    rng = np.random.default_rng(seed)
    try:
        from cariface.assets import load_face_model

        fm = load_face_model()
        dm = DeformationModel(fm.template)
        ref = builtin_reference_set(fm, dm=dm)
        faces = fm.sample(rng, num_targets, id_scale=2.0, exp_scale=2.0)
        dr = dm.encode(torch.as_tensor(faces))
        identity = dm.identity_dr(1, dtype=torch.float64)
        targets = dm.decode(identity + 1.5 * (dr - identity)).numpy()  # exaggerated
        label = f"built-in face model, V={fm.num_vertices}"
    except Exception as err:  # noqa: BLE001 - any failure to get the model: use the fallback
        sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
        from tests.conftest import cap_mesh

        v, f = cap_mesh(78)
        tpl = Template(vertices=v, faces=f, name="cap78")
        dm = DeformationModel(tpl)
        x, y, z = v.T
        feats = np.stack([x, y, z, x * x, y * y, x * y, y * z, x * z], 1)
        meshes = np.stack([v + feats @ (0.15 * rng.standard_normal((8, 3))) for _ in range(100 + num_targets)])
        ref = reference_set_from_meshes(meshes[:100], tpl, dm=dm)
        targets = meshes[100:]
        label = f"grid cap fallback ({type(err).__name__}), V={tpl.num_vertices}"
    return dm, ref, targets, label


def _load() -> str:
    try:
        import os

        return "%.1f" % os.getloadavg()[0]
    except OSError:
        return "n/a"


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--targets", type=int, default=8)
    ap.add_argument("--batch-size", type=int, default=4)
    ap.add_argument("--threads", type=int, default=0, help="torch threads (0: leave the default)")
    ap.add_argument("--hessian-every", type=int, default=1)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--repeats", type=int, default=3, help="timed repeats of the LM loop (best and median shown)")
    args = ap.parse_args(argv)
    if args.threads:
        torch.set_num_threads(args.threads)

    from cariface.space.reference_weights import CombinationBasis, RingData, fit_combination, fit_meshes

    dm, ref, targets, label = setup(args.targets, args.seed)
    basis_dr = ref.dr_tensor()
    ring = RingData.from_model(dm)
    t0 = time.perf_counter()
    basis = CombinationBasis(basis_dr, ring)
    basis.hessian_at_zero()
    setup_s = time.perf_counter() - t0
    tg = torch.as_tensor(targets)
    fit_combination(basis_dr, ring, tg[: args.batch_size], basis=basis)  # warm-up (allocator, threads)
    walls, cpus = [], []
    for _ in range(max(1, args.repeats)):
        t0, c0 = time.perf_counter(), time.process_time()
        fits = [
            fit_combination(basis_dr, ring, tg[k : k + args.batch_size], hessian_every=args.hessian_every, basis=basis)
            for k in range(0, len(tg), args.batch_size)
        ]
        walls.append((time.perf_counter() - t0) / len(tg))
        cpus.append((time.process_time() - c0) / len(tg))
    lm_s, lm_med, lm_cpu = min(walls), float(np.median(walls)), min(cpus)
    t0 = time.perf_counter()
    res = fit_meshes(targets, ref, dm, batch_size=args.batch_size, hessian_every=args.hessian_every, basis=basis)
    full_s = (time.perf_counter() - t0) / len(tg)
    iters = torch.cat([f.iterations for f in fits]).double()
    print(f"setup: {label}, n = {ref.num_meshes} reference meshes, {len(tg)} targets, "
          f"batch {args.batch_size}, torch threads {torch.get_num_threads()}")
    print(f"basis set-up (once per reference set): {setup_s:.3f} s")
    print(f"LM iterations per mesh: mean {iters.mean():.1f}, max {int(iters.max())}")
    print(f"energy after / before: median {float((res.energy / res.initial_energy).median()):.4f}")
    print(f"vertex RMSE: median {float(res.rmse.median()):.5f} template units, "
          f"{100 * float(res.rel_rmse.median()):.3f} % of the bbox diagonal")
    print(f"seconds per mesh, LM only, best of {len(walls)}: {lm_s:.3f}  (ratio to the {GOAL_S:.0f} s goal: "
          f"{lm_s / GOAL_S:.2f}); median {lm_med:.3f}")
    print(f"seconds per mesh, LM + vertex check (fit_meshes, once): {full_s:.3f}  (ratio to the {GOAL_S:.0f} s goal: {full_s / GOAL_S:.2f})")
    # On a shared machine wall time includes waiting for the cores; CPU time / threads is a
    # rough idle-core estimate (contention inflates it too, far less than the wall time).
    nt = torch.get_num_threads()
    print(f"LM CPU seconds per mesh: {lm_cpu:.3f}; / {nt} threads = {lm_cpu / nt:.3f} "
          f"(ratio to the goal on idle cores: {lm_cpu / nt / GOAL_S:.2f}); load average {_load()}")


if __name__ == "__main__":
    main()
