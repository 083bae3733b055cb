"""Checkpoints of the package: their entries, and the plain network rebuilt from one without Lightning.

A checkpoint (written by Lightning through ``CariFaceModule.on_save_checkpoint``) carries the
hyper-parameters (plain types), the state dict, the template arrays (:data:`TEMPLATE_KEY`,
tensors), the module's class (:data:`MODULE_KEY`), the network's class (:data:`NETWORK_KEY`)
and the input spec (``cariface_input``, :mod:`cariface.model.input_spec`), so a model loads
with ``torch.load(..., weights_only=True)`` without the dataset or the asset cache.

:func:`load_network` builds the :class:`~cariface.model.network.CariFaceNet` (or a Table 2 row's
network) the Predictor, the export and the real-transfer scores run; this module imports no
Lightning. :func:`cariface.model.module_classes.load_module` rebuilds the LightningModule
(evaluate, tests) from the same entries.

Older checkpoints (docs/architecture.md, "Back-compatibility"): state-dict keys without the
``net.`` prefix (written before the network moved into ``CariFaceModule.net``) are renamed by
:func:`upgrade_state_dict`; class names of the Table 2 rows' former home (``cariface.eval.*``)
are mapped by :data:`LEGACY_MODULES`; a checkpoint without :data:`NETWORK_KEY` gets its
network from its module's class (:data:`LEGACY_NETWORKS`), one without :data:`MODULE_KEY` is a
``CariFaceModule``.
"""

from __future__ import annotations

from pathlib import Path

import torch

from cariface.geometry.template import Template, template_from_tensors
from cariface.model.baselines.dan import DANNet
from cariface.model.baselines.networks import FixedDRPCANet, LandmarkPCANet, VertexPCANet
from cariface.model.baselines.vcnn import VCNNNet
from cariface.model.hparams import network_settings
from cariface.model.network import CariFaceNet
from cariface.utils.safe_load import safe_torch_load
from cariface.utils.targets import build_optimizer, check_no_targets

TEMPLATE_KEY = "cariface_template"
MODULE_KEY = "cariface_module"
NETWORK_KEY = "cariface_network"
DEFAULT_MODULE = "cariface.model.module.CariFaceModule"
NET_PREFIX = "net."

NETWORK_CLASSES = (CariFaceNet, FixedDRPCANet, VertexPCANet, LandmarkPCANet, DANNet, VCNNNet)
"""The networks a checkpoint's :data:`NETWORK_KEY` may name (the allow-list :func:`load_network` builds from)."""

LEGACY_MODULES = {
    "cariface.eval.representations.FixedDRPCAModule": "cariface.model.baselines.modules.FixedDRPCAModule",
    "cariface.eval.representations.VertexPCAModule": "cariface.model.baselines.modules.VertexPCAModule",
    "cariface.eval.representations.LandmarkPCAModule": "cariface.model.baselines.modules.LandmarkPCAModule",
    "cariface.eval.ert_module.ERTModule": "cariface.model.baselines.ert.ERTModule",
}
"""Module class names of checkpoints written while the Table 2 rows lived in ``cariface.eval`` -> today's."""

LEGACY_NETWORKS = {
    DEFAULT_MODULE: CariFaceNet,
    "cariface.model.baselines.modules.FixedDRPCAModule": FixedDRPCANet,
    "cariface.model.baselines.modules.VertexPCAModule": VertexPCANet,
    "cariface.model.baselines.modules.LandmarkPCAModule": LandmarkPCANet,
}
"""The network of a checkpoint written before :data:`NETWORK_KEY` existed, by its (mapped) module class."""


def class_name(obj) -> str:
    """The dotted class name of ``obj`` that a checkpoint records (:data:`MODULE_KEY`, :data:`NETWORK_KEY`)."""
    cls = type(obj)
    return f"{cls.__module__}.{cls.__qualname__}"


def load_checkpoint(path: str | Path) -> dict:
    """torch.load a Lightning checkpoint with ``weights_only=True`` (FileNotFoundError / ValueError on bad input)."""
    p = Path(path).expanduser()
    ckpt = safe_torch_load(p)
    if not isinstance(ckpt, dict) or "state_dict" not in ckpt or "hyper_parameters" not in ckpt:
        raise ValueError(f"checkpoint {p} is not a CariFaceModule checkpoint (no state_dict/hyper_parameters)")
    return ckpt


