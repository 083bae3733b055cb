"""CariFaceModule: the paper's network and training step as a LightningModule.

image (B,3,H,W) --Encoder--> (B, shape_dim + 6)
    shape code --ShapeDecoder--> DR (B,V,9) --DeformationModel.decode--> vertices (B,V,3)
    pose raw   --PoseHead-->     pose (B,6)
landmark vertices (silhouette-updated ids) --camera.project--> (B,68,2) crop pixels
    training: contour ids chosen with the labels (the paper's update);
    validation / test / evaluate / Predictor: chosen without labels
    (``eval_contour``, :meth:`CariFaceModule.predict_eval_landmarks`), so no
    scored prediction sees its ground truth.
E = lambda_ver * E_ver + lambda_lan * E_lan   (lambdas set by LambdaSchedule)
    [+ weight * E_head with the optional 2D landmark head (model.landmark_head), whose
    soft-argmax landmarks then replace the projected ones it is set to give]

Hyper-parameters are plain Python types only (no objects), so checkpoints
rebuild the model and load with ``weights_only=True``: the template is named by
``template`` ("bfm", a CaricatureFace folder or a mean_face.obj path) and
re-loaded with :func:`cariface.assets.load_template`; a ``Template``
object passed as ``template_obj`` (e.g. ``datamodule.template``) is used
instead when given and is not stored.
"""

from __future__ import annotations

import copy
from typing import Any

import lightning as L
import numpy as np
import torch

from cariface.eval.metrics import LANDMARK_KEYS, landmark_errors, vertex_rmse
from cariface.geometry.camera import initial_pose, project
from cariface.geometry.landmarks import CONTOUR, IBUG68_FLIP, NUM_CONTOUR, NUM_LANDMARKS
from cariface.model.decoder import ShapeDecoder
from cariface.model.encoder import Encoder
from cariface.model.input_spec import check_refine
from cariface.model.landmark_head import HEAD_POINTS, LandmarkHead, head_loss
from cariface.model.losses import landmark_loss, vertex_loss
from cariface.model.lr_schedule import build_scheduler, check_lr_schedule
from cariface.model.pose import PoseHead
from cariface.model.silhouette import gather_landmarks, update_landmark_ids
from cariface.utils.imagenet import IMAGENET_MEAN, IMAGENET_STD

EVAL_CONTOUR_MODES = ("visibility", "fixed")
HEAD_DEFAULTS = {"enabled": False, "weight": 1.0, "points": "inner", "width": 64}
TIMED_TEST_BATCHES = 6  # test batches whose prediction is timed again for ms / image
# Faces per pass of eval_landmarks on the CPU ("auto"). One thread, 32 faces with the test-time flip,
# the transfer / demo checkpoints: 24 / 29 ms per face in chunks of 4, 29 / 29 in chunks of 2,
# 31 / 32 in chunks of 8, 61 / 71 all at once: a large batch's activations leave the caches
# (docs/benchmarks.md, twenty-third landing).
CPU_EVAL_CHUNK = 4


def eval_chunk(chunk: int | str | None, device: torch.device | str) -> int | None:
    """Faces per pass of :meth:`CariFaceModule.eval_landmarks`: ``"auto"`` -> 4 on the CPU, None (no limit) elsewhere.

    Raises:
        ValueError: for anything but None, "auto" or a positive integer.
    """
    if chunk == "auto":
        return CPU_EVAL_CHUNK if torch.device(device).type == "cpu" else None
    if chunk is None:
        return None
    if isinstance(chunk, (str, bool)) or int(chunk) != chunk or int(chunk) < 1:
        raise ValueError(f"the chunk (network_batch) must be None, 'auto' or a positive number of faces, got {chunk!r}")
    return int(chunk)


def median_ms_per_image(timings: list) -> float:
    """Median of per-batch ms / image, leaving out the first (warm-up) batch when there are more."""
    t = [float(x) for x in timings if x is not None]
    return float(np.median(t[1:] if len(t) > 1 else t)) if t else float("nan")


