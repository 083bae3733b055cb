"""CariFaceModule: the paper's training (losses, steps, PCA initialisation) around the plain network.

The network and its one inference call live in :mod:`cariface.model.network`
(:class:`~cariface.model.network.CariFaceNet`, held as ``self.net``)::

    E = lambda_ver * E_ver + lambda_lan * E_lan   (lambdas set by LambdaSchedule)
        [+ weight * E_head with the optional 2D landmark head, whose soft-argmax
        landmarks then replace the projected ones it is set to give]

Training projects the landmarks with the contour vertices chosen by the labels (the
paper's update, :meth:`CariFaceNet.label_landmarks`); validation, test and everything
after use :meth:`CariFaceNet.infer`, which sees no label.

Hyper-parameters are plain Python types only (:func:`cariface.model.hparams.module_hparams`),
so checkpoints rebuild the model and load with ``weights_only=True``: the template is named
by ``template`` ("bfm", a CaricatureFace folder or a mean_face.obj path) and re-loaded with
:func:`cariface.assets.load_template`; a ``Template`` passed as ``template_obj`` (e.g.
``datamodule.template``) is used instead when given and is not stored.
"""

from __future__ import annotations

import copy
import logging
from typing import Any

import lightning as L
import numpy as np
import torch

from cariface.assets.templates import load_template
from cariface.eval.metrics import LANDMARK_KEYS, landmark_errors, vertex_rmse
from cariface.geometry.camera import project
from cariface.geometry.template import template_to_tensors
from cariface.model.checkpoint import MODULE_KEY, NETWORK_KEY, TEMPLATE_KEY, class_name, upgrade_state_dict
from cariface.model.decoder import START_SCALE, ShapeDecoder
from cariface.model.hparams import check_decoder_start, module_hparams, network_settings
from cariface.model.input_spec import INPUT_KEY, InputSpec
from cariface.model.landmark_head import head_loss
from cariface.model.losses import landmark_loss, vertex_loss
from cariface.model.lr_schedule import build_scheduler, check_lr_schedule
from cariface.model.network import CariFaceNet
from cariface.model.test_outputs import (TIMED_TEST_BATCHES, denormalize_images, gather_test_outputs,
                                         time_per_image)
from cariface.space.pca import load_or_build_pca, training_items
from cariface.utils.distributed import mean_over_ranks
from cariface.utils.targets import build_optimizer

log = logging.getLogger("cariface.train")


