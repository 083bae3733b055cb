"""Synthetic-world throughput: samples per second at 224 px, 1 and 2 workers, and per-stage costs.

    python benchmarks/bench_synth.py [--num 768] [--size 224] [--compare-v2] [--compare-proportions] [--compare-body]
                                       [--compare-forehead] [--compare-accessories] [--compare-teeth]
                                       [--compare-fringe]

``--compare-v2`` also runs the 2-worker steady rate with synth-2's knobs (no ears,
narrow hair, closed mouths) in the same session and prints the ratio;
``--compare-proportions`` the same with the ``transfer`` recipe's caricature proportions,
``--compare-body`` with its necks and clothes (``data.synthetic.body``),
``--compare-forehead`` with skin foreheads on 70 % of the heads (``head.forehead: 0.7``),
``--compare-accessories`` with glasses on half the samples and hats on a quarter (``accessories``),
``--compare-teeth`` with rows of teeth on 60 % of the mouths (``teeth.rows``),
``--compare-fringe`` with fringes on half the heads with hair (``fringe.p``).

Prints the rate of ``generate_dataset`` end to end (worker start-up included)
and its steady rate (first and last chunk left out), its ratio to the goal of 100 samples/s on 2
cores, and an in-process breakdown of one chunk (shape decode, labels, paint,
render, finish, PNG + npy writes).
"""

from __future__ import annotations

import argparse
import tempfile
import time
import warnings
from pathlib import Path


GOAL = 100.0  # samples/s on 2 cores


def stage_breakdown(size: int, n: int = 64) -> dict:
    """Seconds per sample of each stage, one chunk of n samples in this process."""
    from cariface.synth import dataset as ds
    from cariface.synth import world as w
    from cariface.synth.labels import landmark_labels
    from cariface.synth.head_extras import head_extras
    from cariface.synth.looks import background, finish, paint_map, sample_look, sample_shading
    from cariface.geometry.camera import project_points
    from cariface.synth.render import get_renderer

    settings = w.merge_settings({"image_size": size})
    t0 = time.perf_counter()
    world = w.SynthWorld(settings, 0)
    setup = time.perf_counter() - t0
    idx = list(range(n))
    rngs = [w.sample_rngs(0, i) for i in idx]
    params = [world.shapes.sample_params(r[0], w.assignment(i, 0, settings)[1]) for i, r in zip(idx, rngs)]
    world.shapes.decode(params[:4])  # warm up
    t = {}
    t0 = time.perf_counter()
    verts = world.shapes.decode(params)
    t["shape decode (batched)"] = (time.perf_counter() - t0) / n
    acc = dict.fromkeys(["pose + labels", "paint map", "background", "render", "finish"], 0.0)
    get_renderer()
    for v, r in zip(verts, rngs):
        a = time.perf_counter()
        pose, _ = w.sample_pose(r[1], v, size, settings["pose"])
        ext = world.mesh.extend(v)
        normals = world.mesh.vertex_normals(ext)
        lab = landmark_labels(v, pose, world.template, normals[: len(v)], 0.05, world.candidates)
        b = time.perf_counter()
        look = sample_look(r[2], "painted")
        paint = paint_map(world.layout, look, r[2])
        c = time.perf_counter()
        bg = background(r[2], (size, size), "painted")
        head_extras(bg, r[2], v, pose, look, "painted", None, settings["head"])
        d = time.perf_counter()
        pix, depth, R = project_points(ext, pose)
        col, aux = get_renderer().draw(world.mesh, pix, depth, normals @ R.T, world.uv, paint, sample_shading(r[2], "painted"), (size, size))
        e = time.perf_counter()
        finish(col, aux, bg, look, r[2])
        f = time.perf_counter()
        for k, dt in zip(acc, (b - a, c - b, d - c, e - d, f - e)):
            acc[k] += dt / n
    t.update(acc)
    samples = world.make(idx[:16])
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp)
        for sub in ds.SUBDIRS:
            (out / sub).mkdir()
        a = time.perf_counter()
        for s in samples:
            ds.write_sample(out, s, settings)
        t[f"write ({settings['image_format']} + npy + json)"] = (time.perf_counter() - a) / len(samples)
    t["_setup_s"] = setup
    return t


SYNTH2_KNOBS = {
    "head": {"hair_volume": [1.0, 1.15], "hair_height": [0.9, 1.1], "ears": 0.0},
    "exaggeration": {"artist": {"mouth_open": 0.0}, "augmented": {"mouth_open": 0.0}},
}
"""synth-3 settings that reproduce synth-2's samples."""


