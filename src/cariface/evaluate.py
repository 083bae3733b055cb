"""``python -m cariface.evaluate ckpt_path=CKPT data=...``: test a saved checkpoint.

Writes the same outputs as a training run's test (metrics.json with the
mean-shape baseline, test_per_image.csv, ced.png, test_grid.png) into its own
run directory. ``model.silhouette_update=true|false`` and
``metrics.auc_threshold`` / ``metrics.failure_threshold`` override the
checkpoint's settings. When the data folder has reference meshes (``alive/``; or
``callbacks.test_report.mesh_reference=DIR``), the test meshes are scored against them too
(``test/mesh_*``, ``test_mesh_per_image.csv``; docs/metrics.md).
"""

from __future__ import annotations

import inspect
import logging

import hydra
import lightning as L
from hydra.utils import get_class, instantiate
from omegaconf import DictConfig

from cariface.eval.report import run_summary
from cariface.model.checkpoint import load_checkpoint
from cariface.model.input_spec import InputSpec
from cariface.model.module_classes import load_module
from cariface.utils.checkpoint_io import AtomicCheckpointIO
from cariface.utils.run import instantiate_list, task_wrapper

log = logging.getLogger("cariface.evaluate")


@task_wrapper
def evaluate(cfg: DictConfig, objects: dict | None = None) -> tuple[dict, dict]:
    """Test ``cfg.ckpt_path`` on ``cfg.data`` (the module's test step: the network's one inference call).
    Returns (metrics, objects)."""
    objects = objects if objects is not None else {}
    if cfg.get("seed") is not None:
        L.seed_everything(int(cfg.seed), workers=True)
    overrides = {k: v for k, v in (cfg.get("model") or {}).items() if v is not None}
    model = load_module(cfg.ckpt_path, overrides=overrides)
    objects["model"] = model
    datamodule = instantiate(cfg.data, **checkpoint_data_overrides(cfg.ckpt_path, model, cfg.data))
    if callable(getattr(datamodule, "use_template", None)):
        datamodule.use_template(model.template)  # not through instantiate: Hydra would turn it into a dict
    objects["datamodule"] = datamodule
    datamodule.prepare_data()
    callbacks = instantiate_list(cfg.get("callbacks"))
    for cb in callbacks:
        if hasattr(cb, "extra"):
            cb.extra["ckpt_path"] = str(cfg.ckpt_path)
    loggers = instantiate_list(cfg.get("logger"))
    objects["loggers"] = loggers
    trainer = instantiate(cfg.trainer, callbacks=callbacks, logger=loggers or False, plugins=[AtomicCheckpointIO()])
    trainer.test(model, datamodule=datamodule)
    metrics = {k: float(v) for k, v in trainer.callback_metrics.items()}
    for cb in callbacks:
        if getattr(cb, "metrics", None):
            metrics.update(cb.metrics)
    print(run_summary(metrics, cfg.paths.output_dir), flush=True)
    from cariface.eval.real_mesh import summary_line

    if (line := summary_line(metrics)) is not None:  # the tested folder had reference meshes (alive/)
        print(line, flush=True)
    return metrics, objects


def checkpoint_data_overrides(ckpt_path, model, data_cfg) -> dict:
    """Data-module settings the checkpoint fixes: crop size and rule (its template is set by ``use_template``).

    The template matters for landmark-only sources: with it the data module
    gives (B, V, 3) zero meshes flagged absent instead of (B, 0, 3). Only the
    settings the configured data class accepts are passed (test data modules
    take fewer).
    """
    spec = InputSpec.from_checkpoint(load_checkpoint(ckpt_path))
    spec.check_normalisation()
    wanted = spec.data_overrides()
    params = inspect.signature(get_class(data_cfg._target_)).parameters
    out = {k: v for k, v in wanted.items() if k in params}
    for key in ("image_size", "crop_scale", "crop_mode", "border"):
        given = data_cfg.get(key)
        if key in out and given is not None and given != out[key]:
            log.info("data.%s=%s replaced by the checkpoint's %s", key, given, out[key])
    log.info("input from the checkpoint: %s; template %s", spec.data_overrides(), model.template.name)
    return out


@hydra.main(config_path="conf", config_name="evaluate", version_base="1.3")
def main(cfg: DictConfig) -> None:
    evaluate(cfg)


if __name__ == "__main__":
    main()
