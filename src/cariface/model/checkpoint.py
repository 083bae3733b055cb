"""Rebuilding a module of the package from a checkpoint alone.

Checkpoints carry the hyper-parameters (plain types), the template arrays
(``checkpoint["cariface_template"]``, tensors) and the module's class
(``checkpoint["cariface_module"]``, a dotted name), so a model loads with
``torch.load(..., weights_only=True)`` without the dataset or the asset cache.
The class must be one of :data:`cariface.utils.targets.MODULE_CLASSES` (the
network and the Table 2 rows: V-PCA, L-PCA, DR-PCA, ERT); a checkpoint without
the key predates it and is a :class:`CariFaceModule`.
"""

from __future__ import annotations

from pathlib import Path

import torch

TEMPLATE_KEY = "cariface_template"
MODULE_KEY = "cariface_module"
DEFAULT_MODULE = "cariface.model.module.CariFaceModule"


def module_target(module) -> str:
    """The dotted class name a checkpoint of ``module`` records under :data:`MODULE_KEY`."""
    cls = type(module)
    return f"{cls.__module__}.{cls.__qualname__}"


def load_checkpoint(path: str | Path) -> dict:
    """torch.load a Lightning checkpoint with ``weights_only=True`` (FileNotFoundError / ValueError on bad input)."""
    from cariface.utils.checkpoint_io import safe_torch_load

    p = Path(path).expanduser()
    ckpt = safe_torch_load(p)
    if not isinstance(ckpt, dict) or "state_dict" not in ckpt or "hyper_parameters" not in ckpt:
        raise ValueError(f"checkpoint {p} is not a CariFaceModule checkpoint (no state_dict/hyper_parameters)")
    return ckpt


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
    from cariface.assets.templates import load_template
    from cariface.model.module import CariFaceModule

    from cariface.utils.targets import build_optimizer, check_no_targets, module_class

    ckpt = load_checkpoint(path)
    target = ckpt.get(MODULE_KEY, DEFAULT_MODULE)
    if not isinstance(target, str):
        raise ValueError(f"checkpoint {path}: {MODULE_KEY} must be a class name string, got {type(target).__name__}")
    try:
        cls = module_class(target)
    except ValueError as err:
        raise ValueError(f"checkpoint {path}: {err}") from None
    hp = dict(ckpt["hyper_parameters"])
    check_no_targets(hp, where=f"checkpoint {path} hyper-parameters")
    if not issubclass(cls, CariFaceModule):
        return cls.from_checkpoint_dict(ckpt, overrides=overrides, map_location=map_location, where=str(path))
    if hp.get("optimizer") is not None:  # fail at load, not at the first fit, on a foreign optimizer target
        build_optimizer(hp["optimizer"], [torch.zeros(1, requires_grad=True)])
    if "eval_contour" not in hp:
        # its decoder had a ReLU in front of the PCA layer; these weights would load
        # into today's decoder without error and predict something else
        raise ValueError(
            f"checkpoint {path} predates the honest-evaluation change (issue #9: no ReLU before the PCA layer, "
            "model.eval_contour); its decoder differs from today's: retrain it"
        )
    hp["encoder"] = dict(hp.get("encoder") or {}, weights=None)  # the state dict supplies the weights
    hp.update(overrides or {})
    tpl = load_template(ckpt[TEMPLATE_KEY]) if TEMPLATE_KEY in ckpt else None
    model = cls(**hp, template_obj=tpl)
    model.load_state_dict(ckpt["state_dict"])
    return model.to(map_location).eval()