def end_to_end(num: int, size: int, workers: int, extra: dict | None = None) -> tuple[float, float]:
    """(samples/s including start-up, steady samples/s).

    Steady: the rate between the commit of the first chunk and the start of
    the last one (a chunk is ``batch_size`` samples); the head is worker
    start-up, and in the tail the last chunk may run with the other worker idle.
    """
    from cariface.synth import generate_dataset
    from cariface.synth.world import DEFAULT_SETTINGS

    batch = int(DEFAULT_SETTINGS["batch_size"])
    if num < 4 * batch:
        raise SystemExit(f"--num must be at least {4 * batch} (four chunks) for a steady rate")
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "ds"
        t0 = time.perf_counter()
        generate_dataset(out, num, seed=0, progress=False, image_size=size, workers=workers, **(extra or {}))
        total = time.perf_counter() - t0
        stamps = sorted(p.stat().st_mtime for p in (out / "meta").iterdir())
    a, b = stamps[batch - 1], stamps[num - batch - 1]
    return num / total, (num - 2 * batch) / max(b - a, 1e-9)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--num", type=int, default=768)
    ap.add_argument("--size", type=int, default=224)
    ap.add_argument("--skip-stages", action="store_true")
    ap.add_argument("--compare-v2", action="store_true", help="also time synth-2's knobs (2 workers)")
    ap.add_argument("--compare-proportions", action="store_true",
                    help="also time the transfer recipe's caricature proportions (2 workers)")
    ap.add_argument("--compare-body", action="store_true",
                    help="also time the transfer recipe's necks and clothes (2 workers)")
    ap.add_argument("--compare-accessories", action="store_true",
                    help="also time glasses (p 0.5) and hats (p 0.25) (2 workers)")
    ap.add_argument("--compare-teeth", action="store_true",
                    help="also time rows of teeth on 60 %% of the mouths (2 workers)")
    ap.add_argument("--compare-fringe", action="store_true",
                    help="also time fringes on half the heads with hair (2 workers)")
    ap.add_argument("--compare-forehead", action="store_true",
                    help="also time skin foreheads on 70 %% of the heads (2 workers)")
    a = ap.parse_args()
    warnings.filterwarnings("ignore")
    if not a.skip_stages:
        t = stage_breakdown(a.size)
        print(f"setup of one world (face model, basis DRs, GL context): {t.pop('_setup_s'):.2f} s")
        total = sum(t.values())
        for k, v in t.items():
            print(f"  {k:34s} {1e3 * v:7.2f} ms/sample")
        print(f"  {'sum':34s} {1e3 * total:7.2f} ms/sample  -> {1 / total:.1f} samples/s/core")
    rates = {}
    for w in (1, 2):
        r, s = end_to_end(a.num, a.size, w)
        rates[w] = s
        print(f"workers={w}: {r:6.1f} samples/s end to end ({a.num} samples, start-up included), "
              f"{s:6.1f} samples/s steady")
    print(f"2 workers vs 1: {rates[2] / rates[1]:.2f}x; vs goal {GOAL:.0f}/s on 2 cores: {rates[2] / GOAL:.2f}")
    if a.compare_v2:
        r, s = end_to_end(a.num, a.size, 2, SYNTH2_KNOBS)
        print(f"synth-2 knobs, workers=2: {s:6.1f} samples/s steady; synth-3 / synth-2: {rates[2] / s:.2f}")
    from cariface.synth.world import experiment_settings

    # one part at a time: (flag, world settings, label)
    parts = [(a.compare_proportions, lambda: {"exaggeration": experiment_settings("transfer")["exaggeration"]},
              "with caricature proportions"),
             (a.compare_body, lambda: {"body": experiment_settings("transfer")["body"]},
              "with the recipe's necks and clothes"),
             (a.compare_forehead, lambda: {"head": {"forehead": 0.7}}, "with foreheads on 70 % of the heads"),
             (a.compare_accessories, lambda: {"accessories": {"glasses": 0.5, "hat": 0.25}},
              "with glasses on half the samples and hats on a quarter"),
             (a.compare_teeth, lambda: {"teeth": {"rows": 0.6}}, "with rows of teeth on 60 % of the mouths"),
             (a.compare_fringe, lambda: {"fringe": {"p": 0.5}}, "with fringes on half the heads with hair")]
    for on, knobs, label in parts:
        if not on:
            continue
        r, s = end_to_end(a.num, a.size, 2, knobs())
        print(f"{label}, workers=2: {s:6.1f} samples/s steady; vs without: {s / rates[2]:.2f}; vs goal: {s / GOAL:.2f}")


if __name__ == "__main__":
    main()
