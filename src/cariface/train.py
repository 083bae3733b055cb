"""``python -m cariface.train``: train, validate and test the paper's network (Hydra main).

    python -m cariface.train +experiment=paper
    python -m cariface.train +experiment=demo
    python -m cariface.train -m '+experiment=glob(ablation_*)'
    python -m cariface.train -m data.use_augmented=true,false model.pca_init=true,false model.silhouette_update=true,false
    python -m cariface.train hydra.run.dir=outputs/myrun resume=auto      # resume a killed run
    python -m cariface.train -m '+experiment=glob(table2_*)' hydra.sweep.dir=outputs/multiruns/table2
        # run again as is to continue it: finished jobs are skipped, the others resume

Each run directory holds .hydra/ (resolved config), job.json (finished or not), checkpoints/,
metrics.json, test_per_image.csv, ced.png, test_grid.png and the logger folders. docs/training.md
"""

from __future__ import annotations

import logging
from typing import Any

import hydra
import lightning as L
from omegaconf import DictConfig, OmegaConf

from cariface.eval.report import run_summary
from cariface.utils.checkpoint_io import AtomicCheckpointIO
from cariface.utils.job_state import JobRecorder, current_job, plan_job
from cariface.utils.run import instantiate_list, resume_checkpoint, task_wrapper

log = logging.getLogger("cariface.train")


def trainer_overrides(trainer_cfg: DictConfig) -> dict[str, Any]:
    """Trainer arguments that the machine forces over the config.

    ``sync_batchnorm`` (``trainer/ddp.yaml``) only works on CUDA modules: on a CPU run,
    e.g. ``trainer=ddp trainer.accelerator=cpu`` (gloo), it is switched off, so each
    rank keeps its own BatchNorm statistics (DDP still averages the gradients).
    """
    import torch

    accel = str(trainer_cfg.get("accelerator", "auto"))
    on_cuda = accel in ("gpu", "cuda") or (accel == "auto" and torch.cuda.is_available())
    if trainer_cfg.get("sync_batchnorm", False) and not on_cuda:
        log.info("trainer.sync_batchnorm=true needs CUDA; off on accelerator=%s", accel)
        return {"sync_batchnorm": False}
    return {}


def build_model(model_cfg: DictConfig, template=None):
    """The LightningModule of ``model_cfg`` (``_target_`` + plain arguments) on ``template``
    (the data module's Template; None: the module loads ``model_cfg.template``).

    Not ``hydra.utils.instantiate``: it would turn the Template dataclass into a
    config node; the optimizer node stays a plain dict that the module
    instantiates itself (so the hyper-parameters remain plain types).
    """
    from cariface.model.module_classes import module_class

    kwargs = OmegaConf.to_container(model_cfg, resolve=True)
    cls = module_class(kwargs.pop("_target_"))
    return cls(**kwargs, template_obj=template)


@task_wrapper
def train(cfg: DictConfig, objects: dict | None = None) -> tuple[dict, dict]:
    """Fit, then test the ``test_ckpt`` checkpoint (best on validation, or last). Returns (metrics, objects).

    A job started again in its folder (a multirun rerun; a single run with ``resume=auto``)
    goes by the folder's ``job.json`` (:mod:`cariface.utils.job_state`): a finished job is
    skipped (nothing is built or written; its ``metrics.json`` figures are returned), any
    other resumes from ``checkpoints/last.ckpt``.
    """
    objects = objects if objects is not None else {}
    out = cfg.paths.output_dir
    overrides, multirun = current_job()
    plan = plan_job(out, overrides, cfg.get("resume"), multirun)
    if plan.reason:
        log.info("%s", plan.reason)
    if plan.skip:
        metrics = _finished_metrics(out)
        print(run_summary(metrics, out), flush=True)
        return metrics, objects
    # a missing, truncated or unsafe checkpoint is reported before any data is generated
    ckpt_path = resume_checkpoint(cfg.get("ckpt_path"), plan.resume, out)
    with JobRecorder(out, overrides) as job:
        metrics, trainer = _fit_and_test(cfg, ckpt_path, objects)
        if not trainer.interrupted and not trainer.fast_dev_run:
            job.finish(global_step=int(trainer.global_step))
    print(run_summary(metrics, out), flush=True)
    return metrics, objects


