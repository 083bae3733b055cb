"""The LightningModules of the 2D landmark regressor rows (DAN, VCNN): the network's training around them.

Each is a :class:`~cariface.model.module.CariFaceModule` (same optimiser, schedule, validation,
test step, checkpoint entries and TestReport outputs) whose network is a
:class:`~cariface.model.baselines.point_regressor.PointRegressorNet`. What differs:

* the loss is the row's own landmark loss on the labelled 2D points, summed over the stages
  (:func:`normalised_point_loss`; the loss weights ``lambda_*`` and their schedule do not apply,
  there is no vertex term). ``train/loss_lan`` still logs the shared E_lan of the final points
  (squared crop pixels, summed over points) so that the rows' logs compare;
* ``model.pca_init`` sets the network's mean shape to the mean of the training landmarks in
  their crops (:func:`training_crop_landmarks`) instead of building a PCA; ``model.pca.max_meshes``
  caps how many landmark sets are read;
* no mesh (like L-PCA): no vertex error, no wireframe, no contour update.
"""

from __future__ import annotations

import logging
from typing import Any

import numpy as np
import torch

from cariface.data.crop import crop_landmarks, make_crop, square_from_landmarks
from cariface.geometry.landmarks import LEFT_EYE_OUTER, RIGHT_EYE_OUTER
from cariface.model.baselines.dan import DANNet
from cariface.model.baselines.modules import LandmarksOnly, training_landmarks
from cariface.model.baselines.point_regressor import PointRegressorNet
from cariface.model.baselines.vcnn import VCNNNet
from cariface.model.losses import landmark_loss
from cariface.model.module import CariFaceModule

log = logging.getLogger(__name__)

__all__ = ["DANModule", "PointRegressorModule", "VCNNModule", "normalised_point_loss", "training_crop_landmarks"]


def normalised_point_loss(pred: torch.Tensor, target: torch.Tensor, squared: bool) -> torch.Tensor:
    """Landmark error normalised by the target's inter-ocular distance (points 36-45), mean over the batch.

    Args:
        pred, target: (B, 68, 2) crop pixels.
        squared: True: mean over points of the squared distance / the squared inter-ocular distance
            (Wu et al.'s normalised L2); False: mean point-to-point distance / the inter-ocular
            distance (Kowalski et al.'s).
    Returns:
        scalar, unitless.
    """
    if pred.shape != target.shape or pred.dim() != 3 or pred.shape[-1] != 2:
        raise ValueError(f"normalised_point_loss expects pred and target (B,68,2), got {tuple(pred.shape)}, "
                         f"{tuple(target.shape)}")
    target = target.to(pred.dtype)
    iod = (target[:, LEFT_EYE_OUTER] - target[:, RIGHT_EYE_OUTER]).norm(dim=-1).clamp_min(1.0)  # pixels
    sq = (pred - target).square().sum(-1)
    if squared:
        return (sq.mean(1) / iod.square()).mean()
    return ((sq + 1e-12).sqrt().mean(1) / iod).mean()  # the epsilon keeps the gradient finite at 0


def training_crop_landmarks(datamodule, image_size: int, max_items: int | None = None) -> np.ndarray | None:
    """(N, 68, 2) training landmarks in the crop pixels of their un-jittered crops, or None.

    A data module with ``train_landmarks()`` (the toy data) gives crop pixels already; the records of
    a ``CariDataModule`` are mapped through its crop rule (``eval_options``: ``crop_scale`` x the
    landmark box). With ``crop_mode`` "full" the crop depends on each picture's size: None.
    """
    lm = training_landmarks(datamodule, max_items)
    if hasattr(datamodule, "train_landmarks"):
        return lm
    opts = getattr(datamodule, "eval_options", None)
    if getattr(opts, "crop_mode", "landmarks") != "landmarks":
        return None
    scale = float(getattr(opts, "crop_scale", 1.2))
    return np.stack([crop_landmarks(p, make_crop(*square_from_landmarks(p, scale), int(image_size))) for p in lm])


class PointRegressorModule(LandmarksOnly, CariFaceModule):
    """A 2D landmark regressor row (module docstring). Same arguments as :class:`CariFaceModule`;
    ``model.encoder`` holds the row's own architecture settings (the network class's ``settings``);
    ``silhouette_update`` is off (no contour)."""

    network_class: type[PointRegressorNet] = PointRegressorNet
    squared_loss = False
    """Which :func:`normalised_point_loss` the row trains with."""

    def __init__(self, *args: Any, **kwargs: Any):
        kwargs["silhouette_update"] = False
        super().__init__(*args, **kwargs)

    # ------------------------------------------------------------- the start
    def init_decoder_from_pca(self, mean, components, explained_variance) -> None:
        raise ValueError(f"{type(self).__name__} has no shape decoder: nothing takes a DR PCA")

    def init_decoder_from_training_pca(self, datamodule) -> bool:
        """The network's mean shape from the training landmarks (``model.pca_init``); False when there are none."""
        try:
            lm = training_crop_landmarks(datamodule, int(self.hparams.image_size),
                                         dict(self.hparams.pca or {}).get("max_meshes"))
        except (AttributeError, FileNotFoundError, ValueError) as exc:
            lm, why = None, str(exc)
        else:
            why = "the crop rule is not the landmark box's" if lm is None else "no training landmarks"
        if lm is None or len(lm) == 0:
            log.warning("%s: model.pca_init=true but no training landmarks in crop pixels (%s); the template's "
                        "mean shape is kept", type(self).__name__, why)
            return False
        self.net.set_mean_shape(lm)
        log.info("%s: mean shape from %d training landmark sets", type(self).__name__, len(lm))
        return True

    # -------------------------------------------------------------- training
    def training_step(self, batch, batch_idx):
        out = self(batch["image"])
        gt = batch["landmarks"].float()
        per_stage = torch.stack([normalised_point_loss(p, gt, self.squared_loss) for p in out["stage_landmarks"]])
        loss = per_stage.sum()
        B = gt.shape[0]
        self.log("train/loss", loss, batch_size=B, prog_bar=True)
        with torch.no_grad():
            self.log("train/loss_lan", landmark_loss(out["landmarks"], gt, self.hparams.loss_reduction), batch_size=B)
        self.log("train/loss_ver", 0.0, batch_size=B)
        if len(per_stage) > 1:
            for t, value in enumerate(per_stage, 1):
                self.log(f"train/loss_stage{t}", value, batch_size=B)
        return loss

    def _param_groups(self) -> list:
        # one rate for every layer: the row's CNN has no pretrained backbone to hold back
        if float(self.hparams.encoder.get("lr_scale", 1.0)) != 1.0:
            log.warning("%s: model.encoder.lr_scale ignored (no pretrained backbone)", type(self).__name__)
        return list(self.parameters())


class DANModule(PointRegressorModule):
    """DAN detector (:class:`~cariface.model.baselines.dan.DANNet`): every stage's mean point-to-point
    error / inter-ocular distance, summed over the stages."""

    network_class = DANNet
    squared_loss = False


class VCNNModule(PointRegressorModule):
    """VCNN detector (:class:`~cariface.model.baselines.vcnn.VCNNNet`): the squared point error / the
    squared inter-ocular distance."""

    network_class = VCNNNet
    squared_loss = True
