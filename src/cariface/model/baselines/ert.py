"""The ERT row of Table 2: dlib's shape predictor trained, cached and tested inside the training pipeline.

``ERTModule`` is a LightningModule with nothing to optimise, so that
``python -m cariface.train +experiment=table2_ert`` runs it like any other
method and the same :class:`~cariface.callbacks.test_report.TestReport` writes
its figures (same crops, same metrics, same CED, same ms / image timing):

* when fitting starts it reads the training split's crops without augmentation
  (the data module's evaluation transform; ``max_train`` evenly spread), trains
  :class:`~cariface.model.baselines.ert_predictor.ERTBaseline` on them, and caches the
  predictor in ``cache_dir`` (default ``$CARIFACE_CACHE/ert``) under a hash of
  the crops, their landmarks and the options, so a rerun on the same data
  reads it back instead of training again;
* validation and test predict each crop's landmarks inside the oracle box of
  its ground-truth landmarks (the ERT protocol of :mod:`cariface.model.baselines.ert_predictor`;
  the network's crop is itself made from that box).

The predictor lives outside the state dict; a checkpoint carries its bytes
(``checkpoint["cariface_ert"]``, a uint8 tensor plus its box settings, so it
still loads with ``weights_only=True``), and the generic
:func:`cariface.model.module_classes.load_module` rebuilds the module with it
(:meth:`ERTModule.from_checkpoint_dict`), as ``evaluate`` does for the network.
"""

from __future__ import annotations

import json
import logging
import tempfile
import time
from pathlib import Path
from typing import Any

import lightning as L
import numpy as np
import torch

from cariface.assets import load_template
from cariface.eval.baselines import landmark_boxes
from cariface.eval.metrics import landmark_errors
from cariface.geometry.template import template_to_tensors
from cariface.model.baselines.ert_predictor import ERTBaseline
from cariface.model.checkpoint import MODULE_KEY, TEMPLATE_KEY, class_name
from cariface.model.hparams import plain
from cariface.model.test_outputs import TIMED_TEST_BATCHES, denormalize_images, median_ms_per_image
from cariface.utils.cache import ContentHash
from cariface.utils.files import cache_root

log = logging.getLogger(__name__)

_VERSION = "ert-module-v1"
ERT_KEY = "cariface_ert"


def _predictor_bytes(baseline) -> dict:
    """{predictor: uint8 tensor of the dlib .dat, pad, upsample} of an ERTBaseline."""
    with tempfile.TemporaryDirectory() as tmp:
        path = baseline.save(Path(tmp) / "ert.dat")
        data = path.read_bytes()
    return {"predictor": torch.frombuffer(bytearray(data), dtype=torch.uint8).clone(),
            "pad": float(baseline.pad), "upsample": int(baseline.upsample)}


def _predictor_from_bytes(node: dict, where: str):
    if not isinstance(node, dict) or not isinstance(node.get("predictor"), torch.Tensor):
        raise ValueError(f"{where}: {ERT_KEY} must hold the predictor bytes as a uint8 tensor")
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "ert.dat"
        path.write_bytes(node["predictor"].to(torch.uint8).numpy().tobytes())
        Path(f"{path}.json").write_text(json.dumps({"pad": float(node.get("pad", 0.1)),
                                                    "upsample": int(node.get("upsample", 1))}))
        return ERTBaseline.load(path)


def _eval_dataset(datamodule):
    """The training samples with the evaluation transform (no augmentation), or the train loader's dataset."""
    if getattr(datamodule, "train_set", None) is None:
        datamodule.setup("fit")
    if hasattr(datamodule, "_dataset") and hasattr(datamodule, "eval_options"):
        return datamodule._dataset(datamodule.train_set.records, datamodule.eval_options)
    return datamodule.train_dataloader().dataset


