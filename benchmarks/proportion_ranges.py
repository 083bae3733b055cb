"""Landmark ratios of a synthetic world beside those of a real landmark folder (a check of ranges).

    python benchmarks/proportion_ranges.py [--real ../shared/reference/caricature_data_dev]
                                           [--experiment transfer] [--num 600] [--proportions 1.0]

Generates ``--num`` samples (64 px; the labels do not depend on the image size) of
the default world or of an experiment's ``data.synthetic`` world, keeps the faces
whose nose tip sits near the middle of the contour (nearly frontal, like the real
faces kept), and prints median and 5th / 95th percentiles of feature sizes over the
inter-ocular distance (outer eye corners), in the eye-corner frame of
``label_convention.py`` (eye line level).
``--proportions P`` overrides the caricature-proportions probability of both domains
(0: synth-3's faces). The real folder is only read for this printout: it is the
check of ranges docs/sim2real.md describes, never an input of the generator.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from label_convention import eye_frame  # noqa: E402  (the sibling script's frame)

RATIOS = {
    "nose width (31-35)": lambda p: p[35, 0] - p[31, 0],
    "mouth width (48-54)": lambda p: np.linalg.norm(p[48] - p[54]),
    "face height (brows to chin)": lambda p: p[8, 1] - p[17:27, 1].mean(),
    "chin (57-8)": lambda p: p[8, 1] - p[57, 1],
    "contour width at the eyes (0-16)": lambda p: np.linalg.norm(p[0] - p[16]),
    "eye width": lambda p: (np.linalg.norm(p[36] - p[39]) + np.linalg.norm(p[42] - p[45])) / 2,
}
FRONTAL = 0.08  # |nose tip offset from the contour's middle| / contour width


def frontal(p: np.ndarray) -> bool:
    width = max(np.linalg.norm(p[0] - p[16]), 1e-9)
    return abs(p[30, 0] - (p[0, 0] + p[16, 0]) / 2) / width < FRONTAL


def summary(shapes: list[np.ndarray]) -> tuple[dict[str, tuple[float, float, float]], str]:
    """(name -> (median, 5th, 95th percentile) over the nearly frontal shapes, "KEPT of ALL")."""
    kept = [p for p in (eye_frame(np.asarray(s, dtype=np.float64)[:, :2]) for s in shapes) if frontal(p)]
    if not kept:
        raise ValueError("no nearly frontal face among the shapes")
    out = {}
    for name, f in RATIOS.items():
        v = np.array([f(p) for p in kept])
        out[name] = (float(np.median(v)), float(np.percentile(v, 5)), float(np.percentile(v, 95)))
    return out, f"{len(kept)} of {len(shapes)}"


def synthetic_shapes(num: int, experiment: str | None, proportions: float | None) -> list[np.ndarray]:
    from cariface.synth.dataset import generate_dataset
    from cariface.synth.world import experiment_settings

    settings = experiment_settings(experiment) if experiment else {}
    if proportions is not None:
        ex = settings.setdefault("exaggeration", {})
        for dom in ("artist", "augmented"):
            ex.setdefault(dom, {})["proportions"] = float(proportions)
    settings["image_size"] = 64
    with tempfile.TemporaryDirectory() as tmp:
        out = generate_dataset(Path(tmp) / "set", num, seed=1, progress=False, workers=1, **settings)
        return [np.load(f) for f in sorted((out / "landmarks").glob("*.npy"))]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--real", type=Path, default=Path("../shared/reference/caricature_data_dev"))
    ap.add_argument("--experiment", default=None)
    ap.add_argument("--num", type=int, default=600)
    ap.add_argument("--proportions", type=float, default=None)
    a = ap.parse_args()
    cols = {}
    if a.real.is_dir():
        from cariface.data.formats import read_landmarks

        cols[f"real ({a.real.name})"] = summary([read_landmarks(f) for f in sorted(a.real.glob("*.txt"))])
    cols["synthetic"] = summary(synthetic_shapes(a.num, a.experiment, a.proportions))
    print(f"{'ratio over the inter-ocular distance':36s} " + " ".join(f"{c:>26s}" for c in cols))
    for name in RATIOS:
        print(f"{name:36s} " + " ".join(f"{'%.2f [%.2f, %.2f]' % col[0][name]:>26s}" for col in cols.values()))
    print(f"{'nearly frontal faces kept':36s} " + " ".join(f"{col[1]:>26s}" for col in cols.values()))


if __name__ == "__main__":
    main()