def module_name(ckpt: dict, where: str = "checkpoint") -> str:
    """The checkpoint's module class name, former names mapped to today's (a ``CariFaceModule`` without one)."""
    target = ckpt.get(MODULE_KEY, DEFAULT_MODULE)
    if not isinstance(target, str):
        raise ValueError(f"{where}: {MODULE_KEY} must be a class name string, got {type(target).__name__}")
    return LEGACY_MODULES.get(target, target)


def upgrade_state_dict(state: dict) -> dict:
    """A network module's state dict with the ``net.`` prefix: keys written before the network moved
    into ``CariFaceModule.net`` (``encoder.*``, ``decoder.*``, ...) get it; today's come back as they are."""
    if any(k.startswith(NET_PREFIX) for k in state):
        return state
    return {NET_PREFIX + k: v for k, v in state.items()}


def checked_hparams(ckpt: dict, where: str = "checkpoint") -> dict:
    """The hyper-parameters of a network checkpoint, checked before anything is built.

    Raises:
        ValueError: a ``_target_`` outside ``optimizer``, an optimizer that is not a ``torch.optim``
            class, or a checkpoint from before the honest-evaluation change (no ``eval_contour``).
    """
    hp = dict(ckpt["hyper_parameters"])
    check_no_targets(hp, where=f"{where} hyper-parameters")
    if hp.get("optimizer") is not None:  # fail at load, not at the first fit, on a foreign optimizer target
        build_optimizer(hp["optimizer"], [torch.zeros(1, requires_grad=True)])
    if "eval_contour" not in hp:
        # its decoder had a ReLU in front of the PCA layer; these weights would load
        # into today's decoder without error and predict something else
        raise ValueError(
            f"{where} predates the honest-evaluation change (issue #9: no ReLU before the PCA layer, "
            "model.eval_contour); its decoder differs from today's: retrain it"
        )
    hp["encoder"] = dict(hp.get("encoder") or {}, weights=None)  # the state dict supplies the weights
    return hp


def checkpoint_template(ckpt: dict) -> Template:
    """The template a checkpoint was trained on: its arrays, or (older checkpoints) its spec resolved."""
    if TEMPLATE_KEY in ckpt:
        return template_from_tensors(ckpt[TEMPLATE_KEY])
    # only checkpoints older than the template entry come here; the asset package (and the
    # plotting it imports) stays off the path of every other load
    from cariface.assets.templates import load_template

    return load_template(ckpt["hyper_parameters"]["template"])


def network_class(ckpt: dict, where: str = "checkpoint") -> type[CariFaceNet]:
    """The network class a checkpoint names (:data:`NETWORK_KEY`, else by its module, :data:`LEGACY_NETWORKS`)."""
    allowed = {f"{c.__module__}.{c.__qualname__}": c for c in NETWORK_CLASSES}
    name = ckpt.get(NETWORK_KEY)
    if name is None:
        module = module_name(ckpt, where)
        if module not in LEGACY_NETWORKS:
            raise ValueError(f"{where}: a {module.rpartition('.')[2]} checkpoint holds no network "
                             "(load it with cariface.model.module_classes.load_module)")
        return LEGACY_NETWORKS[module]
    if name not in allowed:
        raise ValueError(f"{where}: network {name!r} is not allowed: expected one of {sorted(allowed)}")
    return allowed[name]


def network_from_checkpoint(ckpt: dict, where: str = "checkpoint",
                            map_location: str | torch.device = "cpu") -> CariFaceNet:
    """The network of a loaded checkpoint dict with its weights, in eval mode (see :func:`load_network`)."""
    cls = network_class(ckpt, where)
    hp = checked_hparams(ckpt, where)
    net = cls(checkpoint_template(ckpt), **network_settings(hp))
    state = upgrade_state_dict(ckpt["state_dict"])
    net.load_state_dict({k[len(NET_PREFIX):]: v for k, v in state.items() if k.startswith(NET_PREFIX)})
    return net.to(map_location).eval()


def load_network(path: str | Path, map_location: str | torch.device = "cpu") -> CariFaceNet:
    """The plain network of a checkpoint file (``weights_only=True``; no Lightning, dataset or asset cache).

    Args:
        path: checkpoint file.
        map_location: device for the weights.
    Returns:
        the network in eval mode: a :class:`CariFaceNet` or a Table 2 row's network.
    Raises:
        FileNotFoundError / ValueError: no such file, not a checkpoint of the package, an unknown
            network class, or a method without a network (ERT).
    """
    return network_from_checkpoint(load_checkpoint(path), f"checkpoint {path}", map_location)
