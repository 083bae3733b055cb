"""Mesh solve benchmark: sparse Cholesky vs a dense precomputed inverse (what the official code does).

Prints, per template (built-in and, when ../shared is present, the paper's
6144-vertex mean face), for a batch of 32 in float32:
factorisation time, `solve` (T -> vertices, right-hand-side assembly included)
forward+backward for the sparse and the dense backend with their ratio, and
`decode` (DR -> vertices) forward+backward.

    python benchmarks/bench_solve.py [--batch 32] [--repeats 10] [--device cpu]
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import torch

from cariface.geometry import DeformationModel, load_template


def _timeit(fn, repeats: int) -> float:
    fn()  # warm-up
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        if torch.cuda.is_available():
            torch.cuda.synchronize()
        times.append(time.perf_counter() - t0)
    times.sort()
    return times[len(times) // 2]


def bench(name: str, tpl, batch: int, repeats: int, device: str) -> None:
    dev = torch.device(device)
    t0 = time.perf_counter()
    sparse = DeformationModel(tpl, backend="sparse")
    sparse.solver(dev)
    t_fact = time.perf_counter() - t0
    t0 = time.perf_counter()
    dense = DeformationModel(tpl, backend="dense")
    dense.solver(dev)
    t_inv = time.perf_counter() - t0

    torch.manual_seed(0)
    V = tpl.num_vertices
    dr = sparse.identity_dr(batch, torch.float32, dev) + 0.02 * torch.randn(batch, V, 9, device=dev)
    T0 = sparse.dr_to_transform(dr).detach()

    def step(dm, x, fn):
        x = x.clone().requires_grad_(True)
        out = fn(dm, x)
        out.square().sum().backward()

    solve = lambda dm, x: dm.solve(x)  # noqa: E731
    decode = lambda dm, x: dm.decode(x)  # noqa: E731
    ts = _timeit(lambda: step(sparse, T0, solve), repeats)
    td = _timeit(lambda: step(dense, T0, solve), repeats)
    tdec = _timeit(lambda: step(sparse, dr, decode), repeats)
    tdec_d = _timeit(lambda: step(dense, dr, decode), repeats)
    print(f"{name}: V={V}, batch={batch}, float32, device={device}, threads={torch.get_num_threads()}")
    print(f"  sparse factorisation (one-off, incl. system assembly) {t_fact * 1e3:8.1f} ms")
    print(f"  dense inverse (one-off)                              {t_inv * 1e3:8.1f} ms")
    print(f"  solve fwd+bwd   sparse {ts * 1e3:7.1f} ms   dense {td * 1e3:7.1f} ms   dense/sparse = {td / ts:5.2f}x")
    print(f"  decode fwd+bwd  sparse {tdec * 1e3:7.1f} ms   dense {tdec_d * 1e3:7.1f} ms")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--batch", type=int, default=32)
    p.add_argument("--repeats", type=int, default=10)
    p.add_argument("--device", default="cpu")
    args = p.parse_args()
    bench("built-in (bfm)", load_template("bfm"), args.batch, args.repeats, args.device)
    ref = Path(__file__).resolve().parents[1].parent / "shared" / "reference" / "caricatureface"
    if (ref / "mean_face.obj").exists():
        bench("paper mean_face", load_template(ref), args.batch, args.repeats, args.device)
    else:
        print(f"(paper template not found at {ref}; skipped)")


if __name__ == "__main__":
    main()
