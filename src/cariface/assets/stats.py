"""Figures of a template and face model (the numbers quoted in docs/template.md).

    python -m cariface.assets.stats            # the built-in model
    python -m cariface.assets.stats FOLDER     # a template folder / .obj (mesh figures only)

Not a Hydra app: like the scripts in ``benchmarks/`` it prints the figures of a doc from
one optional path and has no options.
"""

from __future__ import annotations

import sys

import numpy as np

from cariface.assets import load_face_model, load_template


def triangle_angles_deg(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(F, 3) interior angles in degrees; column k is the angle at corner k."""
    p = vertices[faces]
    out = []
    for k in range(3):
        a = p[:, (k + 1) % 3] - p[:, k]
        b = p[:, (k + 2) % 3] - p[:, k]
        cos = (a * b).sum(1) / (np.linalg.norm(a, axis=1) * np.linalg.norm(b, axis=1))
        out.append(np.degrees(np.arccos(np.clip(cos, -1.0, 1.0))))
    return np.stack(out, axis=1)


def mesh_stats(tpl) -> dict:
    """Mesh figures of a Template: counts, loops, RMS, angles, edge lengths, share of negative cot weights."""
    v, f = tpl.vertices, tpl.faces
    rep = tpl.validate()
    ang = triangle_angles_deg(v, f)
    cot = 1.0 / np.tan(np.radians(ang))
    # cotangent weight of an edge: half the sum of the cotangents of the angles opposite it
    i = np.concatenate([f[:, 1], f[:, 2], f[:, 0]])
    j = np.concatenate([f[:, 2], f[:, 0], f[:, 1]])
    key = np.minimum(i, j) * len(v) + np.maximum(i, j)
    uniq, inv = np.unique(key, return_inverse=True)
    w = np.bincount(inv, weights=0.5 * cot.T.ravel())
    edges = np.linalg.norm(v[i] - v[j], axis=1)
    return {
        "vertices": rep.num_vertices,
        "triangles": rep.num_faces,
        "components": rep.components,
        "boundary_loops": rep.boundary_loops,
        "rms_radius": float(np.sqrt(((v - v.mean(0)) ** 2).sum(1).mean())),
        "bbox_min": v.min(0).round(4).tolist(),
        "bbox_max": v.max(0).round(4).tolist(),
        "min_angle_deg": float(ang.min()),
        "min_angle_percentiles_1_5_50": np.percentile(ang.min(1), [1, 5, 50]).round(2).tolist(),
        "max_angle_deg": float(ang.max()),
        "edge_length_mean_min_max": [float(edges.mean()), float(edges.min()), float(edges.max())],
        "negative_cot_weight_fraction": float((w < 0).mean()),
        "edges": int(len(uniq)),
    }


def model_stats(fm) -> dict:
    """Mesh figures plus the RMS vertex displacement of one standard deviation of each basis component."""
    def rms(basis, std):
        return np.sqrt(((std[:, None, None] * basis) ** 2).sum(2).mean(1))

    out = mesh_stats(fm.template)
    out["bfm_scale"] = fm.template.extras.get("bfm_scale")
    out["id_1std_rms"] = rms(fm.id_basis, fm.id_std).round(5).tolist()
    out["exp_1std_rms"] = rms(fm.exp_basis, fm.exp_std).round(5).tolist()
    return out


def main(argv: list[str] | None = None) -> None:
    argv = sys.argv[1:] if argv is None else argv
    if argv:
        stats = mesh_stats(load_template(argv[0]))
    else:
        stats = model_stats(load_face_model())
    for k, val in stats.items():
        print(f"{k}: {val}")


if __name__ == "__main__":
    main()
