"""Milliseconds per image of prediction, by stage, eager torch vs ONNX Runtime, beside the bare backbone.

    .venv/bin/python benchmarks/bench_predict.py [--ckpt CKPT] [--images DIR] [--batches 1 32] [--threads 2]
                                                 [--threads 1 --clock cpu] [--no-flip] [--head-points all] [--no-onnx]
                                                 [--onnx-dtype float64] [--paired ROUNDS] [--refined ROUNDS]

Stages, per image: decode (read the file), detect (each of ``--detectors``, default BlazeFace, the
chains' first stage, and dlib HOG), crop (warp + normalise),
network + solve (eager: encoder, decoder, sparse mesh solve, contour rule, projection;
``CariFaceNet.infer``), for a checkpoint whose head gives every landmark the landmarks alone
(what every refinement pass but an image's last runs: ``infer(mesh=False)``), the same
through to the landmarks in ONNX Runtime (``cariface.export``), and files (``Prediction.save``
with the overlay). The bare backbone is the encoder's forward alone on the same crops, measured in the same run, in the
chunks of faces the Predictor runs (``Predictor.network_batch``: 4 on the CPU); ratios are
against it (and, for a checkpoint with the test-time flip, also against the backbone on the
crops and their mirror images, which such a checkpoint runs). Without ``--ckpt`` an untrained
model with the built-in face model's template (ResNet-18, 128 px, the demo's shape) is timed: weights do not change
the cost. Images: ``--images`` (default: the 25 development caricatures when present,
else synthetic pictures).
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np
import torch

from cariface.api import Predictor, list_images
from cariface.data.formats import read_image
from cariface.detect import make_detector
from cariface.export import OnnxLandmarks, export_onnx
from cariface.geometry.template import template_to_tensors
from cariface.inference.faces import crop_tensor
from cariface.model.checkpoint import TEMPLATE_KEY
from cariface.model.input_spec import INPUT_KEY, InputSpec
from cariface.model.module import CariFaceModule

REPO = Path(__file__).resolve().parents[1]


def _model(ckpt: str | None, image_size: int):
    if ckpt:
        return Predictor.from_checkpoint(ckpt, refine_passes=0), str(ckpt), None
    m = CariFaceModule(template="bfm", image_size=image_size, encoder={"arch": "resnet18"}, pca_init=False)
    return Predictor(m, refine_passes=0), f"untrained ResNet-18, bfm template, {image_size} px", m


def _images(folder: str | None, n: int) -> list[Path]:
    root = Path(folder) if folder else REPO.parent / "shared/reference/caricature_data_dev"
    if root.is_dir():
        return list_images(root)[:n]
    sys.path.insert(0, str(REPO))  # the test helper's pictures: the repository must be importable first
    from tests.api.conftest import face_picture

    out = Path(tempfile.mkdtemp(prefix="bench_predict_"))
    paths = []
    for i in range(n):
        p = out / f"{i}.jpg"
        cv2.imwrite(str(p), face_picture(600, 450, seed=i)[..., ::-1])
        paths.append(p)
    return paths


CLOCK = time.perf_counter
MIRROR = "bare backbone, crop + mirror (flip)"
ONNX = "network to landmarks, ONNX Runtime"
QUICK = "landmarks only (a refinement pass)"


def _time(fn, repeats: int) -> float:
    """Best of ``repeats`` seconds of fn() on :data:`CLOCK` (best: the least disturbed by other load)."""
    best = float("inf")
    for _ in range(repeats):
        t = CLOCK()
        fn()
        best = min(best, CLOCK() - t)
    return best


def _paired(base, pipe, repeats: int) -> tuple[float, float, float]:
    """Interleaved timing of two functions: (median, 25th, 75th percentile) of pipe / base per round.

    Each round times both, in alternating order, so a slow spell of the machine (another
    tenant, a frequency change) lands on both sides of one ratio instead of on one block of
    repeats; the spread of the ratio over the rounds says how far the figure can be trusted.
    """
    ratios = []
    for r in range(repeats):
        first, second = (base, pipe) if r % 2 == 0 else (pipe, base)
        t0 = CLOCK()
        first()
        t1 = CLOCK()
        second()
        t2 = CLOCK()
        tb, tp = (t1 - t0, t2 - t1) if r % 2 == 0 else (t2 - t1, t1 - t0)
        ratios.append(tp / tb)
    q25, med, q75 = np.percentile(ratios, [25, 50, 75])
    return float(med), float(q25), float(q75)


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--ckpt", default=None)
    ap.add_argument("--images", default=None)
    ap.add_argument("--detectors", nargs="+", default=["blazeface", "dlib_hog"], help="detectors to time")
    ap.add_argument("--num-images", type=int, default=32)
    ap.add_argument("--image-size", type=int, default=128)
    ap.add_argument("--batches", type=int, nargs="+", default=[1, 32])
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--paired", type=int, default=0, metavar="ROUNDS",
                    help="also time the pipeline against the backbone in ROUNDS interleaved rounds and print the "
                         "median ratio with its quartiles (steadier than a ratio of two best-of blocks)")
    ap.add_argument("--clock", choices=("wall", "cpu"), default="wall",
                    help="cpu: this thread's CPU time, with --threads 1 (robust on a machine busy with other "
                         "work, where wall-clock times of multi-threaded torch swing many-fold)")
    ap.add_argument("--no-flip", action="store_true", help="turn the checkpoint's test-time flip off")
    ap.add_argument("--head-points", choices=("inner", "all"), default=None,
                    help="points the landmark head gives (model.landmark_head.points, an inference setting: the "
                         "head is trained on all 68 either way); default: the checkpoint's")
    ap.add_argument("--refined", type=int, default=0, metavar="ROUNDS",
                    help="also time whole predictions with the checkpoint's refinement (crops, every pass, the "
                         "last pass's mesh; first crops from the first of --detectors, found beforehand) against "
                         "the backbone run as many times, in ROUNDS interleaved rounds")
    ap.add_argument("--no-onnx", action="store_true", help="leave out the ONNX Runtime row (no export)")
    ap.add_argument("--onnx-dtype", choices=("float32", "float64"), default="float32",
                    help="dtype of the exported graph's constant solve rows (cariface.export.export_onnx)")
    args = ap.parse_args(argv)
    torch.set_num_threads(args.threads)
    if args.clock == "cpu":
        if args.threads != 1:
            ap.error("--clock cpu counts the calling thread only: use it with --threads 1")
        global CLOCK
        CLOCK = time.thread_time
        cv2.setNumThreads(0)  # OpenCV's own pool would do the crops' work where this clock does not look

    pred, label, module = _model(args.ckpt, args.image_size)
    net = pred.model
    if args.no_flip:
        net.eval_flip = False
    if args.head_points is not None:
        if net.landmark_head is None:
            ap.error("--head-points needs a checkpoint with the landmark head")
        net.head_points = args.head_points
    flips = net.eval_flip

    def infer(x, mesh=True):
        return net.infer(x, chunk=pred.network_batch, mesh=mesh)

    paths = _images(args.images, args.num_images)
    print(f"model: {label}; {len(paths)} images; torch threads {args.threads}; clock {args.clock}; "
          f"test-time flip {'on' if flips else 'off'}; head points {_head_points(net)}; "
          f"faces per forward pass {pred.network_batch or 'all'}")
    rows: dict[str, float] = {}
    rgbs = []
    rows["decode"] = _time(lambda: rgbs.__setitem__(slice(None), [read_image(p) for p in paths]), 1) / len(paths)
    detect_rows = []
    for name in args.detectors:
        det = make_detector(name)
        det.detect(rgbs[0])  # warm-up: a TensorFlow Lite interpreter plans its first call
        detect_rows.append(f"detect ({name})")
        rows[detect_rows[-1]] = _time(lambda: [det.detect(im) for im in rgbs], 1) / len(paths)
    firsts = [pred.find_face(im) for im in rgbs]  # whole-image crops: detection is timed on its own
    crops = []
    rows["crop"] = _time(lambda: crops.__setitem__(slice(None), [crop_tensor(im, f.crop, pred.image_size,
                                                                             pred.spec.border)
                                                                 for im, f in zip(rgbs, firsts)]),
                         args.repeats) / len(paths)
    x_all = torch.stack(crops)
    with tempfile.TemporaryDirectory() as tmp:
        ort = None if args.no_onnx else OnnxLandmarks(
            export_onnx(_timed_checkpoint(args, module, Path(tmp)), Path(tmp) / "m.onnx", dtype=args.onnx_dtype),
            threads=args.threads)
        p0 = pred.predict_batch(rgbs[:1])[0]
        rows["files (txt, 2 obj, json, overlay)"] = _time(lambda: p0.save(tmp, "bench", rgbs[0]), args.repeats)
        print(f"{'stage':38s} " + " ".join(f"{'batch ' + str(b):>12s}" for b in args.batches) + "   (ms per image)")
        for k in ("decode", *detect_rows, "crop", "files (txt, 2 obj, json, overlay)"):
            print(f"{k:38s} " + " ".join(f"{1e3 * rows[k]:12.1f}" for _ in args.batches))
        table, paired = {}, {}
        for b in args.batches:
            x = x_all[:b] if len(x_all) >= b else x_all.repeat((b + len(x_all) - 1) // len(x_all), 1, 1, 1)[:b]
            with torch.no_grad():
                infer(x)
                if ort is not None:
                    ort(x)  # warm-up
                # the backbone in the chunks the Predictor runs (network_batch): a batch of 32 faces
                # in one pass is slower per face on the CPU, and would flatter the pipeline
                n = pred.network_batch or b
                singles = list(x.split(n))
                bare = lambda: [net.encoder(c) for c in singles]  # noqa: E731
                table[b] = {"bare backbone (encoder forward)": _time(bare, args.repeats) / b}
                if flips:
                    pairs = [torch.cat([c, torch.flip(c, dims=[-1])]) for c in singles]
                    mirrored = lambda: [net.encoder(c) for c in pairs]  # noqa: E731
                    table[b][MIRROR] = _time(mirrored, args.repeats) / b
                table[b]["network + solve, eager torch"] = _time(lambda: infer(x), args.repeats) / b
                if net.landmarks_need_no_mesh:  # what every pass but the last runs
                    table[b][QUICK] = _time(lambda: infer(x, mesh=False), args.repeats) / b
                if ort is not None:
                    table[b][ONNX] = _time(lambda: ort(x), args.repeats) / b
                if args.paired:
                    ref = mirrored if flips else bare
                    paired[b] = _paired(ref, lambda: infer(x), args.paired)
        for k in table[args.batches[0]]:
            print(f"{k:38s} " + " ".join(f"{1e3 * table[b][k]:12.1f}" for b in args.batches))
        for b in args.batches:
            t = table[b]
            back = t["bare backbone (encoder forward)"]
            pipe = rows["crop"] + t["network + solve, eager torch"]
            mirror = (f", {pipe / t[MIRROR]:.2f}x the bare backbone on the crop and its mirror (what the "
                      f"checkpoint's test-time flip runs)") if flips else ""
            onnx = (f"; eager / ONNX Runtime = {t['network + solve, eager torch'] / t[ONNX]:.2f}x (goal >= 1.3)"
                    if ONNX in t else "")
            print(f"batch {b}: crop + network + solve = {1e3 * pipe:.1f} ms = {pipe / back:.2f}x the bare backbone "
                  f"(goal <= 1.3){mirror}; with decode {(pipe + rows['decode']) / back:.2f}x{onnx}")
            if b in paired:
                med, q25, q75 = paired[b]
                crop = rows["crop"] / (t[MIRROR] if flips else back)
                print(f"batch {b}, {args.paired} interleaved rounds: network + solve = {med:.2f}x (quartiles "
                      f"{q25:.2f}-{q75:.2f}) the {'backbone on the crop and its mirror' if flips else 'bare backbone'}"
                      f"; with the crop (best-of ratio {crop:.2f}) {med + crop:.2f}x (goal <= 1.3)")
        if args.refined:
            _refined_row(pred, rgbs, args.detectors[0] if args.detectors else None, x_all[:1], flips, args.refined)


def _refined_row(pred, rgbs, detector: str | None, crop: torch.Tensor, flips: bool, rounds: int) -> None:
    """Whole predictions, one image at a time, with the checkpoint's refinement, against the backbone
    (on the crop and its mirror with the flip) run once per pass each image had."""
    rec = Predictor(pred.model, spec=pred.spec, detector=detector, network_batch=pred.network_batch,
                    recommended=pred.recommended)
    firsts = [rec.find_face(im) for im in rgbs]  # detection is not timed
    passes = [rec._finish([im], [f], None)[0].passes for im, f in zip(rgbs, firsts)]
    ref = torch.cat([crop, torch.flip(crop, dims=[-1])]) if flips else crop
    with torch.no_grad():
        base = lambda: [pred.model.encoder(ref) for n in passes for _ in range(n)]  # noqa: E731
        pipe = lambda: [rec._finish([im], [f], None) for im, f in zip(rgbs, firsts)]  # noqa: E731
        ms = _time(pipe, 1) / len(rgbs)
        med, q25, q75 = _paired(base, pipe, rounds)
    print(f"predict with the checkpoint's refinement (at most {rec.refine_passes} passes, tol {rec.refine_tol}; first "
          f"crops from {detector or 'the whole image'}): {1e3 * ms:.1f} ms per image, {np.mean(passes):.2f} passes; "
          f"{rounds} interleaved rounds: {med:.2f}x (quartiles {q25:.2f}-{q75:.2f}) the "
          f"{'backbone on the crop and its mirror' if flips else 'bare backbone'} run once per pass")


def _timed_checkpoint(args, module, tmp: Path) -> Path:
    """A checkpoint of the model being timed, for the export (the graph follows its checkpoint's settings);
    ``module``: the untrained CariFaceModule timed without ``--ckpt``."""
    if not args.ckpt:
        _save_untrained(module, tmp / "m.ckpt")
        return tmp / "m.ckpt"
    if not args.no_flip and args.head_points is None:
        return Path(args.ckpt)
    ck = torch.load(args.ckpt, map_location="cpu", weights_only=True)
    if args.no_flip:
        ck["hyper_parameters"]["eval_flip"] = False
    if args.head_points is not None:
        ck["hyper_parameters"]["landmark_head"]["points"] = args.head_points
    torch.save(ck, tmp / "timed.ckpt")
    return tmp / "timed.ckpt"


def _head_points(net) -> str:
    """The points the landmark head gives, or "none" without a head."""
    return "none" if net.landmark_head is None else str(net.head_points)


def _save_untrained(model, path: Path) -> None:
    """A checkpoint dict like a training run's, for the untrained benchmark model."""
    hp = dict(model.hparams)
    torch.save({"state_dict": model.state_dict(), "hyper_parameters": hp,
                TEMPLATE_KEY: template_to_tensors(model.template),
                INPUT_KEY: InputSpec(image_size=int(hp["image_size"])).to_dict()}, path)


if __name__ == "__main__":
    main()