class CariFaceModule(L.LightningModule):
    """Encoder + decoder + mesh solve + projection (``self.net``), trained with E_ver and E_lan.

    Args:
        template: template spec string (stored in the checkpoint).
        image_size: crop side in pixels (the data module's ``image_size``).
        encoder: ``{arch, weights}`` for the encoder, and ``lr_scale`` (the backbone's learning rate
            / the optimiser's, :meth:`_param_groups`).
        shape_dim: shape code size (210).
        decoder_hidden: decoder hidden sizes (300, 500); the last is the PCA size.
        pca_init: initialise the decoder's last layer from the training set's
            DR PCA when fitting starts from scratch (:meth:`on_fit_start`).
        pca: settings of that PCA: ``num_components`` (default: the decoder's basis
            size), ``max_meshes``, ``source`` ("encoded" | "fitted"), ``cache_dir``, and
            ``start`` ("random" | "linear", :meth:`init_decoder_from_pca`).
        silhouette_update: re-choose contour landmark vertices every step.
        eval_contour: how validation, test, ``evaluate`` and the Predictor choose the
            17 contour vertices, without labels: "visibility" (the label-free
            silhouette rule, when ``silhouette_update`` is on) or "fixed" (the
            template's landmark ids).
        train_contour: which contour vertices E_lan trains (with ``silhouette_update``): "label"
            (the paper's update: the candidates closest to the labels), "eval" (the label-free rule
            of ``eval_contour``, the vertices the test scores) or "both" (the mean of the two
            E_lan terms). docs/training.md says why "eval" exists.
        decoder_lr_scale: the decoder's last layer's learning rate / the optimiser's (:meth:`_param_groups`).
        lambda_ver, lambda_lan: initial loss weights (the LambdaSchedule callback updates them).
        loss_reduction: "sum" (over points, then batch mean) or "mean".
        optimizer: Hydra node (``_target_``, ``_partial_: true``, lr, ...) as a plain dict.
        solver_backend: passed to DeformationModel.
        box_fill: fraction of the crop covered by the landmark box at pose zero.
        test_keep_images: how many test images (with predictions) to keep for the report grid.
        eval_flip: label-free landmarks are the mean of the crop's and its mirror image's
            (the network's test-time flip; an inference setting, off for the paper).
        lr_schedule: the learning-rate schedule (:func:`cariface.model.lr_schedule.check_lr_schedule`).
        predict_refine: the refinement the recipe recommends to :class:`cariface.api.Predictor`
            (``{"passes": int, "context": None | float, "tol": None | float}``,
            :func:`cariface.model.input_spec.check_refine`); stored only, for the Predictor and
            the real-transfer sweep after testing.
        predict_mesh_fit: the mesh consistency step's settings the recipe recommends to the
            Predictor (:data:`cariface.model.input_spec.MESH_FIT_DEFAULTS` overrides, e.g.
            ``{"regulariser": 100.0}``; {} for the defaults); stored only, for the Predictor and
            the real-mesh scores.
        landmark_head: the 2D heat-map head (:mod:`cariface.model.landmark_head`, a sim-to-real
            switch, off by default): ``enabled``, ``weight`` (of its loss, mean distance in crop
            sides, beside E_ver and E_lan), ``points`` ("inner": it gives points 17-67 and the
            mesh the contour; "all": all 68), ``width`` (channels).
        template_obj: optional Template used instead of loading ``template`` (not stored).
    """

    network_class = CariFaceNet
    """The network a module of this class trains (the Table 2 rows name their own)."""

    def __init__(
        self,
        template: str = "bfm",
        image_size: int = 224,
        encoder: dict | None = None,
        shape_dim: int = 210,
        decoder_hidden: list | tuple = (300, 500),
        pca_init: bool = True,
        pca: dict | None = None,
        silhouette_update: bool = True,
        eval_contour: str = "visibility",
        train_contour: str = "label",
        decoder_lr_scale: float = 1.0,
        lambda_ver: float = 1.0,
        lambda_lan: float = 1e-5,
        loss_reduction: str = "sum",
        optimizer: dict | None = None,
        solver_backend: str = "auto",
        box_fill: float = 1 / 1.2,
        test_keep_images: int = 16,
        landmark_head: dict | None = None,
        eval_flip: bool = False,
        lr_schedule: dict | None = None,
        predict_refine: dict | None = None,
        predict_mesh_fit: dict | None = None,
        template_obj: Any = None,
    ):
        super().__init__()
        self.save_hyperparameters(module_hparams(
            template, image_size, encoder, shape_dim, decoder_hidden, pca_init, pca, silhouette_update,
            eval_contour, train_contour, decoder_lr_scale, lambda_ver, lambda_lan, loss_reduction, optimizer,
            solver_backend, box_fill, test_keep_images, landmark_head, eval_flip, lr_schedule, predict_refine,
            predict_mesh_fit))
        if template_obj is None and str(template) in ("None", "dataset", ""):
            raise ValueError(
                f"template {template!r} names no mesh and no Template was given (the data module has none); "
                "set template=bfm or a mesh path"
            )
        tpl = load_template(template_obj if template_obj is not None else template)
        if tpl.landmarks is None:
            raise ValueError(f"template {template!r} has no landmark ids; the model needs 68 landmark vertices")
        self.net = self.build_network(tpl, **network_settings(self.hparams))
        self.lambda_ver = float(lambda_ver)
        self.lambda_lan = float(lambda_lan)
        self.fit_start_step: int | None = None
        self.test_outputs: dict[str, Any] = {}
        self._test_parts: list[dict[str, Any]] = []
        self._eval_sums: dict[str, dict[str, tuple[float, int]]] = {}
        self._test_skipped: list[dict[str, str]] = []

    def build_network(self, template, **settings) -> CariFaceNet:
        """The network this module trains (:attr:`network_class` on ``template`` with the network settings)."""
        return self.network_class(template, **settings)

    @property
    def template(self):
        """The network's Template (the mesh topology every output refers to)."""
        return self.net.template

    # ---------------------------------------------------------- PCA start
    @torch.no_grad()
    def init_decoder_from_pca(self, mean, components, explained_variance, start: str = "random") -> None:
        """Put the DR PCA (mean (9V,), components (k,9V), explained_variance (k,)) into the decoder's last layer.

        ``start`` (``model.pca.start``): "random" leaves the layers before the basis at their random
        start, scaled down so the first shapes sit at the mean; "linear" makes them pass the code
        to the first ``shape_dim`` PCA coefficients (:meth:`ShapeDecoder.start_linear`), so the
        network starts as DR-PCA's, and scales the encoder head's shape rows down instead.
        """
        start = check_decoder_start(start)
        self.net.decoder.init_from_pca(mean, components, explained_variance)
        if start == "linear" and isinstance(self.net.decoder, ShapeDecoder):  # a fixed basis has no layers to start
            self.net.decoder.start_linear()
            self.net.scale_shape_head(START_SCALE)

    def init_decoder_from_training_pca(self, datamodule) -> bool:
        """The decoder's last layer from the DR PCA of ``datamodule``'s training meshes (``hparams.pca``).

        Returns False (and logs why) when the data module has no training meshes.
        """
        settings = dict(self.hparams.pca or {})
        try:
            items = training_items(datamodule, settings.pop("max_meshes", None))
        except (FileNotFoundError, ValueError, AttributeError) as exc:
            items, why = [], str(exc)
        else:
            why = "the training split lists no vertex files"
        if len(items) == 0:
            log.warning("model.pca_init=true but no training meshes (%s); default initialisation kept", why)
            return False
        size = self.net.decoder.basis_size
        start = settings.pop("start", "random")
        k = min(int(settings.pop("num_components", size)), size)
        pca = load_or_build_pca(items, self.template, n_components=k, source=settings.pop("source", "encoded"),
                                cache_dir=settings.pop("cache_dir", None), dm=self.net.deformation)
        if settings:
            raise ValueError(f"unknown model.pca settings {sorted(settings)}")
        self.init_decoder_from_pca(pca.mean, pca.components, pca.explained_variance, start)
        log.info("decoder initialised from a DR PCA of %d meshes (%d components, %s start)", len(items),
                 pca.n_components, start)
        return True

    def on_fit_start(self) -> None:
        # Here rather than in setup("fit"): Lightning has restored a given checkpoint by now and
        # knows trainer.ckpt_path, so a resumed run keeps its weights and builds no PCA.
        if self.hparams.pca_init and self.trainer.ckpt_path is None:
            self.init_decoder_from_training_pca(self.trainer.datamodule)

    def forward(self, image: torch.Tensor) -> dict[str, torch.Tensor]:
        """The network's training pass (:meth:`CariFaceNet.forward`)."""
        return self.net(image)

    # -------------------------------------------------------------- training
    def on_train_start(self) -> None:
        # after a resume the restored step shows here; kept for logs and tests
        self.fit_start_step = int(self.trainer.global_step)
        if self.fit_start_step:
            log.info("training resumes at step %d", self.fit_start_step)

    def _losses(self, batch, out, lm2d):
        red = self.hparams.loss_reduction
        l_lan = landmark_loss(lm2d, batch["landmarks"].float(), red)
        if "vertices" in batch and batch["vertices"] is not None:
            l_ver = vertex_loss(out["vertices"], batch["vertices"].float(), batch.get("has_vertices"), red)
        else:
            l_ver = out["vertices"].sum() * 0.0
        return l_ver, l_lan

    def training_step(self, batch, batch_idx):
        out = self(batch["image"])
        rule = self.hparams.get("train_contour", "label") if self.hparams.silhouette_update else "label"
        lm2d = self.net.label_landmarks(out["vertices"], out["pose"], batch["landmarks"],
                                        "label" if rule == "both" else rule)
        l_ver, l_lan = self._losses(batch, out, lm2d)
        if rule == "both":
            lm_eval = self.net.label_landmarks(out["vertices"], out["pose"], batch["landmarks"], "eval")
            l_lan = 0.5 * (l_lan + landmark_loss(lm_eval, batch["landmarks"].float(), self.hparams.loss_reduction))
        loss = self.lambda_ver * l_ver + self.lambda_lan * l_lan
        B = batch["image"].shape[0]
        if "head_landmarks" in out:  # the landmark head's loss against every labelled point
            l_head = head_loss(out["head_landmarks"], batch["landmarks"].float(), int(self.hparams.image_size))
            loss = loss + float(self.hparams.landmark_head["weight"]) * l_head
            self.log("train/loss_head", l_head, batch_size=B)
        self.log("train/loss", loss, batch_size=B, prog_bar=True)
        self.log("train/loss_ver", l_ver, batch_size=B)
        self.log("train/loss_lan", l_lan, batch_size=B)
        return loss

    # ------------------------------------------------------ validation, test
    def _eval_step(self, batch, stage: str):
        """The label-free prediction of a batch (:meth:`CariFaceNet.infer`) and its per-image sums."""
        gt = batch["landmarks"].float()
        # the ground truth only scores the prediction; it never chooses a vertex
        res = self.net.infer(batch["image"])
        out = {"vertices": res.vertices, "pose": res.pose}
        lm2d = res.landmarks
        l_ver, l_lan = self._losses(batch, out, lm2d)
        B = gt.shape[0]
        gt_np = gt.cpu().double().numpy()
        per_image: dict[str, Any] = {}
        if stage == "val":  # the test metrics: TestReport, once, over the gathered split
            per_image.update(landmark_errors(lm2d.detach().cpu().double().numpy(), gt_np))
        if stage == "test" and self.hparams.silhouette_update:
            # diagnosis only (how much the labels would help the contour); under its
            # own name (test_oracle/) so that no checkpoint choice or summary reads it
            oracle = self.net.label_landmarks(res.vertices, res.pose, gt)
            per_image["oracle_nme_iod"] = landmark_errors(oracle.detach().cpu().double().numpy(), gt_np)["nme_iod"]
        # per-image sums and counts; the epoch end reduces them over the ranks (utils.distributed)
        acc = self._eval_sums.setdefault(stage, {})
        for key, val in [*per_image.items(), ("loss_lan", [float(l_lan) * B]), ("loss_ver", [float(l_ver) * B])]:
            s, n = acc.get(key, (0.0, 0))
            acc[key] = (s + float(np.sum(val)), n + B)
        return out, lm2d

    def _log_eval_means(self, stage: str) -> None:
        """Log ``stage/<key>``: the mean over every image of every rank (sum and count reduced, not a mean of means)."""
        acc = self._eval_sums.pop(stage, {})
        # the same keys in the same order on every rank, even one without images
        keys = [*(LANDMARK_KEYS if stage == "val" else ()), "loss_lan", "loss_ver"]
        if stage == "test" and self.hparams.silhouette_update:
            keys.append("oracle_nme_iod")
        sums = torch.tensor([acc.get(k, (0.0, 0))[0] for k in keys], dtype=torch.float64, device=self.device)
        counts = torch.tensor([acc.get(k, (0.0, 0))[1] for k in keys], dtype=torch.float64, device=self.device)
        means = mean_over_ranks(sums, counts).cpu()
        for key, val in zip(keys, means.tolist()):
            # already the same on every rank; sync_dist (a mean of equal values) only keeps
            # Lightning from warning that epoch figures are not synchronised
            name = "test_oracle/nme_iod" if key == "oracle_nme_iod" else f"{stage}/{key}"
            self.log(name, val, prog_bar=key == "nme_iod", sync_dist=True)

    def on_validation_epoch_start(self) -> None:
        self._eval_sums.pop("val", None)

    def validation_step(self, batch, batch_idx):
        if "image" not in batch:  # every sample of the batch was left out (data.on_bad_sample=skip)
            return
        self._eval_step(batch, "val")  # val/nme_iod (logged at the epoch end) drives checkpointing

    def on_validation_epoch_end(self) -> None:
        self._log_eval_means("val")

    def on_test_epoch_start(self) -> None:
        self._eval_sums.pop("test", None)
        self._test_parts = []
        self._test_skipped = []
        self.test_outputs = {}

    def test_step(self, batch, batch_idx):
        # collects predictions only: the test metrics are computed once, over the whole split, by
        # the TestReport callback (cariface.callbacks.test_report), which also logs them
        # samples the data left out are counted, by reason, in the report (cariface.data.collate_samples)
        self._test_skipped.extend(batch.get("skipped", []))
        if "image" not in batch:
            return
        out, lm2d = self._eval_step(batch, "test")
        B = lm2d.shape[0]
        timed = batch_idx < TIMED_TEST_BATCHES
        part: dict[str, Any] = {
            "ms": time_per_image(self.net.infer, batch["image"]) if timed else None,
            "names": [str(n) for n in batch.get("name", [f"{batch_idx}_{i}" for i in range(B)])],
            "pred": lm2d.detach().cpu().double().numpy(),
            "gt": batch["landmarks"].detach().cpu().double().numpy(),
            "vertex_rmse": np.full(B, np.nan),
        }
        has = batch.get("has_vertices")
        if has is not None and "vertices" in batch and bool(has.any()):
            m = has.bool().cpu().numpy()
            part["vertex_rmse"][m] = vertex_rmse(
                out["vertices"][has.bool()].detach().cpu().double().numpy(),
                batch["vertices"][has.bool()].detach().cpu().double().numpy(),
            )
        kept = sum(len(p.get("images", [])) for p in self._test_parts)
        n_keep = max(0, self.hparams.test_keep_images - kept)
        if n_keep:
            sel = slice(0, min(n_keep, B))
            part["images"] = denormalize_images(batch["image"][sel])
            part["mesh_2d"] = project(out["vertices"][sel].float(), out["pose"][sel].float()).detach().cpu().numpy()
        self._test_parts.append(part)

    def on_test_epoch_end(self) -> None:
        self._log_eval_means("test")
        # Under DDP every rank scored its share: gathered and put back in dataset order
        res = gather_test_outputs(self._test_parts, self._test_skipped, int(self.hparams.test_keep_images))
        self._test_parts, self._test_skipped = [], []
        if "names" in res:
            res["faces"] = self.net.faces.cpu().numpy()
            res["template_landmarks_3d"] = np.asarray(self.template.vertices)[np.asarray(self.template.landmarks)]
        self.test_outputs = res

    # ------------------------------------------------------------ checkpoints
    def on_save_checkpoint(self, checkpoint: dict) -> None:
        checkpoint[TEMPLATE_KEY] = template_to_tensors(self.template)
        checkpoint[MODULE_KEY] = class_name(self)  # the Table 2 subclasses reload as themselves
        checkpoint[NETWORK_KEY] = class_name(self.net)  # what cariface.model.checkpoint.load_network builds
        # the crop rule lives in the data module; store it so evaluate/predict need no flags
        dm = getattr(getattr(self, "_trainer", None), "datamodule", None)
        checkpoint[INPUT_KEY] = InputSpec.from_datamodule(dm, int(self.hparams.image_size)).to_dict()

    def on_load_checkpoint(self, checkpoint: dict) -> None:
        # a resume from a checkpoint written before the network moved to self.net (docs/architecture.md)
        checkpoint["state_dict"] = upgrade_state_dict(checkpoint["state_dict"])

    # ------------------------------------------------------------- optimiser
    def _param_groups(self) -> list:
        """The optimiser's parameter groups: all parameters, or the backbone and the decoder's basis apart.

        With ``encoder.lr_scale`` s != 1 the encoder's layers before its final linear
        head learn at s x the optimiser's rate (a sim-to-real switch: a small s keeps the
        ImageNet features, which real pictures share, closer to where they started). With
        ``decoder_lr_scale`` d != 1 the decoder's last layer (the PCA-initialised basis) learns at
        d x the rate: Adam moves each of its 9V x 500 weights by about the rate per step whatever
        its gradient, which over a training adds a random part to the basis columns comparable to
        the trailing components (docs/training.md). The rest keeps the full rate.
        """
        scale = float(self.hparams.encoder.get("lr_scale", 1.0))
        basis_scale = float(self.hparams.get("decoder_lr_scale", 1.0))
        groups, taken = [], set()
        if scale != 1.0:
            encoder = self.net.encoder
            head = {id(p) for p in encoder.head.parameters()}
            backbone = [p for p in encoder.parameters() if id(p) not in head]
            groups.append({"params": backbone, "lr_scale": scale})
            taken |= {id(p) for p in backbone}
        last = getattr(getattr(self.net, "decoder", None), "last", None)
        if basis_scale != 1.0 and isinstance(last, torch.nn.Linear):
            groups.append({"params": list(last.parameters()), "lr_scale": basis_scale})
            taken |= {id(p) for p in last.parameters()}
        if not groups:
            return list(self.parameters())
        return [*groups, {"params": [p for p in self.parameters() if id(p) not in taken]}]

    def configure_optimizers(self):
        # not hydra's instantiate: the node may come from a checkpoint file (cariface.utils.targets)
        opt = build_optimizer(copy.deepcopy(self.hparams.optimizer), self._param_groups())
        for group in opt.param_groups:  # the optimiser's own rate (given or its class default), scaled
            group["lr"] = group["lr"] * group.pop("lr_scale", 1.0)
        node = check_lr_schedule(self.hparams.get("lr_schedule"))
        # called by hand (no trainer) for a constant rate too, so the trainer is read only when there is one
        trainer = self._trainer
        sched = build_scheduler(opt, node, int(getattr(trainer, "max_steps", -1) or -1) if trainer else -1)
        if sched is None:
            return opt
        return {"optimizer": opt, "lr_scheduler": {"scheduler": sched, "interval": "step", "frequency": 1}}
