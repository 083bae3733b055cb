"""Figures of the synthetic world for docs/synthetic.md.

    python -m cariface.synth.report --out docs/img [--pca 500] [--contour 400]

Not a Hydra app: like the scripts in ``benchmarks/`` it redraws figures of a doc (a few
sizes and an output folder), and its world is the default one.

* PCA of the generated DRs: explained-variance curves (artist, augmented, and
  the plain model faces before exaggeration), printed and plotted to
  ``synth_dr_pca.png``.
* Contour labels: for faces yawed beyond 30 degrees, the mean pixel distance
  (224 px images) between the far-side contour labels and the projections of
  the fixed contour vertices, printed and plotted against yaw to
  ``synth_contour.png``.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure  # no pyplot: leaves the user's backend alone

from cariface.geometry.camera import project_points

from .labels import landmark_labels
from .world import SynthWorld, assignment, merge_settings, sample_pose, sample_rngs


def explained_variance(x: np.ndarray) -> np.ndarray:
    """Explained-variance ratios (descending) of the rows of x (N, D), via the N x N Gram matrix."""
    x = x - x.mean(axis=0, keepdims=True)
    ev = np.linalg.eigvalsh(x @ x.T)[::-1].clip(min=0)
    return ev / ev.sum()


def dr_samples(world: SynthWorld, n: int, domain: str | None, plain: bool = False, seed: int = 0) -> np.ndarray:
    """(n, 9V) float64 DRs of generated shapes (domain None: the configured mix)."""
    out = []
    for start in range(0, n, 50):
        idx = list(range(start, min(n, start + 50)))
        params = []
        for i in idx:
            dom = domain or assignment(i, seed, world.settings)[1]
            p = world.shapes.sample_params(sample_rngs(seed, i)[0], dom)
            if plain:
                p.strength = 0.0
            params.append(p)
        out.append(world.shapes.build_dr(params).reshape(len(idx), -1).numpy())
    return np.concatenate(out)


def contour_offsets(world: SynthWorld, n: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per sample: yaw (deg), mean far-side and mean near-side distance (px) between
    contour labels and the projected fixed contour vertices."""
    size = int(world.settings["image_size"])
    lm = world.template.landmarks
    yaws, far, near = [], [], []
    for start in range(0, n, 64):
        idx = list(range(start, min(n, start + 64)))
        rngs = [sample_rngs(seed, i) for i in idx]
        params = [world.shapes.sample_params(r[0], assignment(i, seed, world.settings)[1]) for i, r in zip(idx, rngs)]
        verts = world.shapes.decode(params)
        for v, r in zip(verts, rngs):
            pose, euler = sample_pose(r[1], v, size, world.settings["pose"])
            normals = world.mesh.vertex_normals(world.mesh.extend(v))[: len(v)]
            lab = landmark_labels(v, pose, world.template, normals, world.settings["contour_threshold"], world.candidates)
            fixed, _, _ = project_points(v[lm[:17]], pose)
            d = np.linalg.norm(lab.landmarks[:17] - fixed, axis=1)
            # positive yaw turns the nose to image right: the far side is landmarks 9..16
            f, nn = (slice(9, 17), slice(0, 8)) if euler[0] > 0 else (slice(0, 8), slice(9, 17))
            yaws.append(euler[0])
            far.append(d[f].mean())
            near.append(d[nn].mean())
    return np.array(yaws), np.array(far), np.array(near)


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="docs/img")
    ap.add_argument("--pca", type=int, default=500)
    ap.add_argument("--contour", type=int, default=400)
    a = ap.parse_args(argv)
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    world = SynthWorld(merge_settings({}), 0)

    curves = {
        "mix (75% artist)": explained_variance(dr_samples(world, a.pca, None)),
        "artist": explained_variance(dr_samples(world, a.pca, "artist")),
        "augmented": explained_variance(dr_samples(world, a.pca, "augmented")),
        "model faces, no exaggeration": explained_variance(dr_samples(world, a.pca, "artist", plain=True)),
    }
    print(f"PCA of {a.pca} generated DRs (9V = {9 * world.template.num_vertices} dims): components for")
    fig = Figure(figsize=(6, 4))
    ax = fig.subplots()
    for name, ev in curves.items():
        cum = np.cumsum(ev)
        k = [int(np.searchsorted(cum, q) + 1) for q in (0.9, 0.95, 0.99)]
        print(f"  {name:30s} 90%: {k[0]:4d}  95%: {k[1]:4d}  99%: {k[2]:4d}   first 10: {cum[9]:.3f}  first 50: {cum[49]:.3f}")
        ax.plot(np.arange(1, len(cum) + 1), cum, label=name)
    ax.set_xscale("log")
    ax.set_xlabel("number of principal components")
    ax.set_ylabel("cumulative explained variance")
    ax.set_title(f"PCA of {a.pca} synthetic DRs")
    ax.axvline(50, color="grey", lw=0.5, ls="--")
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(out / "synth_dr_pca.png", dpi=110)

    yaw, far, near = contour_offsets(world, a.contour)
    big = np.abs(yaw) > 30
    print(f"contour labels vs fixed vertices at {world.settings['image_size']} px, |yaw| > 30 deg "
          f"({big.sum()} of {len(yaw)} faces): far side mean {far[big].mean():.2f} px, near side mean {near[big].mean():.2f} px")
    print(f"  |yaw| <= 30 deg: far side mean {far[~big].mean():.2f} px")
    fig = Figure(figsize=(6, 4))
    ax = fig.subplots()
    ax.scatter(np.abs(yaw), far, s=6, label="far side")
    ax.scatter(np.abs(yaw), near, s=6, label="near side")
    ax.set_xlabel("|yaw| (degrees)")
    ax.set_ylabel("mean |contour label - fixed vertex| (px at 224)")
    ax.set_title("silhouette contour labels")
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(out / "synth_contour.png", dpi=110)


if __name__ == "__main__":
    main()