def _finished_metrics(run_dir: str) -> dict:
    from pathlib import Path

    from cariface.eval.report import read_metrics_json

    path = Path(run_dir) / "metrics.json"
    return read_metrics_json(path) if path.is_file() else {}  # no file: the job ran with test=false


def _fit_and_test(cfg: DictConfig, ckpt_path: str | None, objects: dict):
    """Build data, model, callbacks and trainer (into ``objects``), fit from ``ckpt_path``, then test.

    Returns (metrics, trainer).
    """
    from hydra.utils import instantiate

    if cfg.get("seed") is not None:
        L.seed_everything(int(cfg.seed), workers=True)
    datamodule = instantiate(cfg.data)
    objects["datamodule"] = datamodule
    datamodule.prepare_data()
    model = build_model(cfg.model, getattr(datamodule, "template", None))
    objects["model"] = model
    callbacks = instantiate_list(cfg.get("callbacks"))
    loggers = instantiate_list(cfg.get("logger"))
    objects["loggers"] = loggers
    trainer = instantiate(cfg.trainer, callbacks=callbacks, logger=loggers or False, plugins=[AtomicCheckpointIO()],
                          **trainer_overrides(cfg.trainer))
    objects["trainer"] = trainer
    for lg in loggers:
        try:
            lg.log_hyperparams(OmegaConf.to_container(cfg, resolve=True))
        except Exception as exc:  # noqa: BLE001
            log.warning("could not log hyper-parameters to %s: %s", type(lg).__name__, exc)

    if cfg.get("train", True):
        # resumed at its last step (killed in its test), fit returns at once and the test follows
        trainer.fit(model, datamodule=datamodule, ckpt_path=ckpt_path)
        if not trainer.interrupted and not trainer.fast_dev_run:
            # the last step's checkpoint (the periodic one may lag behind by up to N steps)
            trainer.save_checkpoint(f"{cfg.paths.output_dir}/checkpoints/last.ckpt")
    train_metrics = {k: float(v) for k, v in trainer.callback_metrics.items()}

    test_metrics: dict[str, float] = {}
    if cfg.get("test", True):
        best = test_checkpoint(cfg, callbacks)
        trainer.test(model, datamodule=datamodule, ckpt_path=best, weights_only=True) if best else trainer.test(
            model, datamodule=datamodule
        )
        test_metrics = {k: float(v) for k, v in trainer.callback_metrics.items()}
        for cb in callbacks:
            if getattr(cb, "metrics", None):
                test_metrics.update(cb.metrics)
    return {**train_metrics, **test_metrics}, trainer


def test_checkpoint(cfg: DictConfig, callbacks: list) -> str | None:
    """The checkpoint to test: ``test_ckpt: best`` (chosen on val/nme_iod) or ``last``.

    ``last`` is the paper's protocol (a fixed number of steps, that model): the
    run's ``checkpoints/last.ckpt``. None (test the current weights) when the file is missing.
    """
    from pathlib import Path

    which = str(cfg.get("test_ckpt", "best"))
    if which not in ("best", "last"):
        raise ValueError(f"test_ckpt must be 'best' or 'last', got {which!r}")
    path = None
    if which == "last":
        last = Path(cfg.paths.output_dir) / "checkpoints" / "last.ckpt"
        path = str(last) if last.is_file() else None
    else:
        for cb in callbacks:  # the checkpoint callback that monitors a metric (val/nme_iod)
            if isinstance(cb, L.pytorch.callbacks.ModelCheckpoint) and cb.monitor and cb.best_model_path:
                path = cb.best_model_path
    if path is None:
        log.warning("no %s checkpoint: testing the current weights", which)
    return path


@hydra.main(config_path="conf", config_name="train", version_base="1.3")
def main(cfg: DictConfig) -> None:
    # No optimized_metric: no sweeper optimises a value here (multiruns are grids summarised by
    # SweepSummary); an hparams_search/ group would add it back together with its sweeper.
    train(cfg)


if __name__ == "__main__":
    main()
