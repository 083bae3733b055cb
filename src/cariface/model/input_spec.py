"""What a checkpoint fixes about its input: crop size, crop rule, normalisation.

A network trained on 128 px crops cut at 1.2 x the landmark box and normalised
with the ImageNet statistics gives nonsense on 224 px crops or another crop rule,
so these travel in the checkpoint (``checkpoint["cariface_input"]``) and every
consumer (evaluate, predict, export) reads them from there instead of from its
own config. Checkpoints written before the entry existed get the defaults of the
time (``image_size`` from the hyper-parameters, crop 1.2 x the landmark box,
replicate border, ImageNet statistics).

A recipe may also recommend how the Predictor refines (``model.predict_refine``, in
the module's hyper-parameters: :func:`recommended_refine`); a model trained with
context masks is best run with masked refinement passes, one trained without them
is not (docs/predict.md).
"""

from __future__ import annotations

import numbers
from dataclasses import asdict, dataclass, field

import numpy as np

from cariface.utils.imagenet import IMAGENET_MEAN, IMAGENET_STD

INPUT_KEY = "cariface_input"


@dataclass(frozen=True)
class InputSpec:
    """The network input a checkpoint was trained on.

    Attributes:
        image_size: crop side S in pixels.
        crop_scale: crop side / larger side of the landmark bounding box.
        crop_mode: "landmarks" (square around the landmarks) or "full" (whole image).
        border: fill outside the image, "replicate" | "constant" | "reflect".
        mean, std: per-channel RGB normalisation of [0, 1] pixels.
    """

    image_size: int = 224
    crop_scale: float = 1.2
    crop_mode: str = "landmarks"
    border: str = "replicate"
    mean: tuple = field(default=IMAGENET_MEAN)
    std: tuple = field(default=IMAGENET_STD)

    def __post_init__(self):
        if int(self.image_size) < 8:
            raise ValueError(f"input image_size must be >= 8 px, got {self.image_size}")
        if not float(self.crop_scale) > 0:
            raise ValueError(f"input crop_scale must be > 0, got {self.crop_scale}")
        if self.crop_mode not in ("landmarks", "full"):
            raise ValueError(f"input crop_mode must be 'landmarks' or 'full', got {self.crop_mode!r}")
        if len(self.mean) != 3 or len(self.std) != 3:
            raise ValueError(f"input mean/std must have 3 values, got {self.mean}, {self.std}")

    def to_dict(self) -> dict:
        """Plain types only (the checkpoint loads with ``weights_only=True``)."""
        d = asdict(self)
        d["mean"], d["std"] = [float(v) for v in self.mean], [float(v) for v in self.std]
        return d

    @classmethod
    def from_dict(cls, d: dict) -> InputSpec:
        return cls(
            image_size=int(d["image_size"]), crop_scale=float(d.get("crop_scale", 1.2)),
            crop_mode=str(d.get("crop_mode", "landmarks")), border=str(d.get("border", "replicate")),
            mean=tuple(float(v) for v in d.get("mean", IMAGENET_MEAN)),
            std=tuple(float(v) for v in d.get("std", IMAGENET_STD)),
        )

    @classmethod
    def from_checkpoint(cls, checkpoint: dict) -> InputSpec:
        """The spec stored in a loaded checkpoint dict, or the defaults for older checkpoints."""
        entry = checkpoint.get(INPUT_KEY)
        if entry:
            return cls.from_dict(dict(entry))
        return cls(image_size=int(checkpoint["hyper_parameters"].get("image_size", 224)))

    @classmethod
    def from_datamodule(cls, datamodule, image_size: int) -> InputSpec:
        """The eval-time crop rule of a data module (``eval_options`` of CariDataModule), else defaults."""
        opts = getattr(datamodule, "eval_options", None)
        if opts is None:
            return cls(image_size=int(image_size))
        return cls(image_size=int(image_size), crop_scale=float(opts.crop_scale), crop_mode=str(opts.crop_mode),
                   border=str(opts.border))

    def check_normalisation(self) -> None:
        """Raise ValueError unless the data transforms normalise like this spec (they use ImageNet's)."""
        # cariface.data.transforms normalises with cariface.utils.imagenet's statistics
        if max(abs(a - b) for a, b in zip(self.mean + self.std, IMAGENET_MEAN + IMAGENET_STD)) > 1e-6:
            raise ValueError(
                f"checkpoint normalises with mean {self.mean} std {self.std}, but cariface.data.transforms "
                f"uses {IMAGENET_MEAN} {IMAGENET_STD}"
            )

    def data_overrides(self) -> dict:
        """Keyword arguments for CariDataModule that make its eval crops match the checkpoint."""
        return {"image_size": int(self.image_size), "crop_scale": float(self.crop_scale),
                "crop_mode": self.crop_mode, "border": self.border}


REFINE_DEFAULTS = {"passes": 0, "context": None, "tol": None}


