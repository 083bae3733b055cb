"""What the mesh consistency step adds to a prediction, against the same predictions without it.

    python benchmarks/bench_mesh_fit.py [--ckpt CKPT] [--batch 8] [--repeats 5] [--threads 2]

Predicts ``--batch`` faces at once through :class:`cariface.api.Predictor`, alternately
without the step (``mesh_fit=None``: the network's own mesh) and with it
(:class:`cariface.inference.consistency.MeshConsistency`), ``--repeats`` times each, in one
process, and prints the median milliseconds per face of both, their difference (what the
step adds) and their ratio. The pictures are the dev caricatures when ``../shared`` is
there (cropped from their labelled box), else random images; without ``--ckpt`` an
untrained network (EfficientNet-Lite0 trunk and the decoder, 128 px, the ``demo``
recipe's shape) stands in: the step runs a fixed number of iterations, so its cost does
not depend on the weights. The step's one-off set-up per network (a solve for the
landmark rows, the decoder's directions) is timed apart.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import numpy as np
import torch


def _pictures(n: int, rng: np.random.Generator):
    from cariface.data.formats import read_caricature_data
    from cariface.eval.real_mesh import resolve_folder

    folder = resolve_folder("../shared/reference/caricature_data_dev")
    if folder is not None and folder.is_dir():
        from cariface.data.formats import read_image

        records, _ = read_caricature_data(folder, "all", on_bad_sample="skip")
        records = sorted(records, key=lambda r: r.name)[:n]
        if len(records) == n:
            return ([read_image(r.image_path) for r in records],
                    [[*r.landmarks.min(0), *r.landmarks.max(0)] for r in records], "dev caricatures")
    imgs = [rng.integers(0, 255, size=(300, 260, 3), dtype=np.uint8) for _ in range(n)]
    return imgs, [[60, 70, 200, 230]] * n, "random images"


def main(argv: list[str] | None = None) -> int:
    from cariface.api import Predictor
    from cariface.inference.consistency import MeshConsistency
    from cariface.model.input_spec import parse_fit_settings

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--ckpt", type=Path, default=None)
    ap.add_argument("--batch", type=int, default=8)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--fit", nargs="*", default=[], metavar="KEY=VALUE", help="mesh fit settings")
    args = ap.parse_args(argv)
    torch.set_num_threads(args.threads)
    step = MeshConsistency(**parse_fit_settings(args.fit))
    if args.ckpt is not None:
        off = Predictor.from_checkpoint(args.ckpt, refine_passes=0, mesh_fit=None)
        what = str(args.ckpt)
    else:
        from cariface.assets import load_template
        from cariface.model.network import CariFaceNet

        net = CariFaceNet(load_template("bfm"), image_size=128, encoder={"arch": "efficientnet_lite0", "weights": None})
        off = Predictor(net, refine_passes=0, mesh_fit=None)
        what = "untrained network, 128 px"
    on = Predictor(off.model, spec=off.spec, refine_passes=0, mesh_fit=step)
    images, boxes, source = _pictures(args.batch, np.random.default_rng(0))
    start = time.perf_counter()
    step.fit_for(off.model)
    setup = time.perf_counter() - start
    on.predict_batch(images, boxes)  # warm-up of both paths
    off.predict_batch(images, boxes)
    t_off, t_on = [], []
    for _ in range(args.repeats):
        for pred, out in ((off, t_off), (on, t_on)):
            start = time.perf_counter()
            pred.predict_batch(images, boxes)
            out.append(1000 * (time.perf_counter() - start) / args.batch)
    a, b = statistics.median(t_off), statistics.median(t_on)
    print(f"{what}; {args.batch} {source} per call, {args.threads} threads, {args.repeats} rounds, "
          f"one refinement-free pass")
    print(f"step's set-up per network: {setup:.2f} s")
    print(f"without the step: {a:.1f} ms/face; with it: {b:.1f} ms/face; the step adds {b - a:.1f} ms/face "
          f"(ratio {b / a:.2f}x)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
