"""A picture of a template: frontal and side views with landmarks and silhouette candidates.

    python -m cariface.assets.preview docs/img/template.png
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np


def plot_template(tpl, path: str | Path, title: str | None = None) -> Path:
    """Save a PNG (frontal view x-y, side view z-y) of ``tpl`` (a Template) to ``path``; returns the path.

    Wireframe edges grey, landmark vertices red (ids printed for 0, 8, 16, 36, 45, 48, 54),
    contour candidate rows blue with their back end marked by a square.
    """
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt
    from matplotlib.collections import LineCollection

    v, f = tpl.vertices, tpl.faces
    edges = np.unique(np.sort(np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]), axis=1), axis=0)
    fig, axes = plt.subplots(1, 2, figsize=(14, 8))
    for ax, (i, j), name in zip(axes, [(0, 1), (2, 1)], ["frontal (x right, y up)", "side (+z to the right, y up)"]):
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
    plt.close(fig)
    return path


def main(argv: list[str] | None = None) -> None:
    argv = sys.argv[1:] if argv is None else argv
    from cariface.assets import load_face_model

    out = plot_template(load_face_model().template, argv[0] if argv else "template.png")
    print(out)


if __name__ == "__main__":
    main()
