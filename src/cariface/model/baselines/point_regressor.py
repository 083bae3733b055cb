"""What the 2D landmark regressors of Table 2 (DAN, VCNN) share: points in, points out, no mesh.

:class:`PointRegressorNet` is a plain ``torch.nn.Module`` with the network's inference contract
(:meth:`infer` -> :class:`~cariface.model.net_output.NetOutput`, crop pixels, no label seen), so
validation, test, ``cariface.evaluate``, the TestReport and the Predictor treat it like the L-PCA
row: ``gives_mesh = False``, and its "vertices" are its 68 points (module docstring of
:mod:`cariface.model.baselines.networks`).

Coordinates. A subclass regresses points in *normalised crop coordinates*, the convention of
``torch.nn.functional.grid_sample`` with ``align_corners=False``: ``n = (2 x + 1) / S - 1`` for a
crop pixel ``x`` of a crop of side ``S`` (pixel centres at integers, the crop spanning [-1, 1]).
:meth:`PointRegressorNet.to_pixels` maps them to crop pixels (x right, y down).

The network settings a checkpoint stores for every row (``cariface.model.hparams.NETWORK_KEYS``)
are all accepted; the mesh ones (``shape_dim``, ``decoder_hidden``, the contour rule, the solver)
mean nothing here and are ignored. The row's own architecture is set by ``model.encoder``:
``arch`` names the row (another name is ignored with a warning: the row's CNN is its class's),
``weights`` must be null (the rows train from scratch, as in their papers) and the rest are the
row's settings (:attr:`PointRegressorNet.settings`).
"""

from __future__ import annotations

import logging
from typing import Any

import numpy as np
import torch
from torch import nn

from cariface.eval.baselines import frontal_landmarks
from cariface.geometry.landmarks import IBUG68_FLIP, NUM_LANDMARKS
from cariface.geometry.template import Template
from cariface.model.chunks import infer_in_chunks
from cariface.model.hparams import check_head, plain
from cariface.model.net_output import NetOutput

log = logging.getLogger(__name__)

__all__ = ["PointRegressorNet", "template_mean_shape"]

_SHARED_ENCODER_KEYS = ("arch", "weights", "lr_scale")  # the model config's encoder node always has these


def template_mean_shape(template: Template, box_fill: float) -> np.ndarray:
    """(68, 2) float64 normalised crop coordinates of the template's frontal landmarks, their box's
    larger side ``box_fill`` of the crop, centred (the crop rule's framing, before any data is seen)."""
    pts = frontal_landmarks(np.asarray(template.vertices)[np.asarray(template.landmarks)])
    lo, hi = pts.min(0), pts.max(0)
    side = float(max(hi - lo))
    if not side > 0:
        raise ValueError(f"template {template.name!r}: its 68 landmarks span no area")
    return (pts - (lo + hi) / 2) * (2.0 * float(box_fill) / side)


