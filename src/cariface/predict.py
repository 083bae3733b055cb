"""``python -m cariface.predict ckpt_path=CKPT input=IMAGE_OR_FOLDER out=DIR``: files from pictures.

Thin Hydra main over :meth:`cariface.api.Predictor.save_folder` (see
``conf/predict.yaml`` for the settings and :mod:`cariface.inference.prediction` for the
files). Exits with status 1 when no image could be processed.
"""

from __future__ import annotations

import logging
import sys
from pathlib import Path

import hydra
from omegaconf import DictConfig

from cariface.api import Predictor, list_images
from cariface.data.formats import read_image, read_landmarks

log = logging.getLogger("cariface.predict")


def run(cfg: DictConfig) -> dict:
    """Predict ``cfg.input`` into ``cfg.out``; returns the summary dict."""
    passes = cfg.get("refine_passes")
    pred = Predictor.from_checkpoint(cfg.ckpt_path, device=cfg.get("device", "cpu"), detector=cfg.get("detector"),
                                     refine_passes=None if passes is None else int(passes),
                                     refine_context=cfg.get("refine_context"),
                                     refine_tol=cfg.get("refine_tol", "checkpoint"),
                                     network_batch=cfg.get("network_batch", "auto"),
                                     mesh_fit=cfg.get("mesh_fit", "fit"))
    out = Path(cfg.out)
    if cfg.get("box") is not None or cfg.get("landmarks") is not None:
        paths = list_images(cfg.input)
        if len(paths) != 1 or not Path(cfg.input).is_file():
            raise ValueError(f"box= / landmarks= need a single image as input, got {cfg.input}")
        rgb = read_image(paths[0])
        lm = None if cfg.get("landmarks") is None else read_landmarks(cfg.landmarks)
        p = pred.predict(rgb, box=None if cfg.get("box") is None else list(cfg.box), landmarks=lm)
        p.save(out, paths[0].stem, rgb if cfg.overlay else None)
        summary = {"images": 1, "done": 1, "already_done": 0, "skipped": {}, "face_not_found": [],
                   "found_by": {p.box_source: [paths[0].name]}}
    else:
        summary = pred.save_folder(cfg.input, out, redo=bool(cfg.redo), overlay=bool(cfg.overlay),
                                   batch_size=int(cfg.batch_size), num_workers=int(cfg.num_workers),
                                   progress=bool(cfg.get("progress", True)))
    log.info("%d images: %d done, %d already done, %d skipped, %d with no face found (whole image used)",
             summary["images"], summary["done"], summary["already_done"], len(summary["skipped"]),
             len(summary["face_not_found"]))
    if summary.get("found_by"):
        log.info("face boxes by source: %s", ", ".join(f"{k} {len(v)}" for k, v in sorted(summary["found_by"].items())))
    for name, why in summary["skipped"].items():
        log.warning("skipped %s: %s", name, why)
    for name in summary["face_not_found"]:
        log.warning("no face found in %s: predicted on the whole image", name)
    return summary


@hydra.main(config_path="conf", config_name="predict", version_base="1.3")
def main(cfg: DictConfig) -> None:
    summary = run(cfg)
    if summary["done"] + summary["already_done"] == 0:
        log.error("no image could be processed")
        sys.exit(1)


if __name__ == "__main__":
    main()
