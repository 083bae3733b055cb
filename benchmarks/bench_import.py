"""Start-up cost of the facade: ``import torch`` against ``import cariface.api``, fresh interpreters, interleaved.

    .venv/bin/python benchmarks/bench_import.py [--rounds 9]

Each round starts one interpreter that imports torch and one that imports cariface.api
(which imports torch itself), in alternating order, and each measures its own import with
``time.perf_counter`` (interpreter start-up left out). Prints the median of each and their
ratio; the target is within 1.3x (a prediction should not wait for the training stack).
The figures go in docs/benchmarks.md.
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import sys

TIMED = "import time; t = time.perf_counter(); import {module}; print(time.perf_counter() - t)"


def import_seconds(module: str) -> float:
    """Seconds a fresh interpreter takes to import ``module``."""
    res = subprocess.run([sys.executable, "-c", TIMED.format(module=module)], capture_output=True, text=True,
                         check=True)
    return float(res.stdout.strip().splitlines()[-1])


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--rounds", type=int, default=9, help="interpreters per module (interleaved)")
    args = ap.parse_args(argv)
    times: dict[str, list[float]] = {"torch": [], "cariface.api": []}
    for r in range(args.rounds):
        order = list(times) if r % 2 == 0 else list(times)[::-1]
        for module in order:
            times[module].append(import_seconds(module))
    med = {m: statistics.median(t) for m, t in times.items()}
    for m, t in times.items():
        print(f"import {m:13s} median {med[m]:.2f} s  (min {min(t):.2f}, max {max(t):.2f}, {len(t)} interpreters)")
    print(f"ratio cariface.api / torch: {med['cariface.api'] / med['torch']:.2f}x (target: within 1.3x)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
