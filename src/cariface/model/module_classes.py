"""The LightningModules a config or a checkpoint may name, and a module rebuilt from a checkpoint.

A config's ``model._target_`` and a checkpoint's class name (``checkpoint["cariface_module"]``)
are data: they are resolved only against :data:`MODULE_CLASSES` (the network and the Table 2
rows, imported here directly), never imported by name. :func:`load_module` is the
LightningModule twin of :func:`cariface.model.checkpoint.load_network` (which needs no
Lightning): ``evaluate`` tests the module it returns with a Trainer.
"""

from __future__ import annotations

from pathlib import Path

import torch

from cariface.model.baselines.ert import ERTModule
from cariface.model.baselines.modules import FixedDRPCAModule, LandmarkPCAModule, VertexPCAModule
from cariface.model.baselines.regressor_modules import DANModule, VCNNModule
from cariface.model.checkpoint import (LEGACY_MODULES, TEMPLATE_KEY, checked_hparams, checkpoint_template,
                                       load_checkpoint, module_name, upgrade_state_dict)
from cariface.model.module import CariFaceModule
from cariface.utils.targets import check_no_targets

MODULE_CLASSES = (CariFaceModule, FixedDRPCAModule, VertexPCAModule, LandmarkPCAModule, ERTModule, DANModule,
                  VCNNModule)
"""The LightningModules a config's ``model._target_`` or a checkpoint may name (the paper's network and
the Table 2 rows, docs/training.md)."""


def module_class(target: str) -> type:
    """The LightningModule class named by ``target`` (a dotted name of :data:`MODULE_CLASSES`, or a former
    one of :data:`cariface.model.checkpoint.LEGACY_MODULES`); ValueError for anything else."""
    allowed = {f"{c.__module__}.{c.__qualname__}": c for c in MODULE_CLASSES}
    name = LEGACY_MODULES.get(target, target)
    if name not in allowed:
        raise ValueError(f"model _target_ {target!r} is not allowed: expected one of {sorted(allowed)}")
    return allowed[name]


def load_module(path: str | Path, overrides: dict | None = None, map_location: str | torch.device = "cpu"):
    """The checkpoint's module (its recorded class, from the allow-list) with its weights.

    Args:
        path: checkpoint file.
        overrides: hyper-parameters to change (e.g. ``{"silhouette_update": False}``).
        map_location: device for the weights.
    Returns:
        the module in eval mode: a :class:`CariFaceModule` or one of its Table 2 subclasses, or an
        ``ERTModule`` (whose class rebuilds itself with ``from_checkpoint_dict``).
    """
    ckpt = load_checkpoint(path)
    name = module_name(ckpt, f"checkpoint {path}")
    try:
        cls = module_class(name)
    except ValueError as err:
        raise ValueError(f"checkpoint {path}: {err}") from None
    if not issubclass(cls, CariFaceModule):
        check_no_targets(dict(ckpt["hyper_parameters"]), where=f"checkpoint {path} hyper-parameters")
        return cls.from_checkpoint_dict(ckpt, overrides=overrides, map_location=map_location, where=str(path))
    hp = checked_hparams(ckpt, f"checkpoint {path}")
    hp.update(overrides or {})
    # without the template entry the module resolves (and checks) its ``template`` spec itself
    model = cls(**hp, template_obj=checkpoint_template(ckpt) if TEMPLATE_KEY in ckpt else None)
    model.load_state_dict(upgrade_state_dict(ckpt["state_dict"]))
    return model.to(map_location).eval()