def _plain(x: Any) -> Any:
    """DictConfig/ListConfig/tuples -> plain dict/list so hparams pickle-free."""
    try:
        from omegaconf import DictConfig, ListConfig, OmegaConf

        if isinstance(x, (DictConfig, ListConfig)):
            return OmegaConf.to_container(x, resolve=True)
    except ImportError:  # pragma: no cover
        pass
    if isinstance(x, dict):
        return {str(k): _plain(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_plain(v) for v in x]
    return x


def denormalize_images(image: torch.Tensor) -> np.ndarray:
    """(B,3,H,W) ImageNet-normalised float -> (B,H,W,3) uint8 RGB."""
    mean = torch.tensor(IMAGENET_MEAN, device=image.device).view(1, 3, 1, 1)
    std = torch.tensor(IMAGENET_STD, device=image.device).view(1, 3, 1, 1)
    x = (image.detach().float() * std + mean).clamp(0, 1) * 255.0
    return x.round().to(torch.uint8).permute(0, 2, 3, 1).cpu().numpy()


class CariFaceModule(L.LightningModule):
    """Encoder + decoder + mesh solve + projection, trained with E_ver and E_lan.

    Args:
        template: template spec string (stored in the checkpoint).
        image_size: crop side in pixels (the data module's ``image_size``).
        encoder: ``{arch, weights}`` for :class:`Encoder`.
        shape_dim: shape code size (210).
        decoder_hidden: decoder hidden sizes (300, 500); the last is the PCA size.
        pca_init: initialise the decoder's last layer from the training set's
            DR PCA when fitting starts from scratch (:meth:`on_fit_start`).
        pca: settings of that PCA: ``num_components`` (default: the decoder's basis
            size), ``max_meshes``, ``source`` ("encoded" | "fitted"), ``cache_dir``.
        silhouette_update: re-choose contour landmark vertices every step.
        eval_contour: how validation, test, ``evaluate`` and the Predictor choose the
            17 contour vertices, without labels: "visibility" (the label-free
            silhouette rule, when ``silhouette_update`` is on) or "fixed" (the
            template's landmark ids). Training always uses the label rule.
        lambda_ver, lambda_lan: initial loss weights (the LambdaSchedule callback updates them).
        loss_reduction: "sum" (over points, then batch mean) or "mean".
        optimizer: Hydra node (``_target_``, ``_partial_: true``, lr, ...) as a plain dict.
        solver_backend: passed to DeformationModel.
        box_fill: fraction of the crop covered by the landmark box at pose zero.
        test_keep_images: how many test images (with predictions) to keep for the report grid.
        eval_flip: label-free landmarks are the mean of the crop's and its mirror image's
            (test-time flip, :meth:`eval_landmarks`; an inference setting, off for the paper).
        predict_refine: the refinement the recipe recommends to :class:`cariface.api.Predictor`
            (``{"passes": int, "context": None | float}``, :func:`cariface.model.input_spec.check_refine`);
            stored only, for the Predictor and the real-transfer sweep after testing.
        landmark_head: the 2D heat-map head (:mod:`cariface.model.landmark_head`, a sim-to-real
            switch, off by default): ``enabled``, ``weight`` (of its loss, mean distance in crop
            sides, beside E_ver and E_lan), ``points`` ("inner": it gives points 17-67 and the
            mesh the contour; "all": all 68), ``width`` (channels).
        template_obj: optional Template used instead of loading ``template`` (not stored).
    """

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
        template_obj: Any = None,
    ):
        super().__init__()
        encoder = _plain(encoder) or {"arch": "resnet34", "weights": None}
        lr_scale = encoder.get("lr_scale", 1.0)
        if not isinstance(lr_scale, (int, float)) or isinstance(lr_scale, bool) or not 0 < float(lr_scale) < float("inf"):
            raise ValueError(f"model.encoder.lr_scale must be a positive number (the backbone's rate / the optimiser's), "
                             f"got {lr_scale!r}")
        optimizer = _plain(optimizer) or {"_target_": "torch.optim.Adam", "_partial_": True, "lr": 1e-4}
        if eval_contour not in EVAL_CONTOUR_MODES:
            raise ValueError(f"model.eval_contour must be one of {EVAL_CONTOUR_MODES}, got {eval_contour!r}")
        head = {**HEAD_DEFAULTS, **(_plain(landmark_head) or {})}
        if set(head) - set(HEAD_DEFAULTS):
            raise ValueError(f"unknown model.landmark_head settings {sorted(set(head) - set(HEAD_DEFAULTS))}; "
                             f"known: {sorted(HEAD_DEFAULTS)}")
        if head["points"] not in HEAD_POINTS:
            raise ValueError(f"model.landmark_head.points must be one of {HEAD_POINTS}, got {head['points']!r}")
        lr_schedule = check_lr_schedule(_plain(lr_schedule))
        predict_refine = check_refine(_plain(predict_refine))
        if loss_reduction not in ("sum", "mean"):
            raise ValueError(f"model.loss_reduction must be 'sum' or 'mean', got {loss_reduction!r}")
        self.save_hyperparameters(
            {
                "template": str(template),
                "image_size": int(image_size),
                "encoder": encoder,
                "shape_dim": int(shape_dim),
                "decoder_hidden": [int(h) for h in _plain(decoder_hidden)],
                "pca_init": bool(pca_init),
                "pca": _plain(pca) or {},
                "silhouette_update": bool(silhouette_update),
                "eval_contour": str(eval_contour),
                "lambda_ver": float(lambda_ver),
                "lambda_lan": float(lambda_lan),
                "loss_reduction": str(loss_reduction),
                "optimizer": optimizer,
                "solver_backend": str(solver_backend),
                "box_fill": float(box_fill),
                "test_keep_images": int(test_keep_images),
                "eval_flip": bool(eval_flip),
                "landmark_head": {"enabled": bool(head["enabled"]), "weight": float(head["weight"]),
                                  "points": str(head["points"]), "width": int(head["width"])},
                "lr_schedule": lr_schedule,
                "predict_refine": predict_refine,
            }
        )
        from cariface.assets.templates import load_template

        if template_obj is None and str(template) in ("None", "dataset", ""):
            raise ValueError(
                f"template {template!r} names no mesh and no Template was given (the data module has none); "
                "set template=bfm or a mesh path"
            )
        tpl = load_template(template_obj if template_obj is not None else template)
        if tpl.landmarks is None:
            raise ValueError(f"template {template!r} has no landmark ids; the model needs 68 landmark vertices")
        self.template = tpl
        from cariface.geometry.deformation import DeformationModel

        self.deformation = DeformationModel(tpl, backend=solver_backend)
        V = tpl.num_vertices
        self.encoder = Encoder(encoder.get("arch", "resnet34"), int(shape_dim) + 6, encoder.get("weights"))
        self.decoder = ShapeDecoder(V, int(shape_dim), self.hparams.decoder_hidden)
        lm3d = np.asarray(tpl.vertices)[np.asarray(tpl.landmarks)]
        self.pose_head = PoseHead(int(image_size), *initial_pose(lm3d, int(image_size), box_fill))
        with torch.no_grad():  # pose part of the head at zero: training starts frontal and centred
            self.encoder.head.weight[shape_dim:].zero_()
            self.encoder.head.bias[shape_dim:].zero_()
        self.landmark_head = None
        if head["enabled"]:
            self.landmark_head = LandmarkHead(*self.encoder.pyramid_channels, NUM_LANDMARKS, int(head["width"]))
        self.register_buffer("flip_index", torch.as_tensor(IBUG68_FLIP, dtype=torch.long), persistent=False)
        self.register_buffer("landmark_ids", torch.as_tensor(np.asarray(tpl.landmarks), dtype=torch.long), persistent=False)
        cand = tpl.contour_candidates
        if cand is None:
            cand = np.asarray(tpl.landmarks)[CONTOUR, None]  # no candidates: the update keeps the fixed ids
        self.register_buffer("contour_candidates", torch.as_tensor(np.asarray(cand), dtype=torch.long), persistent=False)
        self.register_buffer("faces", torch.as_tensor(np.asarray(tpl.faces), dtype=torch.long), persistent=False)
        self.lambda_ver = float(lambda_ver)
        self.lambda_lan = float(lambda_lan)
        self.fit_start_step: int | None = None
        self.test_outputs: dict[str, Any] = {}
        self._test_parts: list[dict[str, Any]] = []
        self._eval_sums: dict[str, dict[str, tuple[float, int]]] = {}
        self._test_skipped: list[dict[str, str]] = []

    # ----------------------------------------------------------------- model
    @torch.no_grad()
    def init_decoder_from_pca(self, mean, components, explained_variance) -> None:
        """Put the DR PCA (mean (9V,), components (k,9V), explained_variance (k,)) into the decoder's last layer."""
        self.decoder.init_from_pca(mean, components, explained_variance)

    def init_decoder_from_training_pca(self, datamodule) -> bool:
        """The decoder's last layer from the DR PCA of ``datamodule``'s training meshes (``hparams.pca``).

        Returns False (and logs why) when the data module has no training meshes.
        """
        import logging

        from cariface.space.pca import load_or_build_pca, training_items

        log = logging.getLogger("cariface.train")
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
        k = min(int(settings.pop("num_components", self.decoder.basis_size)), self.decoder.basis_size)
        pca = load_or_build_pca(items, self.template, n_components=k, source=settings.pop("source", "encoded"),
                                cache_dir=settings.pop("cache_dir", None), dm=self.deformation)
        if settings:
            raise ValueError(f"unknown model.pca settings {sorted(settings)}")
        self.init_decoder_from_pca(pca.mean, pca.components, pca.explained_variance)
        log.info("decoder initialised from a DR PCA of %d meshes (%d components)", len(items), pca.n_components)
        return True

    def on_fit_start(self) -> None:
        # Here rather than in setup("fit"): Lightning has restored a given checkpoint by now and
        # knows trainer.ckpt_path, so a resumed run keeps its weights and builds no PCA.
        if self.hparams.pca_init and self.trainer.ckpt_path is None:
            self.init_decoder_from_training_pca(self.trainer.datamodule)

    def forward(self, image: torch.Tensor) -> dict[str, torch.Tensor]:
        """image (B,3,H,W) normalised -> dict(dr (B,V,9), vertices (B,V,3) template units, pose (B,6)
        [, head_landmarks (B,68,2) crop px when the landmark head is enabled])."""
        return self.decode(*self.encode(image))

    def decode(self, out: torch.Tensor, head_lm: torch.Tensor | None = None) -> dict[str, torch.Tensor]:
        """Encoder code (B, shape_dim + 6) [and head landmarks (B,68,2)] -> :meth:`forward`'s dict."""
        code, raw_pose = out[:, : self.hparams.shape_dim], out[:, self.hparams.shape_dim :]
        dr = self.decoder(code)
        # the sparse solve runs in full float32 whatever the trainer's precision
        with torch.autocast(device_type=out.device.type, enabled=False):
            vertices = self.deformation.decode(dr.float())
            pose = self.pose_head(raw_pose.float())
        res = {"dr": dr, "vertices": vertices, "pose": pose}
        if head_lm is not None:
            res["head_landmarks"] = head_lm
        return res

    def encode(self, image: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor | None]:
        """image (B,3,H,W) -> (encoder code (B, shape_dim + 6), head landmarks (B,68,2) crop px or None)."""
        if self.landmark_head is None:
            return self.encoder(image), None
        out, f8, f16 = self.encoder.pyramid(image)
        return out, self.landmark_head(f8, f16, int(self.hparams.image_size))

    def landmark_ids_for(self, vertices, pose, target=None, silhouette: bool | None = None, mode: str = "label"):
        """(B,68) landmark vertex ids, silhouette-updated when enabled (see cariface.model.silhouette)."""
        use = self.hparams.silhouette_update if silhouette is None else silhouette
        B = vertices.shape[0]
        if target is None and mode == "label":
            mode = "visibility"  # no labels (inference): the rule the synthetic labels follow
        if not use:
            return self.landmark_ids.expand(B, NUM_LANDMARKS)
        return update_landmark_ids(vertices, pose, self.landmark_ids, self.contour_candidates, target, mode, self.faces)

    def predict_landmarks(self, vertices, pose, target=None, silhouette=None, mode="label"):
        """Projected landmarks (B,68,2) crop pixels from vertices (B,V,3) and pose (B,6)."""
        ids = self.landmark_ids_for(vertices, pose, target, silhouette, mode)
        return project(gather_landmarks(vertices, ids), pose)

    @torch.no_grad()
    def time_prediction(self, image: torch.Tensor) -> float:
        """Milliseconds per image of ``forward`` plus label-free landmark projection on ``image``'s device.

        The same measurement for every Table 2 method (the ERT module times its
        own predictor the same way): wall clock around one batch, synchronised on CUDA.
        """
        import time

        sync = torch.cuda.synchronize if image.device.type == "cuda" else (lambda: None)
        sync()
        start = time.perf_counter()
        self.eval_landmarks(image)
        sync()
        return 1000.0 * (time.perf_counter() - start) / max(1, image.shape[0])

    @property
    def eval_uses_silhouette(self) -> bool:
        """Whether the label-free landmarks re-choose the contour vertices (``eval_contour`` "visibility")."""
        return bool(self.hparams.silhouette_update and self.hparams.get("eval_contour", "visibility") == "visibility")

    def eval_landmark_ids(self, vertices, pose):
        """(B,68) landmark vertex ids of :meth:`predict_eval_landmarks` (label-free).

        The visibility rule runs on the sub-mesh it reads (:class:`~cariface.model.silhouette.VisibilityRule`):
        the same ids as the full-mesh update, without the normals of every vertex.
        """
        if not self.eval_uses_silhouette:
            return self.landmark_ids_for(vertices, pose, None, silhouette=False, mode="visibility")
        rule = self.__dict__.get("_visibility_rule")
        if rule is None:  # built once from the constant id buffers (a plain attribute: not in the state dict)
            from cariface.model.silhouette import VisibilityRule

            rule = VisibilityRule(self.landmark_ids, self.contour_candidates, self.faces)
            self.__dict__["_visibility_rule"] = rule
        return rule(vertices, pose)

    def predict_eval_landmarks(self, vertices, pose, head_landmarks=None):
        """Label-free landmarks (B,68,2) crop pixels: the one path of validation, test, evaluate and Predictor.

        The contour vertices follow ``eval_contour`` ("visibility": the label-free
        silhouette rule when the model uses the silhouette update; "fixed": the
        template ids), never the ground truth. ``head_landmarks`` (B,68,2), the
        forward pass's ``head_landmarks`` when the landmark head is enabled, replace
        the projected points its ``points`` setting names (:meth:`with_head`).
        """
        return self._eval_points(vertices, pose, head_landmarks)[0]

    def _eval_points(self, vertices, pose, head_landmarks=None):
        """(label-free landmarks (B,68,2), the vertex ids (B,68) the projected ones come from)."""
        ids = self.eval_landmark_ids(vertices, pose)
        if head_landmarks is not None and self.head_gives_every_point:
            return head_landmarks.to(vertices.dtype), ids  # what with_head returns: no projection to throw away
        return self.with_head(project(gather_landmarks(vertices, ids), pose), head_landmarks), ids

    def eval_landmarks(self, image: torch.Tensor, chunk: int | str | None = "auto", mesh: bool = True
                       ) -> tuple[dict[str, torch.Tensor], torch.Tensor]:
        """Forward pass and label-free landmarks of crops ``image`` (B,3,S,S): (forward's dict, (B,68,2) crop px).

        The dict gains ``landmark_ids`` (B,68), the vertex ids the projected points come from.

        With ``eval_flip`` the landmarks are the mean of this crop's and those of its
        mirror image (flipped back and re-ordered); the mesh and pose stay this crop's.

        ``chunk`` faces go through the network at a time (:func:`eval_chunk`; "auto": 4 on
        the CPU): each face's numbers are its own, to float round-off, whatever the chunk.

        ``mesh=False`` is for callers that need only the landmarks (a refinement pass, scoring):
        when they do not come from the mesh (:attr:`landmarks_need_no_mesh`), nothing is decoded
        or solved, and the dict holds only ``code`` (B, shape_dim + 6), the encoder's output, from
        which :meth:`decode_mesh` gives the mesh later. The landmarks are the same numbers. Otherwise
        it changes nothing.
        """
        n = eval_chunk(chunk, image.device)
        if n is None or image.shape[0] <= n:
            return self._eval_chunk(image, mesh)
        parts = [self._eval_chunk(part, mesh) for part in image.split(n)]
        return {k: torch.cat([p[0][k] for p in parts]) for k in parts[0][0]}, torch.cat([p[1] for p in parts])

    @property
    def landmarks_need_no_mesh(self) -> bool:
        """Whether the label-free landmarks come from the landmark head alone (``points: all``), mirror included."""
        return self.head_gives_every_point and type(self).forward is CariFaceModule.forward

    def decode_mesh(self, code: torch.Tensor, chunk: int | str | None = "auto") -> dict[str, torch.Tensor]:
        """The mesh of crops whose landmarks came from ``eval_landmarks(mesh=False)``.

        Args:
            code: (B, shape_dim + 6) that call's ``code``.
            chunk: faces per pass, as for :meth:`eval_landmarks`.
        Returns:
            :meth:`eval_landmarks`'s dict without ``head_landmarks``: dr, vertices, pose and
            landmark_ids (the contour rule's, label-free), the same numbers to float round-off.
        """
        n = eval_chunk(chunk, code.device)
        parts = []
        for part in (code,) if n is None or code.shape[0] <= n else code.split(n):
            parts.append(self._decoded(part))
        return {k: torch.cat([p[k] for p in parts]) for k in parts[0]}

    def _decoded(self, code: torch.Tensor, head_lm: torch.Tensor | None = None) -> dict[str, torch.Tensor]:
        """:meth:`decode` with the label-free landmark ids (``landmark_ids`` (B, 68)) of the decoded mesh."""
        out = self.decode(code, head_lm)
        out["landmark_ids"] = self.eval_landmark_ids(out["vertices"], out["pose"])
        return out

    def _eval_chunk(self, image: torch.Tensor, mesh: bool = True) -> tuple[dict[str, torch.Tensor], torch.Tensor]:
        """:meth:`eval_landmarks` of the crops in one pass."""
        if self.landmarks_need_no_mesh:
            return self._eval_head_points(image, mesh)
        if not self.hparams.get("eval_flip", False):
            return self._eval_once(image)
        # the crop and its mirror go through the network as one batch
        B = image.shape[0]
        out, lm = self._eval_once(torch.cat([image, torch.flip(image, dims=[-1])]))
        return {k: v[:B] for k, v in out.items()}, 0.5 * (lm[:B] + self.mirror_landmarks(lm[B:], image.shape[-1]))

    def _eval_head_points(self, image: torch.Tensor, mesh: bool) -> tuple[dict[str, torch.Tensor], torch.Tensor]:
        """:meth:`_eval_chunk` for a head that gives every point: the landmarks are the head's (with the flip,
        the mean of the crop's and its mirror's, one batch); only the crops' codes are decoded and solved, and
        none with ``mesh=False``, which returns ({"code"}, landmarks)."""
        B = image.shape[0]
        flip = bool(self.hparams.get("eval_flip", False))
        enc, head = self.encode(torch.cat([image, torch.flip(image, dims=[-1])]) if flip else image)
        lm = head[:B].to(torch.float32)  # the projected points' dtype: the solve runs in float32
        if flip:
            lm = 0.5 * (lm + self.mirror_landmarks(head[B:].to(lm.dtype), image.shape[-1]))
        if not mesh:
            return {"code": enc[:B]}, lm
        return self._decoded(enc[:B], head[:B]), lm

    def _eval_once(self, image: torch.Tensor) -> tuple[dict[str, torch.Tensor], torch.Tensor]:
        """:meth:`eval_landmarks` of one crop, without the flip."""
        out = self(image)
        lm, out["landmark_ids"] = self._eval_points(out["vertices"], out["pose"], out.get("head_landmarks"))
        return out, lm  # landmark_ids: for callers that place the mesh (the Predictor)

    def mirror_landmarks(self, landmarks: torch.Tensor, width: int) -> torch.Tensor:
        """(B,68,2) landmarks of a mirrored crop of ``width`` px -> those of the crop (x -> width - 1 - x, re-ordered)."""
        lm = landmarks[:, self.flip_index]
        return torch.stack([(width - 1) - lm[..., 0], lm[..., 1]], -1)

    @property
    def head_gives_every_point(self) -> bool:
        """Whether the landmark head's points replace all 68 projected ones (``landmark_head.points: all``)."""
        return self.landmark_head is not None and self.hparams.landmark_head["points"] == "all"

    def with_head(self, landmarks, head_landmarks):
        """(B,68,2) projected landmarks with the head's points put in (unchanged without a head)."""
        if head_landmarks is None or self.landmark_head is None:
            return landmarks
        if self.head_gives_every_point:
            return head_landmarks.to(landmarks.dtype)
        # inner points from the head, contour (0-16) from the mesh's silhouette rule
        return torch.cat([landmarks[:, :NUM_CONTOUR], head_landmarks[:, NUM_CONTOUR:].to(landmarks.dtype)], 1)

    # -------------------------------------------------------------- training
    def on_train_start(self) -> None:
        # after a resume the restored step shows here; kept for logs and tests
        self.fit_start_step = int(self.trainer.global_step)
        if self.fit_start_step:
            import logging

            logging.getLogger("cariface.train").info("training resumes at step %d", self.fit_start_step)

    def _losses(self, batch, out, lm2d):
        red = self.hparams.loss_reduction
        l_lan = landmark_loss(lm2d, batch["landmarks"].float(), red)
        if "vertices" in batch and batch["vertices"] is not None:
            l_ver = vertex_loss(out["vertices"], batch["vertices"].float(), batch.get("has_vertices"), red)
        else:
            l_ver = out["vertices"].sum() * 0.0
        return l_ver, l_lan

    def _head_loss(self, batch, out):
        """The landmark head's loss against every labelled point (0 without a head)."""
        if "head_landmarks" not in out:
            return None
        return head_loss(out["head_landmarks"], batch["landmarks"].float(), int(self.hparams.image_size))

    def training_step(self, batch, batch_idx):
        out = self(batch["image"])
        lm2d = self.predict_landmarks(out["vertices"], out["pose"], batch["landmarks"])
        l_ver, l_lan = self._losses(batch, out, lm2d)
        loss = self.lambda_ver * l_ver + self.lambda_lan * l_lan
        B = batch["image"].shape[0]
        l_head = self._head_loss(batch, out)
        if l_head is not None:
            loss = loss + float(self.hparams.landmark_head["weight"]) * l_head
            self.log("train/loss_head", l_head, batch_size=B)
        self.log("train/loss", loss, batch_size=B, prog_bar=True)
        self.log("train/loss_ver", l_ver, batch_size=B)
        self.log("train/loss_lan", l_lan, batch_size=B)
        return loss

    def _eval_step(self, batch, stage: str):
        gt = batch["landmarks"].float()
        # the ground truth only scores the prediction; it never chooses a vertex
        out, lm2d = self.eval_landmarks(batch["image"])
        l_ver, l_lan = self._losses(batch, out, lm2d)
        B = gt.shape[0]
        gt_np = gt.cpu().double().numpy()
        per_image: dict[str, Any] = {}
        if stage == "val":  # the test metrics: TestReport, once, over the gathered split
            per_image.update(landmark_errors(lm2d.detach().cpu().double().numpy(), gt_np))
        if stage == "test" and self.hparams.silhouette_update:
            # diagnosis only (how much the labels would help the contour); under its
            # own name (test_oracle/) so that no checkpoint choice or summary reads it
            oracle = self.predict_landmarks(out["vertices"], out["pose"], gt, mode="label")
            per_image["oracle_nme_iod"] = landmark_errors(oracle.detach().cpu().double().numpy(), gt_np)["nme_iod"]
        # per-image sums and counts; the epoch end reduces them over the ranks (utils.distributed)
        acc = self._eval_sums.setdefault(stage, {})
        for key, val in [*per_image.items(), ("loss_lan", [float(l_lan) * B]), ("loss_ver", [float(l_ver) * B])]:
            s, n = acc.get(key, (0.0, 0))
            acc[key] = (s + float(np.sum(val)), n + B)
        return out, lm2d

    def _log_eval_means(self, stage: str) -> None:
        """Log ``stage/<key>``: the mean over every image of every rank (sum and count reduced, not a mean of means)."""
        from cariface.utils.distributed import mean_over_ranks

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
        part: dict[str, Any] = {
            "ms": self.time_prediction(batch["image"]) if batch_idx < TIMED_TEST_BATCHES else None,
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
        from cariface.utils.distributed import gather_objects

        self._log_eval_means("test")
        # Under DDP every rank scored its share: gather the shares (a no-op in one process)
        # and put the images back in dataset order, so that the report covers the whole set.
        shares = gather_objects(self._test_parts)
        self._test_parts = []
        parts = [p for share in shares for p in share]
        skipped = [s for share in gather_objects(self._test_skipped) for s in share]
        self._test_skipped = []
        if not parts:
            if skipped:
                self.test_outputs = {"skipped": skipped}
            return
        pos = _dataset_positions(shares)  # one array per part
        order = np.argsort(np.concatenate(pos), kind="stable")
        names = [n for p in parts for n in p["names"]]
        res: dict[str, Any] = {"names": [names[i] for i in order]}
        for key in ("pred", "gt", "vertex_rmse"):
            res[key] = np.concatenate([p[key] for p in parts])[order]
        kept = [(p, q[: len(p["images"])]) for p, q in zip(parts, pos) if "images" in p]
        if kept:
            # each rank kept its own first images; the report shows those of the first positions
            first = np.argsort(np.concatenate([q for _, q in kept]), kind="stable")[: self.hparams.test_keep_images]
            res["images"] = np.concatenate([p["images"] for p, _ in kept])[first]
            res["mesh_2d"] = np.concatenate([p["mesh_2d"] for p, _ in kept])[first]
        res["ms_per_image"] = median_ms_per_image([p["ms"] for p in parts])
        res["skipped"] = skipped
        res["faces"] = self.faces.cpu().numpy()
        res["template_landmarks_3d"] = np.asarray(self.template.vertices)[np.asarray(self.template.landmarks)]
        self.test_outputs = res

    def on_save_checkpoint(self, checkpoint: dict) -> None:
        from cariface.geometry.template import template_to_tensors
        from cariface.model.checkpoint import MODULE_KEY, TEMPLATE_KEY, module_target

        checkpoint[TEMPLATE_KEY] = template_to_tensors(self.template)
        checkpoint[MODULE_KEY] = module_target(self)  # the Table 2 subclasses reload as themselves
        from cariface.model.input_spec import INPUT_KEY, InputSpec

        # the crop rule lives in the data module; store it so evaluate/predict need no flags
        dm = getattr(getattr(self, "_trainer", None), "datamodule", None)
        checkpoint[INPUT_KEY] = InputSpec.from_datamodule(dm, int(self.hparams.image_size)).to_dict()

    def _param_groups(self) -> list:
        """The optimiser's parameter groups: all parameters, or the backbone apart.

        With ``encoder.lr_scale`` s != 1 the encoder's layers before its final linear
        head learn at s x the optimiser's rate (a sim-to-real switch: a small s keeps the
        ImageNet features, which real pictures share, closer to where they started); the
        head, the decoder, the pose and the 2D landmark head keep the full rate.
        """
        scale = float(self.hparams.encoder.get("lr_scale", 1.0))
        if scale == 1.0:
            return list(self.parameters())
        head = {id(p) for p in self.encoder.head.parameters()}
        backbone = [p for p in self.encoder.parameters() if id(p) not in head]
        inner = {id(p) for p in backbone}
        rest = [p for p in self.parameters() if id(p) not in inner]
        return [{"params": backbone, "lr_scale": scale}, {"params": rest}]

    def configure_optimizers(self):
        # not hydra's instantiate: the node may come from a checkpoint file (cariface.utils.targets)
        from cariface.utils.targets import build_optimizer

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


def _dataset_positions(shares: list[list[dict[str, Any]]]) -> list[np.ndarray]:
    """Test-set position of every item of every part, parts listed rank by rank.

    ``shares[r]`` holds rank ``r``'s parts (batches) in the order it scored them; its
    ``i``-th item is position ``r + W * i`` of the set (``cariface.utils.distributed.eval_sampler``;
    plain order for one process).
    """
    from cariface.utils.distributed import interleaved_order

    out = []
    for r, share in enumerate(shares):
        sizes = [len(p["names"]) for p in share]
        if not sizes:
            continue
        # this rank's positions: entry r of the interleaving of len(shares) ranks
        mine = interleaved_order([sum(sizes) if k == r else 0 for k in range(len(shares))])
        out.extend(np.split(mine, np.cumsum(sizes)[:-1]))
    return out
