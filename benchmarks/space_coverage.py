"""How much of a synthetic caricature set the n-mesh deformation space covers, and its PCA spectrum.

    .venv/bin/python benchmarks/space_coverage.py [--caricatures 50] [--pca-meshes 1000] [--out docs/img]

1. Reference set: the built-in face model's n = 100 meshes (each identity /
   expression direction at +-3 std), see ``cariface.space.reference_set``.
2. Targets: ``--caricatures`` synthetic caricatures from ``cariface.synth.shapes``
   (domain "artist": regional exaggeration, asymmetry, smooth bumps) and as many
   plain model faces (coefficients ~ N(0, 1)) for comparison.
3. Eq. 5 fit of each target; vertex RMSE of the decoded combination, relative to
   the target's bounding-box diagonal; the caricatures also against a reference set
   of ``--reference-caricatures`` other caricatures.
4. DR PCA (float64): of the fitted DRs of the caricatures (the paper's route) and of
   the encoded DRs of ``--pca-meshes`` caricatures; components reaching 95 % / 99 %.

Writes ``space_coverage.png``, ``pca_variance.png``, ``space_error_map.png`` and
``space_coverage.json`` to ``--out`` and prints the figures.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import torch


def caricatures(fm, dm, num: int, seed: int, domain: str = "artist") -> np.ndarray:
    from cariface.synth.shapes import ShapeSampler

    sampler = ShapeSampler(fm, deformation=dm)
    rng = np.random.default_rng(seed)
    params = [sampler.sample_params(rng, domain) for _ in range(num)]
    return np.concatenate([sampler.decode(params[k : k + 16]) for k in range(0, num, 16)])


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--caricatures", type=int, default=50)
    ap.add_argument("--pca-meshes", type=int, default=1000)
    ap.add_argument("--reference-caricatures", type=int, default=100)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", type=Path, default=Path("docs/img"))
    args = ap.parse_args(argv)

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from cariface.assets import load_face_model
    from cariface.geometry import DeformationModel
    from cariface.space.reference_weights import fit_meshes
    from cariface.space.pca import DRPCA
    from cariface.space.reference_set import builtin_reference_set, encode_meshes, reference_set_from_meshes

    fm = load_face_model()
    dm = DeformationModel(fm.template)
    ref = builtin_reference_set(fm, dm=dm)
    cari = caricatures(fm, dm, args.caricatures, args.seed)
    plain = fm.sample(np.random.default_rng(args.seed + 1), args.caricatures)
    t0 = time.perf_counter()
    fit_c = fit_meshes(cari, ref, dm)
    fit_p = fit_meshes(plain, ref, dm)
    fit_s = (time.perf_counter() - t0) / (2 * args.caricatures)
    # The same caricatures against a reference set of other caricatures (what the release's
    # own training meshes would give): reference_set_from_meshes on --reference-caricatures.
    ref_c = reference_set_from_meshes(caricatures(fm, dm, args.reference_caricatures, args.seed + 3), fm.template, dm=dm)
    fit_cc = fit_meshes(cari, ref_c, dm)
    enc_c = dm.decode(dm.encode(torch.as_tensor(cari)))  # the DR round trip alone, for scale
    cc = torch.as_tensor(cari - cari.mean(1, keepdims=True))
    diag = (cc.amax(1) - cc.amin(1)).norm(dim=-1)
    rt_rel = ((enc_c - cc) ** 2).sum(-1).mean(-1).sqrt() / diag

    pca_fit = DRPCA().fit(fit_c.dr)
    many = caricatures(fm, dm, args.pca_meshes, args.seed + 2)
    pca_enc = DRPCA().fit(encode_meshes(dm, many))

    def pct(x):
        return [float(np.percentile(x, q)) for q in (50, 90, 100)]

    res = {
        "command": "python benchmarks/space_coverage.py " + " ".join(f"--{k.replace('_', '-')} {v}" for k, v in vars(args).items()),
        "num_vertices": fm.num_vertices,
        "reference_meshes": ref.num_meshes,
        "caricature_rel_rmse_pct_p50_p90_max": [100 * v for v in pct(fit_c.rel_rmse.numpy())],
        "caricature_vs_caricature_reference_rel_rmse_pct_p50_p90_max": [100 * v for v in pct(fit_cc.rel_rmse.numpy())],
        "plain_face_rel_rmse_pct_p50_p90_max": [100 * v for v in pct(fit_p.rel_rmse.numpy())],
        "caricature_dr_round_trip_rel_rmse_pct_p50": 100 * float(rt_rel.median()),
        "caricature_energy_ratio_p50": float((fit_c.energy / fit_c.initial_energy).median()),
        "fit_seconds_per_mesh_this_run": fit_s,
        "pca_fitted": {"meshes": args.caricatures, "rank": pca_fit.n_components,
                       "k95": pca_fit.n_components_for(0.95), "k99": pca_fit.n_components_for(0.99)},
        "pca_encoded": {"meshes": args.pca_meshes, "rank": pca_enc.n_components,
                        "k95": pca_enc.n_components_for(0.95), "k99": pca_enc.n_components_for(0.99)},
    }
    args.out.mkdir(parents=True, exist_ok=True)

    fig, ax = plt.subplots(figsize=(6, 3.5))
    bins = np.linspace(0, 100 * max(float(fit_c.rel_rmse.max()), float(fit_p.rel_rmse.max())) * 1.05, 40)
    ax.hist(100 * fit_p.rel_rmse.numpy(), bins=bins, alpha=0.6, label=f"plain model faces, built-in set (N={args.caricatures})")
    ax.hist(100 * fit_c.rel_rmse.numpy(), bins=bins, alpha=0.6, label=f"caricatures, built-in set (N={args.caricatures})")
    ax.hist(100 * fit_cc.rel_rmse.numpy(), bins=bins, alpha=0.6,
            label=f"caricatures, set of {args.reference_caricatures} other caricatures")
    ax.axvline(100 * float(rt_rel.median()), color="k", ls="--", lw=1, label="DR round trip alone (median)")
    ax.set_xlabel("vertex RMSE of the fitted combination, % of bbox diagonal")
    ax.set_ylabel("meshes")
    ax.set_title("Eq. 5 fit: vertex error of the fitted combination")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(args.out / "space_coverage.png", dpi=120)
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(6, 3.5))
    for pca, label in ((pca_fit, f"fitted DRs, {args.caricatures} caricatures"),
                       (pca_enc, f"encoded DRs, {args.pca_meshes} caricatures")):
        cum = np.cumsum(pca.explained_variance_ratio)
        ax.plot(np.arange(1, len(cum) + 1), cum, label=label)
    for y in (0.95, 0.99):
        ax.axhline(y, color="grey", lw=0.8, ls=":")
    ax.set_xscale("log")
    ax.set_xlabel("components")
    ax.set_ylabel("cumulative explained variance")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(args.out / "pca_variance.png", dpi=120)
    plt.close(fig)

    err = ((fit_c.vertices - cc) ** 2).sum(-1).sqrt().mean(0).numpy() / float(diag.mean()) * 100
    v = fm.template.vertices
    fig, ax = plt.subplots(figsize=(4.5, 4.5))
    sc = ax.scatter(v[:, 0], v[:, 1], c=err, s=2, cmap="magma")
    fig.colorbar(sc, ax=ax, label="mean vertex error, % of bbox diagonal")
    ax.set_aspect("equal")
    ax.set_axis_off()
    ax.set_title("where the span misses the caricatures")
    fig.tight_layout()
    fig.savefig(args.out / "space_error_map.png", dpi=120)
    plt.close(fig)

    (args.out / "space_coverage.json").write_text(json.dumps(res, indent=2) + "\n")
    print(json.dumps(res, indent=2))


if __name__ == "__main__":
    main()
