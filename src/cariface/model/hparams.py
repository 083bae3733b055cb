"""The module's hyper-parameters: checked, turned into plain types, split into network and training settings.

Checkpoints rebuild a model from its hyper-parameters with ``torch.load(...,
weights_only=True)``, so every value stored is a plain Python type (no OmegaConf
node, no object). :func:`module_hparams` checks a :class:`~cariface.model.module.CariFaceModule`'s
arguments and returns the dict it stores; :data:`NETWORK_KEYS` names those of them that
build the plain network (:class:`cariface.model.network.CariFaceNet`), the rest are
training settings (losses, optimiser, schedule, PCA initialisation, test report).
"""

from __future__ import annotations

import sys
from typing import Any

from cariface.model.decoder import DECODER_STARTS
from cariface.model.input_spec import check_fit_settings, check_refine
from cariface.model.landmark_head import HEAD_POINTS
from cariface.model.lr_schedule import check_lr_schedule

EVAL_CONTOUR_MODES = ("visibility", "fixed")
TRAIN_CONTOUR_MODES = ("label", "eval", "both")
HEAD_DEFAULTS = {"enabled": False, "weight": 1.0, "points": "inner", "width": 64}

NETWORK_KEYS = ("image_size", "encoder", "shape_dim", "decoder_hidden", "silhouette_update", "eval_contour",
                "solver_backend", "box_fill", "landmark_head", "eval_flip")
"""The hyper-parameters that build the network (the template comes from the checkpoint's arrays)."""


def plain(x: Any) -> Any:
    """DictConfig / ListConfig / tuples -> plain dicts and lists (pickle-free checkpoint values)."""
    # a config node can only come from an omegaconf already imported; looked up, not imported, so
    # that the predict path (which never sees a node) does not load omegaconf
    oc = sys.modules.get("omegaconf")
    if oc is not None and isinstance(x, (oc.DictConfig, oc.ListConfig)):
        return oc.OmegaConf.to_container(x, resolve=True)
    if isinstance(x, dict):
        return {str(k): plain(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [plain(v) for v in x]
    return x


def check_head(landmark_head: dict | None) -> dict:
    """``model.landmark_head`` with its defaults filled in; ValueError for an unknown key or ``points``."""
    head = {**HEAD_DEFAULTS, **(plain(landmark_head) or {})}
    if set(head) - set(HEAD_DEFAULTS):
        raise ValueError(f"unknown model.landmark_head settings {sorted(set(head) - set(HEAD_DEFAULTS))}; "
                         f"known: {sorted(HEAD_DEFAULTS)}")
    if head["points"] not in HEAD_POINTS:
        raise ValueError(f"model.landmark_head.points must be one of {HEAD_POINTS}, got {head['points']!r}")
    return {"enabled": bool(head["enabled"]), "weight": float(head["weight"]), "points": str(head["points"]),
            "width": int(head["width"])}


def check_eval_contour(eval_contour: str) -> str:
    """``model.eval_contour``, which must be one of :data:`EVAL_CONTOUR_MODES`."""
    if eval_contour not in EVAL_CONTOUR_MODES:
        raise ValueError(f"model.eval_contour must be one of {EVAL_CONTOUR_MODES}, got {eval_contour!r}")
    return str(eval_contour)


def check_decoder_start(start: Any) -> str:
    """``model.pca.start``, which must be one of :data:`cariface.model.decoder.DECODER_STARTS`."""
    if start not in DECODER_STARTS:
        raise ValueError(f"model.pca.start must be one of {DECODER_STARTS}, got {start!r}")
    return str(start)


def _check_rate_scale(name: str, value: Any, what: str) -> None:
    """ValueError naming ``name`` unless ``value`` is a finite positive number (a rate / the optimiser's)."""
    if not isinstance(value, (int, float)) or isinstance(value, bool) or not 0 < float(value) < float("inf"):
        raise ValueError(f"{name} must be a positive number ({what} / the optimiser's), got {value!r}")


def module_hparams(template, image_size, encoder, shape_dim, decoder_hidden, pca_init, pca, silhouette_update,
                   eval_contour, train_contour, decoder_lr_scale, lambda_ver, lambda_lan, loss_reduction, optimizer,
                   solver_backend, box_fill, test_keep_images, landmark_head, eval_flip, lr_schedule,
                   predict_refine, predict_mesh_fit=None) -> dict:
    """The checked, plain-typed hyper-parameters a module stores (the arguments of ``CariFaceModule``).

    Raises:
        ValueError: naming the setting (``model.encoder.lr_scale``, ``model.decoder_lr_scale``,
            ``model.eval_contour``, ``model.train_contour``, ``model.pca.start``,
            ``model.landmark_head.*``, ``model.loss_reduction``, ``model.lr_schedule.*``,
            ``model.predict_refine.*``, ``model.predict_mesh_fit.*``) that is out of range.
    """

    encoder = plain(encoder) or {"arch": "resnet34", "weights": None}
    _check_rate_scale("model.encoder.lr_scale", encoder.get("lr_scale", 1.0), "the backbone's rate")
    _check_rate_scale("model.decoder_lr_scale", decoder_lr_scale, "the decoder's last layer's rate")
    if train_contour not in TRAIN_CONTOUR_MODES:
        raise ValueError(f"model.train_contour must be one of {TRAIN_CONTOUR_MODES}, got {train_contour!r}")
    check_decoder_start((plain(pca) or {}).get("start", "random"))
    if loss_reduction not in ("sum", "mean"):
        raise ValueError(f"model.loss_reduction must be 'sum' or 'mean', got {loss_reduction!r}")
    return {
        "template": str(template),
        "image_size": int(image_size),
        "encoder": encoder,
        "shape_dim": int(shape_dim),
        "decoder_hidden": [int(h) for h in plain(decoder_hidden)],
        "pca_init": bool(pca_init),
        "pca": plain(pca) or {},
        "silhouette_update": bool(silhouette_update),
        "eval_contour": check_eval_contour(eval_contour),
        "train_contour": str(train_contour),
        "decoder_lr_scale": float(decoder_lr_scale),
        "lambda_ver": float(lambda_ver),
        "lambda_lan": float(lambda_lan),
        "loss_reduction": str(loss_reduction),
        "optimizer": plain(optimizer) or {"_target_": "torch.optim.Adam", "_partial_": True, "lr": 1e-4},
        "solver_backend": str(solver_backend),
        "box_fill": float(box_fill),
        "test_keep_images": int(test_keep_images),
        "eval_flip": bool(eval_flip),
        "landmark_head": check_head(landmark_head),
        "lr_schedule": check_lr_schedule(plain(lr_schedule)),
        "predict_refine": check_refine(plain(predict_refine)),
        "predict_mesh_fit": check_fit_settings(plain(predict_mesh_fit)),
    }


def network_settings(hparams) -> dict:
    """The :data:`NETWORK_KEYS` entries of a module's (or a checkpoint's) hyper-parameters."""
    hp = dict(hparams)
    return {k: hp[k] for k in NETWORK_KEYS if k in hp}
