"""``python -m cariface.fit``: fit a 3D model to a landmark-only folder and write the release layout.

    python -m cariface.fit data.root=DIR out=OUT                 # the DR space (default)
    python -m cariface.fit data.root=DIR out=OUT shape=linear_id_exp fit.max_iter=30
    python -m cariface.train data=release data.root=OUT          # then train on it

Rerunning the same command resumes (committed images are skipped). docs/fitting.md
"""

from __future__ import annotations

import logging

import hydra
from omegaconf import DictConfig, OmegaConf

from cariface.fit.dataset import fit_folder

log = logging.getLogger("cariface.fit")


def run(cfg: DictConfig) -> dict:
    """Fit ``cfg.data.root`` into ``cfg.out`` (see :func:`cariface.fit.dataset.fit_folder`)."""
    opts = OmegaConf.to_container(cfg.fit, resolve=True) if cfg.get("fit") else {}
    ref = OmegaConf.to_container(cfg.reference, resolve=True) if cfg.get("reference") else None
    summary = fit_folder(cfg.data.root, cfg.out, str(cfg.shape), batch_size=int(cfg.batch_size),
                         test_fraction=float(cfg.data.test_fraction), test_list=cfg.data.get("test_list"),
                         on_bad_sample=str(cfg.data.on_bad_sample), progress=bool(cfg.progress),
                         fit_options=opts, reference=ref)
    print(f"fitted {summary['fitted']} image(s), {summary['skipped_existing']} already done, "
          f"{len(summary['bad'])} bad; train {summary['train']}, test {summary['test']}; outputs in {cfg.out} "
          f"(per-image residuals: {cfg.out}/fit_residuals.csv)", flush=True)
    return summary


@hydra.main(config_path="../conf", config_name="fit", version_base="1.3")
def main(cfg: DictConfig) -> None:
    run(cfg)


if __name__ == "__main__":
    main()
