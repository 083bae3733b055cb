"""Allow-lists for the ``_target_`` strings that reach code from configs and checkpoints.

A checkpoint's hyper-parameters are data from a file, and ``hydra.utils.instantiate``
calls whatever a ``_target_`` names (``shutil.copyfile`` as readily as
``torch.optim.Adam``). The module's parts are therefore built only from:

* :func:`optimizer_class`: the optimiser classes of ``torch.optim``;
* :func:`cariface.model.module_classes.module_class`: the package's own LightningModules;

and :func:`check_no_targets` rejects a ``_target_`` anywhere else in the hyper-parameters.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from typing import Any

import torch

_PLAIN = (bool, int, float, str, type(None))


def optimizer_classes() -> dict[str, type]:
    """``{"torch.optim.Adam": Adam, ...}``: every Optimizer subclass exported by ``torch.optim``."""
    out = {}
    for name in dir(torch.optim):
        obj = getattr(torch.optim, name)
        if isinstance(obj, type) and issubclass(obj, torch.optim.Optimizer) and obj is not torch.optim.Optimizer:
            out[f"torch.optim.{name}"] = obj
    return out


def optimizer_class(target: str) -> type:
    """The ``torch.optim`` class named by ``target`` (ValueError for anything else)."""
    allowed = optimizer_classes()
    if target not in allowed:
        raise ValueError(
            f"optimizer _target_ {target!r} is not allowed: expected one of torch.optim's optimisers, "
            f"e.g. {', '.join(sorted(allowed)[:4])}, ..."
        )
    return allowed[target]


def _plain_value(value: Any, where: str) -> Any:
    if isinstance(value, _PLAIN):
        return value
    if isinstance(value, (list, tuple)):
        return tuple(_plain_value(v, where) for v in value)  # e.g. Adam's betas
    raise ValueError(f"{where} must be a number, string, bool or list of them, got {type(value).__name__}")


def build_optimizer(node: Mapping[str, Any], params: Iterable) -> Any:
    """The optimiser of a Hydra-style node (``_target_``, optional ``_partial_``, keyword arguments) over ``params``.

    Replaces ``instantiate(node)(params=...)``: the class comes from :func:`optimizer_class`
    and every argument must be a plain value, so nothing but the optimiser is constructed.
    """
    node = dict(node)
    target = node.pop("_target_", None)
    if not isinstance(target, str):
        raise ValueError(f"optimizer node needs a _target_ string naming a torch.optim class, got {target!r}")
    cls = optimizer_class(target)
    kwargs = {}
    for key, value in node.items():
        if key in ("_partial_", "_recursive_", "_convert_"):
            continue
        if key.startswith("_"):
            raise ValueError(f"optimizer node key {key!r} is not supported")
        kwargs[key] = _plain_value(value, f"optimizer argument {key!r}")
    return cls(params, **kwargs)


def check_no_targets(tree: Any, allowed: Iterable[str] = ("optimizer",), where: str = "hyper-parameters") -> None:
    """ValueError when a ``_target_`` key sits anywhere in ``tree`` except directly under an ``allowed`` top-level key.

    The allowed nodes are checked by their own builder (:func:`build_optimizer`).
    """
    allowed = set(allowed)

    def walk(node: Any, path: str, top: bool) -> None:
        if isinstance(node, Mapping):
            if "_target_" in node:
                raise ValueError(f"{where}: unexpected _target_ {node['_target_']!r} at {path or '<root>'}")
            for key, sub in node.items():
                if top and key in allowed:
                    continue
                walk(sub, f"{path}.{key}" if path else str(key), False)
        elif isinstance(node, (list, tuple)):
            for i, sub in enumerate(node):
                walk(sub, f"{path}[{i}]", False)

    walk(tree, "", True)
