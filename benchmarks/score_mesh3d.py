"""The dev-set 3D table of a checkpoint: its meshes against the Alive reference meshes, beside the mean shape.

    python benchmarks/score_mesh3d.py CKPT [FOLDER] [--reference DIR] [--refine N] [--csv FILE]

FOLDER (default ``../shared/reference/caricature_data_dev``, found from the current
directory or the repository's root) is a Caricature-Data folder; its ``alive/`` sub-folder
(or ``--reference``) holds the reference meshes. Each picture goes through ``Predictor``
the way ``score_real.py`` runs it: cropped from the box of its ground-truth landmarks
(``--crop-scale`` x the larger side), refined as the checkpoint recommends (or ``--refine``
passes); the canonical mesh it returns, with the landmark ids its contour rule chose, is
scored by :mod:`cariface.eval.mesh3d` (a similarity on the inner landmarks, then the 3D
landmark error and the reference-to-mesh surface distance, in the reference's
outer-eye-corner units; docs/metrics.md), and so is the template's mean shape.
Prints one row per picture and the means (percent of the eye-corner distance), how many
pictures are closer than the mean shape, and the 2D NME of the written landmarks and of
the mesh's projected ones; ``--csv`` writes the per-picture rows.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np


def main(argv: list[str] | None = None) -> int:
    from cariface import Predictor
    from cariface.data.formats import read_caricature_data, read_image
    from cariface.eval.mesh3d import format_mesh_table
    from cariface.eval.metrics import landmark_errors
    from cariface.eval.real_mesh import MeshScorer, reference_folder, resolve_folder, rows_columns, rows_figures

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("ckpt", type=Path)
    ap.add_argument("folder", nargs="?", default="../shared/reference/caricature_data_dev",
                    help="Caricature-Data folder (default: the dev set)")
    ap.add_argument("--reference", default="auto", help="reference meshes (default: FOLDER/alive)")
    ap.add_argument("--crop-scale", type=float, default=1.2)
    ap.add_argument("--refine", type=int, default=None, help="refinement passes (default: the checkpoint's)")
    ap.add_argument("--csv", type=Path, default=None)
    ap.add_argument("--mesh-fit", choices=("fit", "network"), default="fit",
                    help="the mesh consistency step (fit, predict's default) or the raw network mesh")
    ap.add_argument("--fit-landmarks", choices=("mesh", "network"), default="mesh",
                    help="with the fit: write the fitted mesh's projections or the network's landmarks")
    ap.add_argument("--fit", nargs="*", default=[], metavar="KEY=VALUE",
                    help="mesh fit settings (directions, regulariser, iterations, jacobian)")
    args = ap.parse_args(argv)

    folder = resolve_folder(args.folder)
    if folder is None or not folder.is_dir():
        raise SystemExit(f"real folder not found: {args.folder} (looked for {folder})")
    where = reference_folder(folder, args.reference)
    if where is None:
        raise SystemExit(f"no reference meshes: {folder / 'alive'} is absent (name one with --reference)")
    scorer = MeshScorer(where)
    kw = {} if args.refine is None else {"refine_passes": args.refine}
    if args.mesh_fit == "network":
        kw["mesh_fit"] = None
    else:
        from cariface.inference.consistency import MeshConsistency

        settings = {k: (v if k == "jacobian" else float(v) if k == "regulariser" else int(v))
                    for k, v in (kv.split("=", 1) for kv in args.fit)}
        kw["mesh_fit"] = MeshConsistency(landmarks=args.fit_landmarks, **settings)
    predictor = Predictor.from_checkpoint(args.ckpt, crop_scale=args.crop_scale, **kw)
    records, bad = read_caricature_data(folder, "all", on_bad_sample="skip")
    records = sorted(records, key=lambda r: r.name)
    names, verts, ids, written, projected, gts = [], [], [], [], [], []
    for r in records:
        if not scorer.has(r.name):
            continue
        box = [*r.landmarks.min(0), *r.landmarks.max(0)]  # only the box of the labels reaches the model
        out = predictor.predict(read_image(r.image_path), box=box)
        names.append(r.name)
        verts.append(out.vertices)
        ids.append(out.landmark_ids)
        written.append(out.landmarks)
        projected.append(out.vertices_image[out.landmark_ids, :2])
        gts.append(r.landmarks)
    tpl = predictor.model.template
    rows, _ = scorer.score(names, np.asarray(verts), np.asarray(ids), np.asarray(tpl.faces), tpl)
    skipped = len(records) - len(rows)
    print(f"checkpoint: {args.ckpt}\npictures: {folder}  scored {len(rows)}, skipped {skipped + len(bad)} "
          f"(no reference or unreadable); references: {where}")
    print(f"mesh: {predictor.mesh_source} ({args.mesh_fit}, landmarks {args.fit_landmarks}, {args.fit})")
    print(f"crop {args.crop_scale:g} x the ground-truth box, {predictor.refine_passes} refinement pass(es); "
          "contour ids: the prediction's (label-free rule), the mean shape's: the template's")
    if not rows:
        return 1
    print(format_mesh_table([r.name for r in rows], [r.ours for r in rows], [r.mean_shape for r in rows]))
    figs = rows_figures(rows, "")
    print(f"3D landmark error (inner, outer-eye-corner units): ours {100 * figs['mesh_lm3d']:.1f} %, mean shape "
          f"{100 * figs['mesh_lm3d_mean_shape']:.1f} % (ratio {figs['mesh_lm3d_ratio']:.2f}); closer than the mean "
          f"shape on {figs['mesh_closer_than_mean']:.0f} of {len(rows)}")
    gt = np.asarray(gts)
    e_written = landmark_errors(np.asarray(written), gt)["nme_iod"]
    e_mesh = landmark_errors(np.asarray(projected), gt)["nme_iod"]
    iod = np.linalg.norm(gt[:, 36] - gt[:, 45], axis=-1)
    apart = (np.linalg.norm(np.asarray(written) - np.asarray(projected), axis=-1).mean(-1) / iod).mean()
    print(f"2D NME iod: written landmarks {100 * e_written.mean():.2f} %, the mesh's projected landmarks "
          f"{100 * e_mesh.mean():.2f} %; written vs projected {100 * apart:.2f} %")
    if args.csv is not None:
        from cariface.eval.report import write_per_image_csv

        cols = rows_columns(rows)
        cols["nme_iod_written"], cols["nme_iod_mesh"] = e_written, e_mesh
        write_per_image_csv(args.csv, [r.name for r in rows], cols)
        print(f"written to {args.csv}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