def check_refine(refine: dict | None, prefix: str = "model.predict_refine.") -> dict:
    """Refinement settings, checked: a recipe's recommendation or a Predictor's own.

    Args:
        refine: None (no refinement) or ``{"passes": int >= 0, "context": None | float > 0,
            "tol": None | float in (0, 1)}``: re-crops from the predicted landmarks after the first
            pass (at most ``passes``; with ``tol``, fewer once the crop stops moving by ``tol``),
            and the kept square / predicted landmark box in those passes
            (:func:`cariface.inference.refinement.refine`).
        prefix: what the error messages put before ``passes`` / ``context`` / ``tol`` (the caller's names).
    Returns:
        a plain dict with the three keys.
    """
    d = {**REFINE_DEFAULTS, **dict(refine or {})}
    if set(d) - set(REFINE_DEFAULTS):
        raise ValueError(f"unknown {prefix.rstrip('._')} settings {sorted(set(d) - set(REFINE_DEFAULTS))}; "
                         f"known: {sorted(REFINE_DEFAULTS)}")
    passes = d["passes"]
    if isinstance(passes, bool) or not float(passes).is_integer() or int(passes) < 0:
        raise ValueError(f"{prefix}passes must be an integer >= 0, got {passes!r}")
    ctx = d["context"]
    if ctx is not None:
        if isinstance(ctx, bool) or not (np.isfinite(float(ctx)) and float(ctx) > 0):
            raise ValueError(f"{prefix}context must be null or a kept-square scale > 0, got {ctx!r}")
        ctx = float(ctx)
    tol = d["tol"]
    if tol is not None:
        if isinstance(tol, bool) or not (np.isfinite(float(tol)) and 0 < float(tol) < 1):
            raise ValueError(f"{prefix}tol must be null or a crop change in (0, 1), got {tol!r}")
        tol = float(tol)
    return {"passes": int(passes), "context": ctx, "tol": tol}


def recommended_refine(hparams) -> dict:
    """``model.predict_refine`` of a module's hyper-parameters; no refinement for older checkpoints."""
    return check_refine(dict(hparams).get("predict_refine"))


MESH_FIT_DEFAULTS = {"directions": 40, "regulariser": 1000.0, "iterations": 5, "silhouette": True,
                     "jacobian": "template"}
"""Settings of the mesh consistency step (:class:`cariface.fit.mesh_fit.MeshFit`): shape directions
P, ``lambda`` (chosen on a synthetic validation split, ``benchmarks/mesh_fit_synthetic.py``;
docs/predict.md), LM iterations, contour re-assignment, and where the chord Jacobian is taken:
"template" (at the identity DR, once per network) or "start" (at each face's own DR, one product
per face). Kept here, beside the refinement, because a recipe may recommend overrides of them
(``model.predict_mesh_fit``) that travel in its checkpoint."""
JACOBIANS = ("template", "start")


def check_fit_settings(settings: dict | None, prefix: str = "model.predict_mesh_fit.") -> dict:
    """Overrides of :data:`MESH_FIT_DEFAULTS`, checked: a recipe's recommendation or a step's own.

    ``prefix`` goes before each key in the error messages. Unknown keys, a regulariser < 0,
    iterations or directions < 1 and a jacobian other than "template" / "start" are errors.
    Returns a plain dict of the given keys only.
    """
    d = dict(settings or {})
    unknown = set(d) - set(MESH_FIT_DEFAULTS)
    if unknown:
        raise ValueError(f"unknown {prefix.rstrip('._ ')} settings {sorted(unknown)}; "
                         f"known: {sorted(MESH_FIT_DEFAULTS)}")
    out: dict = {}
    for key, value in d.items():
        number = isinstance(value, numbers.Real) and not isinstance(value, bool)
        if key == "regulariser":
            if not (number and 0 <= float(value) < float("inf")):
                raise ValueError(f"{prefix}regulariser must be a number >= 0, got {value!r}")
            out[key] = float(value)
        elif key in ("iterations", "directions"):
            if not (number and float(value).is_integer() and value >= 1):
                raise ValueError(f"{prefix}{key} must be an integer >= 1, got {value!r}")
            out[key] = int(value)
        elif key == "silhouette":
            if not isinstance(value, bool):
                raise ValueError(f"{prefix}silhouette must be true or false, got {value!r}")
            out[key] = value
        else:  # jacobian
            if value not in JACOBIANS:
                raise ValueError(f"{prefix}jacobian must be one of {JACOBIANS}, got {value!r}")
            out[key] = str(value)
    return out


def parse_fit_settings(pairs) -> dict:
    """``["regulariser=100", "jacobian=start"]`` (command-line ``KEY=VALUE`` words) -> checked settings.

    Each value is read as the type of its default in :data:`MESH_FIT_DEFAULTS` (``true`` / ``false``
    for ``silhouette``); :func:`check_fit_settings` then checks it. A word without ``=`` is an error.
    """
    out = {}
    for word in pairs:
        key, sep, text = str(word).partition("=")
        if not sep:
            raise ValueError(f"mesh fit setting {word!r} is not KEY=VALUE")
        kind = type(MESH_FIT_DEFAULTS.get(key, ""))
        try:
            out[key] = {"true": True, "false": False}[text.lower()] if kind is bool else kind(text)
        except (KeyError, ValueError):
            raise ValueError(f"mesh fit setting {key}={text!r}: not a {kind.__name__}") from None
    return check_fit_settings(out, "mesh fit ")


def recommended_fit(hparams) -> dict:
    """``model.predict_mesh_fit`` of a module's (or checkpoint's) hyper-parameters; {} (the defaults)
    for older checkpoints."""
    return check_fit_settings(dict(hparams or {}).get("predict_mesh_fit"))