class ERTModule(L.LightningModule):
    """dlib ERT trained on the training crops, tested like the network.

    Args:
        template: template spec (only for the mean-shape baseline of the report).
        image_size: crop side (the data module's), pixels.
        options: :meth:`ERTBaseline.train` keyword options (cascade_depth, num_trees_per_cascade_level, ...).
        max_train: at most this many training crops (evenly spread); None: all.
        cache_dir: predictor cache folder; None: ``$CARIFACE_CACHE/ert``.
        test_keep_images: test crops kept for the report grid.
        template_obj: a Template used instead of loading ``template`` (not stored).
        **network_settings: the network's model settings (encoder, pca_init, optimizer, ...) that an
            experiment or sweep sets for every Table 2 row; accepted and unused here.
    """

    def __init__(self, template: str = "bfm", image_size: int = 224, options: dict | None = None,
                 max_train: int | None = None, cache_dir: str | None = None, test_keep_images: int = 16,
                 template_obj: Any = None, **network_settings: Any):
        super().__init__()
        if network_settings:
            log.info("ERTModule: network settings %s do not apply to ERT", sorted(network_settings))
        self.save_hyperparameters({"template": str(template), "image_size": int(image_size),
                                   "options": plain(options) or {}, "max_train": max_train,
                                   "cache_dir": cache_dir, "test_keep_images": int(test_keep_images)})
        self.template = load_template(template_obj if template_obj is not None else template)
        self.baseline = None
        self.cache_file: Path | None = None
        self._dummy = torch.nn.Parameter(torch.zeros(()), requires_grad=False)  # Lightning wants a device anchor
        self.test_outputs: dict[str, Any] = {}
        self._parts: list[dict[str, Any]] = []

    # ---------------------------------------------------------- checkpoints
    def on_save_checkpoint(self, checkpoint: dict) -> None:
        checkpoint[TEMPLATE_KEY] = template_to_tensors(self.template)
        checkpoint[MODULE_KEY] = class_name(self)
        if self.baseline is not None:
            checkpoint[ERT_KEY] = _predictor_bytes(self.baseline)

    def on_load_checkpoint(self, checkpoint: dict) -> None:
        if ERT_KEY in checkpoint:
            self.baseline = _predictor_from_bytes(checkpoint[ERT_KEY], "ERT checkpoint")

    @classmethod
    def from_checkpoint_dict(cls, ckpt: dict, overrides: dict | None = None, map_location="cpu",
                             where: str = "checkpoint") -> ERTModule:
        """The module of a loaded checkpoint dict (``cariface.model.module_classes.load_module``'s ERT branch)."""
        hp = dict(ckpt["hyper_parameters"])
        hp.update(overrides or {})
        tpl = load_template(ckpt[TEMPLATE_KEY]) if TEMPLATE_KEY in ckpt else None
        model = cls(**hp, template_obj=tpl)
        model.load_state_dict(ckpt["state_dict"])
        if ERT_KEY not in ckpt:
            raise ValueError(f"{where}: an ERT checkpoint without its predictor ({ERT_KEY}); "
                             "it was saved before the predictor was trained")
        model.baseline = _predictor_from_bytes(ckpt[ERT_KEY], where)
        return model.to(map_location).eval()

    # ------------------------------------------------------------- training
    def _training_crops(self) -> tuple[np.ndarray, np.ndarray, list[str]]:
        ds = _eval_dataset(self.trainer.datamodule)
        idx = np.arange(len(ds))
        if self.hparams.max_train is not None and len(ds) > int(self.hparams.max_train):
            idx = np.linspace(0, len(ds) - 1, int(self.hparams.max_train)).round().astype(int)
        images, lms, names = [], [], []
        for i in idx:
            item = ds[int(i)]
            images.append(denormalize_images(item["image"][None])[0])
            lms.append(np.asarray(item["landmarks"], dtype=np.float64))
            names.append(str(item.get("name", i)))
        return np.stack(images), np.stack(lms), names

    def on_fit_start(self) -> None:
        images, lms, names = self._training_crops()
        key = ContentHash(_VERSION).array(images).array(lms).settings(self.hparams.options).hexdigest()
        folder = Path(self.hparams.cache_dir) if self.hparams.cache_dir else cache_root() / "ert"
        self.cache_file = folder / f"ert_{key}.dat"
        if self.cache_file.is_file():
            self.baseline = ERTBaseline.load(self.cache_file)
            log.info("ERT: predictor for %d training crops read from %s", len(images), self.cache_file)
            return
        start = time.time()
        self.baseline = ERTBaseline.train(images, lms, **self.hparams.options)
        self.baseline.save(self.cache_file)
        log.info("ERT: trained on %d crops in %.1f s, cached in %s", len(images), time.time() - start, self.cache_file)

    def training_step(self, batch, batch_idx):
        return None  # nothing to optimise: the predictor was trained in on_fit_start

    def configure_optimizers(self):
        return None

    # ----------------------------------------------------------------- eval
    def _predict(self, batch) -> tuple[np.ndarray, float]:
        if self.baseline is None:
            raise ValueError("ERTModule has no trained predictor: run fit first (python -m cariface.train)")
        images = denormalize_images(batch["image"])
        start = time.perf_counter()
        pred = self.baseline.predict(images, landmark_boxes(batch["landmarks"].cpu().double().numpy()))
        return pred, 1000.0 * (time.perf_counter() - start) / len(images)

    def _eval(self, batch, stage: str):
        pred, ms = self._predict(batch)
        gt = batch["landmarks"].cpu().double().numpy()
        errs = landmark_errors(pred, gt)
        for key, val in errs.items():
            self.log(f"{stage}/{key}", float(np.mean(val)), batch_size=len(gt), prog_bar=key == "nme_iod")
        return pred, gt, ms

    def validation_step(self, batch, batch_idx):
        self._eval(batch, "val")

    def on_test_epoch_start(self) -> None:
        self._parts, self.test_outputs = [], {}

    def test_step(self, batch, batch_idx):
        pred, gt, ms = self._eval(batch, "test")
        B = len(gt)
        part = {"names": [str(n) for n in batch.get("name", [f"{batch_idx}_{i}" for i in range(B)])],
                "pred": pred, "gt": gt, "vertex_rmse": np.full(B, np.nan),
                "ms": ms if batch_idx < TIMED_TEST_BATCHES else None}
        kept = sum(len(p.get("images", [])) for p in self._parts)
        n = max(0, min(self.hparams.test_keep_images - kept, B))
        if n:
            part["images"] = denormalize_images(batch["image"][:n])
            part["mesh_2d"] = pred[:n]
        self._parts.append(part)

    def on_test_epoch_end(self) -> None:
        parts = self._parts
        if not parts:
            return
        res: dict[str, Any] = {k: np.concatenate([p[k] for p in parts]) for k in ("pred", "gt", "vertex_rmse")}
        res["names"] = [n for p in parts for n in p["names"]]
        imgs = [p for p in parts if "images" in p]
        if imgs:
            res["images"] = np.concatenate([p["images"] for p in imgs])
            res["mesh_2d"] = np.concatenate([p["mesh_2d"] for p in imgs])
        res["ms_per_image"] = median_ms_per_image([p["ms"] for p in parts])
        res["faces"] = np.zeros((0, 3), dtype=np.int64)
        res["template_landmarks_3d"] = np.asarray(self.template.vertices)[np.asarray(self.template.landmarks)]
        self.test_outputs = res
        self._parts = []
