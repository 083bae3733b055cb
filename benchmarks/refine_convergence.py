"""How far the refinement crop moves from one pass to the next: the label-free evidence for ``refine_tol``.

    .venv/bin/python benchmarks/refine_convergence.py --ckpt CKPT [--root DIR] [--passes 8] [--scales 1.0 1.2 1.4]

For each first-crop scale (the crop from ``scale`` x the box of the folder's landmark
files, the box protocol's first pass), runs ``--passes`` masked refinements
(``--context``, default the checkpoint's or 1.0) and prints, for each pair of consecutive
refinement crops, the median, 90th percentile and largest
:func:`cariface.data.crop.crop_change` over the pictures, and the share of pictures below
1 % and 0.5 %, and the median ratio of the refinement crop's side to the first crop's (a model
whose passes keep shrinking or growing the crop drifts to a face of the wrong size, however
still its crops become). No error is computed: the landmark files give the first box and nothing
else, so a tolerance and a pass limit chosen from this table do not look at how good the
landmarks are.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--ckpt", required=True)
    ap.add_argument("--root", default=str(REPO.parent / "shared/reference/caricature_data_dev"))
    ap.add_argument("--passes", type=int, default=8, help="refinement passes to run")
    ap.add_argument("--scales", type=float, nargs="+", default=[1.0, 1.2, 1.4])
    ap.add_argument("--context", type=float, default=None,
                    help="kept square / predicted landmark box in refinements (default: the checkpoint's, else 1.0)")
    args = ap.parse_args(argv)
    if args.passes < 2:
        raise SystemExit("--passes must be at least 2 (the first refinement has no earlier refinement crop)")

    import torch

    from cariface.data.crop import crop_change
    from cariface.eval.transfer import load_real_set, read_originals
    from cariface.inference.refinement import refine
    from cariface.model.checkpoint import load_checkpoint, network_from_checkpoint
    from cariface.model.input_spec import InputSpec, recommended_refine

    ckpt = load_checkpoint(args.ckpt)
    model = network_from_checkpoint(ckpt, f"checkpoint {args.ckpt}")
    spec = InputSpec.from_checkpoint(ckpt)
    ctx = args.context if args.context is not None else (recommended_refine(ckpt["hyper_parameters"])["context"] or 1.0)

    def run(x):
        return model.infer(x, mesh=False)

    print(f"{args.ckpt}: refinement crops masked at {ctx:g} x the predicted landmark box; crop change in % of the side")
    print("| first crop | refinement k+1 vs k | median | 90th pct | max | share < 1 % | share < 0.5 % "
          "| side k+1 / first crop's (median) |")
    print("| ---: | --- | ---: | ---: | ---: | ---: | ---: | ---: |")
    for s in args.scales:
        real = load_real_set(args.root, model.image_size, float(s))
        history = []  # the crops after each refinement, (N, 4)

        def keep(p, ids, crops):
            history.append(np.stack(crops))

        # the Predictor's loop, every pass run (no tolerance)
        refine(read_originals(args.root, real.names), [c.copy() for c in real.crops], run(real.images),
               [1 + args.passes] * len(real.names), run, int(spec.image_size), float(spec.crop_scale), spec.border,
               ctx, None, on_pass=keep)
        for k in range(1, len(history)):
            d = 100 * crop_change(history[k - 1], history[k])
            print(f"| {s:g} | {k + 1} vs {k} | {np.median(d):.2f} | {np.percentile(d, 90):.2f} | {d.max():.2f} "
                  f"| {(d < 1).mean():.2f} | {(d < 0.5).mean():.2f} "
                  f"| {np.median(history[k][:, 2] / real.crops[:, 2]):.3f} |")
    print(f"{len(real.names)} pictures per scale")


if __name__ == "__main__":
    main()
