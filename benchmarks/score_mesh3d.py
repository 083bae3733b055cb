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

``--fit-landmarks truth`` is a diagnosis, never a prediction: the fit is given each
picture's hand-marked landmarks instead of the network's, so the table says how close to
``alive/`` the fitted mesh could come with perfect 2D landmarks (the part of the 3D error
the fit's shape prior leaves, against the part the 2D error brings).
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
    ap.add_argument("--fit-landmarks", choices=("mesh", "network", "truth"), default="mesh",
                    help="with the fit: write the fitted mesh's projections or the network's landmarks; "
                         "truth: fit to the hand-marked landmarks (a diagnosis, see the docstring)")
    ap.add_argument("--fit", nargs="*", default=[], metavar="KEY=VALUE",
                    help="mesh fit settings (directions, regulariser, iterations, jacobian), over the "
                         "checkpoint's model.predict_mesh_fit")
    args = ap.parse_args(argv)
    if args.fit_landmarks == "truth" and args.mesh_fit != "fit":
        raise SystemExit("--fit-landmarks truth is a diagnosis of the fit: it needs --mesh-fit fit")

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
        from cariface.model.checkpoint import load_checkpoint
        from cariface.model.input_spec import parse_fit_settings, recommended_fit

        # the checkpoint's recommended settings (model.predict_mesh_fit), then --fit on top
        settings = {**recommended_fit(load_checkpoint(args.ckpt)["hyper_parameters"]),
                    **parse_fit_settings(args.fit)}
        consistency = MeshConsistency(landmarks="mesh" if args.fit_landmarks == "truth" else args.fit_landmarks,
                                      **settings)
        # the truth diagnosis fits after the prediction, to the labels (fit_to_truth below)
        kw["mesh_fit"] = None if args.fit_landmarks == "truth" else consistency
    predictor = Predictor.from_checkpoint(args.ckpt, crop_scale=args.crop_scale, **kw)
    truth_fit = consistency.fit_for(predictor.model) if args.fit_landmarks == "truth" else None
    records, bad = read_caricature_data(folder, "all", on_bad_sample="skip")
    records = sorted(records, key=lambda r: r.name)
    names, verts, ids, written, projected, gts = [], [], [], [], [], []
    for r in records:
        if not scorer.has(r.name):
            continue
        box = [*r.landmarks.min(0), *r.landmarks.max(0)]  # only the box of the labels reaches the model
        rgb = read_image(r.image_path)
        out = predictor.predict(rgb, box=box)
        names.append(r.name)
        gts.append(r.landmarks)
        if truth_fit is not None:
            v, i, lm = fit_to_truth(predictor, truth_fit, rgb, out, r.landmarks)
            w = r.landmarks
        else:
            v, i, w, lm = out.vertices, out.landmark_ids, out.landmarks, out.vertices_image[out.landmark_ids, :2]
        verts.append(v)
        ids.append(i)
        written.append(w)
        projected.append(lm)
    tpl = predictor.model.template
    rows, _ = scorer.score(names, np.asarray(verts), np.asarray(ids), np.asarray(tpl.faces), tpl)
    skipped = len(records) - len(rows)
    print(f"checkpoint: {args.ckpt}\npictures: {folder}  scored {len(rows)}, skipped {skipped + len(bad)} "
          f"(no reference or unreadable); references: {where}")
    print(f"mesh: {predictor.mesh_source} ({args.mesh_fit}, landmarks {args.fit_landmarks}, {args.fit})")
    if truth_fit is not None:
        print("DIAGNOSIS: the fit saw the hand-marked landmarks (the 'written' ones below are those labels)")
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


def fit_to_truth(predictor, fit, rgb: np.ndarray, out, truth: np.ndarray):
    """The diagnosis of ``--fit-landmarks truth``: the network's mesh on the prediction's last crop,
    fitted to the hand-marked landmarks ``truth`` (68, 2) image px -> (vertices (V, 3), landmark ids
    (68,), the fitted mesh's projected landmarks (68, 2) image px)."""
    import torch

    from cariface.data.crop import crop_landmarks, uncrop_landmarks
    from cariface.inference.faces import crop_tensor

    net = predictor.model
    res = net.infer(crop_tensor(rgb, out.crop, net.image_size)[None])
    target = torch.as_tensor(crop_landmarks(truth, out.crop), dtype=torch.float32)[None]
    f = fit(res.dr, res.pose, target)
    return (f.vertices[0].double().numpy(), f.landmark_ids[0].numpy(),
            uncrop_landmarks(f.landmarks[0].double().numpy(), out.crop))


if __name__ == "__main__":
    sys.exit(main())
