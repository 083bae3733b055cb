"""A picture of a template: frontal and side views with landmarks and silhouette candidates.

    python -m cariface.assets.preview docs/img/template.png docs/img/face_model_samples.png

Not a Hydra app: like the scripts in ``benchmarks/`` it redraws a figure of the docs from
two output paths and has no options.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
from matplotlib.collections import LineCollection, PolyCollection
from matplotlib.figure import Figure  # no pyplot: leaves the user's backend alone

from cariface.assets import load_face_model
from cariface.geometry.normals import face_normals


def shaded(ax, vertices: np.ndarray, faces: np.ndarray, yaw_deg: float = 0.0, pitch_deg: float = 0.0) -> None:
    """Draw a Lambert-shaded orthographic view of a mesh (viewer on +z after rotation) into ``ax``.

    vertices: (V, 3) template units; faces: (F, 3), counter-clockwise seen from outside.
    Painter's algorithm (far triangles first); back faces are skipped.
    """
    a, b = np.deg2rad(yaw_deg), np.deg2rad(pitch_deg)
    ry = np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])
    rx = np.array([[1, 0, 0], [0, np.cos(b), -np.sin(b)], [0, np.sin(b), np.cos(b)]])
    v = vertices @ (rx @ ry).T
    p = v[faces]
    n = face_normals(v, faces)
    front = n[:, 2] > 0
    light = np.array([0.3, 0.4, 1.0]) / np.linalg.norm([0.3, 0.4, 1.0])
    shade = np.clip(n @ light, 0, 1)[front]
    order = np.argsort(p[front][:, :, 2].mean(1))
    polys = p[front][order][:, :, :2]
    colors = np.stack([0.25 + 0.7 * shade[order]] * 3, axis=1) * np.array([1.0, 0.9, 0.8])
    ax.add_collection(PolyCollection(polys, facecolors=colors, edgecolors="none"))
    ax.set_aspect("equal")
    ax.autoscale()
    ax.axis("off")


def plot_template(tpl, path: str | Path, title: str | None = None) -> Path:
    """Save a PNG (frontal view x-y, side view z-y, a shaded 3/4 view) of ``tpl`` (a Template); returns the path.

    Wireframe edges grey, landmark vertices red (ids printed for 0, 8, 16, 36, 45, 48, 54),
    contour candidate rows blue with their back end marked by a square.
    """
    v, f = tpl.vertices, tpl.faces
    edges = np.unique(np.sort(np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]), axis=1), axis=0)
    fig = Figure(figsize=(20, 8))
    axes = fig.subplots(1, 3, gridspec_kw={"width_ratios": [1.1, 1, 1]})
    shaded(axes[2], v, f, yaw_deg=-35.0)
    axes[2].set_title("shaded, turned 35 degrees")
    for ax, (i, j), name in zip(axes[:2], [(0, 1), (2, 1)], ["frontal (x right, y up)", "side (+z to the right, y up)"]):
        ax.add_collection(LineCollection(v[edges][:, :, [i, j]], colors="0.6", linewidths=0.3))
        if tpl.contour_candidates is not None:
            for row in tpl.contour_candidates:
                ax.plot(v[row, i], v[row, j], "b.-", ms=3, lw=0.8)
                ax.plot(v[row[0], i], v[row[0], j], "bs", ms=4)
        if tpl.landmarks is not None:
            lm = v[tpl.landmarks]
            ax.plot(lm[:, i], lm[:, j], "r.", ms=6)
            if i == 0:
                for k in (0, 8, 16, 36, 45, 48, 54):
                    ax.annotate(str(k), lm[k, [i, j]], color="r", fontsize=9, xytext=(3, 3), textcoords="offset points")
        ax.set_aspect("equal")
        ax.autoscale()
        ax.set_title(name)
    fig.suptitle(title or f"{tpl.name}: {len(v)} vertices, {len(f)} triangles")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110, bbox_inches="tight")
    return path


def plot_samples(face_model, path: str | Path, seed: int = 0) -> Path:
    """Save a PNG of the template and faces at +-3 std of the first identity / expression components.

    Each panel is a shaded frontal view; the title names the coefficient.
    """
    nid, nexp = len(face_model.id_std), len(face_model.exp_std)
    cases = [("mean", np.zeros(nid), np.zeros(nexp))]
    for k in (0, 1):
        for s in (3, -3):
            c = np.zeros(nid)
            c[k] = s
            cases.append((f"id {k} {s:+d} std", c, np.zeros(nexp)))
    for k in (0, 1):
        for s in (3, -3):
            e = np.zeros(nexp)
            e[k] = s
            cases.append((f"exp {k} {s:+d} std", np.zeros(nid), e))
    rng = np.random.default_rng(seed)
    cases.append(("random, id 2 / exp 1 std", rng.standard_normal(nid) * 2, rng.standard_normal(nexp)))
    fig = Figure(figsize=(20, 9))
    axes = fig.subplots(2, 5)
    for ax, (name, c, e) in zip(axes.ravel(), cases):
        shaded(ax, face_model.compose(c, e), face_model.template.faces, yaw_deg=-20.0)
        ax.set_title(name)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=80, bbox_inches="tight")
    return path


def main(argv: list[str] | None = None) -> None:
    """``python -m cariface.assets.preview [template.png [samples.png]]``."""
    argv = sys.argv[1:] if argv is None else argv
    fm = load_face_model()
    print(plot_template(fm.template, argv[0] if argv else "template.png"))
    if len(argv) > 1:
        print(plot_samples(fm, argv[1]))


if __name__ == "__main__":
    main()