class PointRegressorNet(nn.Module):
    """Base of the 2D landmark regressors: crops -> 68 points in crop pixels, one call to infer.

    Args:
        template: the Template (its 68 landmark ids give the mean shape before training and the
            mean-shape baseline of the report; no mesh is predicted).
        image_size: crop side S in pixels.
        encoder: the row's architecture (module docstring; keys of :attr:`settings`).
        box_fill: larger side of the template's landmark box / crop side, for the initial mean shape.
        landmark_head: must be disabled (these rows have no separate head).
        eval_flip: label-free landmarks are the mean of the crop's and its mirror image's.
        shape_dim, decoder_hidden, silhouette_update, eval_contour, solver_backend: mesh settings
            every checkpoint stores; ignored.

    Buffers: ``mean_shape`` (68, 2) normalised crop coordinates (saved: the modules fit it to the
    training landmarks).
    """

    gives_mesh = False  # its "vertices" are the 68 points: nothing to score or fit as a face mesh
    landmark_head = None  # the network-wide attribute the real-transfer options read
    head_points = "all"
    row = "point regressor"
    """The row's name in messages and the ``encoder.arch`` it expects."""
    settings: dict[str, Any] = {}
    """The row's ``model.encoder`` settings and their defaults (subclasses)."""

    def __init__(self, template: Template, image_size: int = 224, encoder: dict | None = None,
                 box_fill: float = 1 / 1.2, landmark_head: dict | None = None, eval_flip: bool = False,
                 shape_dim: Any = None, decoder_hidden: Any = None, silhouette_update: Any = None,
                 eval_contour: Any = None, solver_backend: Any = None):
        super().__init__()
        if not isinstance(template, Template):
            raise ValueError(f"{type(self).__name__} needs a Template, got {type(template).__name__}")
        if template.landmarks is None:
            raise ValueError(f"template {template.name!r} has no landmark ids; the {self.row} row needs 68 of them")
        if check_head(landmark_head)["enabled"]:
            raise ValueError(f"model.landmark_head.enabled: the {self.row} row has no landmark head "
                             "(its points are its own output); leave it disabled")
        self.template = template
        self.image_size, self.box_fill, self.eval_flip = int(image_size), float(box_fill), bool(eval_flip)
        self.arch = self.read_settings(encoder)
        self.register_buffer("mean_shape", torch.as_tensor(template_mean_shape(template, box_fill),
                                                           dtype=torch.float32))
        self.register_buffer("flip_index", torch.as_tensor(IBUG68_FLIP, dtype=torch.long), persistent=False)
        self.register_buffer("landmark_ids", torch.arange(NUM_LANDMARKS), persistent=False)
        # no mesh: an empty face list, so that nothing draws or writes a wireframe of 68 points
        self.register_buffer("faces", torch.zeros(0, 3, dtype=torch.long), persistent=False)

    def read_settings(self, encoder: dict | None) -> dict[str, Any]:
        """``model.encoder`` -> the row's settings (:attr:`settings` filled in); ValueError for an unknown
        key or ImageNet weights, a warning for another ``arch``."""
        node = dict(plain(encoder) or {})
        unknown = sorted(set(node) - set(_SHARED_ENCODER_KEYS) - set(self.settings))
        if unknown:
            raise ValueError(f"unknown model.encoder settings {unknown} for the {self.row} row; "
                             f"known: {sorted(self.settings)} (and arch, weights)")
        if node.get("weights") not in (None, "none", "null"):
            raise ValueError(f"model.encoder.weights={node['weights']!r}: the {self.row} row has its own CNN, "
                             "trained from scratch; set it to null")
        arch = node.get("arch", self.row)
        if arch not in (None, self.row):
            log.warning("model.encoder.arch=%r ignored: the %s row is its own CNN", arch, self.row)
        out = {}
        for key, default in self.settings.items():
            try:
                out[key] = type(default)(node.get(key, default))
            except (TypeError, ValueError):
                raise ValueError(f"model.encoder.{key}={node[key]!r} for the {self.row} row: expected "
                                 f"a {type(default).__name__}") from None
        return out

    # ------------------------------------------------------------- the points
    def regress(self, image: torch.Tensor) -> list[torch.Tensor]:  # pragma: no cover - subclasses
        """image (B,3,S,S) normalised -> every stage's points (B,68,2), normalised crop coordinates."""
        raise NotImplementedError

    def to_pixels(self, points: torch.Tensor) -> torch.Tensor:
        """(..., 2) normalised crop coordinates -> crop pixels."""
        return (points + 1.0) * (0.5 * self.image_size) - 0.5

    def to_normalised(self, pixels: torch.Tensor) -> torch.Tensor:
        """(..., 2) crop pixels -> normalised crop coordinates (inverse of :meth:`to_pixels`)."""
        return (2.0 * pixels + 1.0) / self.image_size - 1.0

    @torch.no_grad()
    def set_mean_shape(self, landmarks_px: np.ndarray) -> None:
        """The mean shape from (N, 68, 2) crop-pixel landmarks (their mean)."""
        lm = np.asarray(landmarks_px, dtype=np.float64)
        if lm.ndim != 3 or lm.shape[1:] != (NUM_LANDMARKS, 2) or not np.isfinite(lm).all():
            raise ValueError(f"mean shape: expected finite (N, 68, 2) crop-pixel landmarks, got {lm.shape}")
        mean = torch.as_tensor(lm.mean(0), dtype=self.mean_shape.dtype, device=self.mean_shape.device)
        self.mean_shape.copy_(self.to_normalised(mean))

    def forward(self, image: torch.Tensor) -> dict[str, torch.Tensor]:
        """The training pass: image (B,3,S,S) -> dict(landmarks (B,68,2) crop px, the last stage's;
        stage_landmarks (T,B,68,2) crop px, every stage's, first to last)."""
        stages = torch.stack(self.regress(image)).float()
        px = self.to_pixels(stages)
        return {"landmarks": px[-1], "stage_landmarks": px}

    # ------------------------------------------------------------- inference
    @torch.no_grad()
    def infer(self, crops: torch.Tensor | NetOutput, *, mesh: bool = True, chunk: int | str | None = "auto"
              ) -> NetOutput:
        """Label-free landmarks of crops: the one inference call (as :meth:`CariFaceNet.infer`).

        Args:
            crops: (B, 3, S, S) float32 ImageNet-normalised crops, or an earlier output (returned with
                its "mesh" filled in).
            mesh: give the 68 points as ``vertices`` (B,68,3) with the ``pose`` that projects them back
                to ``landmarks`` (:mod:`cariface.geometry.camera`), so that consumers of a mesh network
                draw the points; False: landmarks and code only.
            chunk: faces per forward pass (:func:`cariface.model.chunks.faces_per_pass`).
        Returns:
            :class:`NetOutput` with ``landmarks`` (B,68,2) float32 crop pixels and ``code`` (B,136), the
            points in normalised crop coordinates; ``dr`` and ``head_landmarks`` None.
        """
        if isinstance(crops, NetOutput):
            return crops if crops.has_mesh else crops._replace(**self._points_as_mesh(crops.landmarks))
        return infer_in_chunks(self._one_pass, crops, mesh, chunk)

    def _one_pass(self, image: torch.Tensor, mesh: bool) -> NetOutput:
        B, W = image.shape[0], image.shape[-1]
        x = torch.cat([image, torch.flip(image, dims=[-1])]) if self.eval_flip else image
        lm = self.to_pixels(self.regress(x)[-1].float())
        if self.eval_flip:
            lm = 0.5 * (lm[:B] + self.mirror_landmarks(lm[B:], W))
        out = NetOutput(landmarks=lm, code=self.to_normalised(lm).reshape(B, -1))
        return out._replace(**self._points_as_mesh(lm)) if mesh else out

    def _points_as_mesh(self, lm: torch.Tensor) -> dict[str, torch.Tensor]:
        """The NetOutput mesh fields of (B,68,2) crop-pixel points: vertices (B,68,3) in crop sides from the
        crop centre (y up, z = 0) and the pose (scale S, no rotation, origin at the centre) that projects
        them back onto ``lm``; landmark_ids 0..67."""
        S, B = float(self.image_size), lm.shape[0]
        c = (S - 1.0) / 2.0
        verts = torch.stack([(lm[..., 0] - c) / S, (c - lm[..., 1]) / S, torch.zeros_like(lm[..., 0])], -1)
        pose = lm.new_tensor([S, 0.0, 0.0, 0.0, c, c]).expand(B, 6).contiguous()
        return {"vertices": verts, "pose": pose, "landmark_ids": self.landmark_ids.expand(B, NUM_LANDMARKS)}

    def mirror_landmarks(self, landmarks: torch.Tensor, width: int) -> torch.Tensor:
        """(B,68,2) landmarks of a mirrored crop of ``width`` px -> those of the crop (x -> width - 1 - x,
        left and right re-ordered)."""
        lm = landmarks[:, self.flip_index]
        return torch.stack([(width - 1) - lm[..., 0], lm[..., 1]], -1)
