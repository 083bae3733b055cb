"""CariFaceNet: the paper's network as a plain ``torch.nn.Module``, and its one inference call.

    crops (B,3,S,S) --Encoder--> code (B, shape_dim + 6)
        shape part --ShapeDecoder--> DR (B,V,9) --DeformationModel.decode--> vertices (B,V,3)
        pose part  --PoseHead-->     pose (B,6)
        [feature pyramid --LandmarkHead (optional)--> head landmarks (B,68,2) crop px]
    landmark vertices (contour chosen without labels) --camera.project--> landmarks (B,68,2) crop px

:meth:`CariFaceNet.infer` is the one label-free call: validation, test, ``cariface.evaluate``,
the real-transfer scores and the Predictor all go through it, so no scored prediction sees
its ground truth. Training (:class:`cariface.model.module.CariFaceModule`, which wraps this
network as ``net``) calls :meth:`forward` and :meth:`label_landmarks` (the paper's silhouette
update, which reads the labels).

The Table 2 rows (:mod:`cariface.model.baselines`) subclass this network and replace the
shape representation (:meth:`decode_code`); everything else is shared.
"""

from __future__ import annotations

import numpy as np
import torch
from torch import nn

from cariface.geometry.camera import initial_pose, project
from cariface.geometry.deformation import DeformationModel
from cariface.geometry.landmarks import CONTOUR, IBUG68_FLIP, NUM_CONTOUR, NUM_LANDMARKS
from cariface.geometry.template import Template
from cariface.model.chunks import faces_per_pass, infer_in_chunks
from cariface.model.decoder import START_SCALE, ShapeDecoder
from cariface.model.encoder import Encoder
from cariface.model.hparams import check_eval_contour, check_head, plain
from cariface.model.landmark_head import LandmarkHead
from cariface.model.net_output import NetOutput
from cariface.model.pose import PoseHead
from cariface.model.silhouette import VisibilityRule, gather_landmarks, update_landmark_ids


class CariFaceNet(nn.Module):
    """Encoder + decoder + mesh solve + pose + projection (module docstring); no training code.

    Args:
        template: the Template (68 landmark ids required; contour candidates and mirror optional).
        image_size: crop side S in pixels.
        encoder: ``{arch, weights}`` for :class:`~cariface.model.encoder.Encoder` (other keys ignored).
        shape_dim: shape code size (210).
        decoder_hidden: decoder hidden sizes (300, 500); the last is the PCA size.
        silhouette_update: re-choose the contour landmark vertices (training: by the labels; inference:
            by ``eval_contour``).
        eval_contour: the label-free contour rule, "visibility" (the silhouette rule the synthetic labels
            follow, when ``silhouette_update``) or "fixed" (the template's ids).
        solver_backend: the DeformationModel's solve backend.
        box_fill: fraction of the crop the landmark box covers at pose zero.
        landmark_head: ``{enabled, points, width, weight}`` (:func:`cariface.model.hparams.check_head`):
            the optional 2D head, whose points replace the projected ones ``points`` names
            ("inner": 17-67, the contour from the mesh; "all": all 68).
        eval_flip: test-time flip: label-free landmarks are the mean of the crop's and its mirror image's.

    ``eval_flip`` and ``head_points`` are plain attributes: inference settings a caller may change
    on a loaded network (the real-transfer sweep does).
    """

    def __init__(self, template: Template, image_size: int = 224, encoder: dict | None = None, shape_dim: int = 210,
                 decoder_hidden=(300, 500), silhouette_update: bool = True, eval_contour: str = "visibility",
                 solver_backend: str = "auto", box_fill: float = 1 / 1.2, landmark_head: dict | None = None,
                 eval_flip: bool = False):
        super().__init__()
        if not isinstance(template, Template):
            raise ValueError(f"CariFaceNet needs a Template (cariface.assets.load_template resolves a spec), "
                             f"got {type(template).__name__}")
        if template.landmarks is None:
            raise ValueError(f"template {template.name!r} has no landmark ids; the model needs 68 landmark vertices")
        encoder = plain(encoder) or {"arch": "resnet34", "weights": None}
        head = check_head(landmark_head)
        self.template = template
        self.image_size, self.shape_dim, self.box_fill = int(image_size), int(shape_dim), float(box_fill)
        self.silhouette_update, self.eval_contour = bool(silhouette_update), check_eval_contour(eval_contour)
        self.eval_flip = bool(eval_flip)
        self.head_points = head["points"]
        # the parts are built in this order so that a seed gives the weights it always gave
        self.deformation = DeformationModel(template, backend=solver_backend)
        self.encoder = Encoder(encoder.get("arch", "resnet34"), self.shape_dim + 6, encoder.get("weights"))
        self.decoder = ShapeDecoder(template.num_vertices, self.shape_dim, [int(h) for h in plain(decoder_hidden)])
        lm3d = np.asarray(template.vertices)[np.asarray(template.landmarks)]
        self.pose_head = PoseHead(self.image_size, *initial_pose(lm3d, self.image_size, self.box_fill))
        with torch.no_grad():  # pose part of the head at zero: training starts frontal and centred
            self.encoder.head.weight[self.shape_dim:].zero_()
            self.encoder.head.bias[self.shape_dim:].zero_()
        self.landmark_head = None
        if head["enabled"]:
            self.landmark_head = LandmarkHead(*self.encoder.pyramid_channels, NUM_LANDMARKS, head["width"])
        self.register_buffer("flip_index", torch.as_tensor(IBUG68_FLIP, dtype=torch.long), persistent=False)
        ids = np.asarray(template.landmarks)
        self.register_buffer("landmark_ids", torch.as_tensor(ids, dtype=torch.long), persistent=False)
        cand = template.contour_candidates
        if cand is None:
            cand = ids[CONTOUR, None]  # no candidates: the update keeps the fixed ids
        cand = torch.as_tensor(np.asarray(cand), dtype=torch.long)
        self.register_buffer("contour_candidates", cand, persistent=False)
        self.register_buffer("faces", torch.as_tensor(np.asarray(template.faces), dtype=torch.long), persistent=False)

    @torch.no_grad()
    def scale_shape_head(self, factor: float = START_SCALE) -> None:
        """Multiply the encoder head's ``shape_dim`` shape rows by ``factor`` and zero their bias, so
        the first codes are small and the first shapes sit at the decoder's mean (a start for
        decoders that pass the code straight to PCA coefficients: the fixed-basis rows, and
        ``model.pca.start=linear``)."""
        k = self.shape_dim
        self.encoder.head.weight[:k].mul_(float(factor))
        self.encoder.head.bias[:k].zero_()

    # ------------------------------------------------------------ the stages
    def encode(self, image: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor | None]:
        """image (B,3,S,S) normalised -> (code (B, shape_dim + 6), head landmarks (B,68,2) crop px or None)."""
        if self.landmark_head is None:
            return self.encoder(image), None
        code, f8, f16 = self.encoder.pyramid(image)
        return code, self.landmark_head(f8, f16, self.image_size)

    def decode_code(self, code: torch.Tensor) -> dict[str, torch.Tensor]:
        """code (B, shape_dim + 6) -> dict(dr (B,V,9), vertices (B,V,3) template units, pose (B,6)).

        The shape representation: the Table 2 rows override this (and may leave out ``dr``).
        """
        dr = self.decoder(code[:, : self.shape_dim])
        # the sparse solve runs in full float32 whatever the trainer's precision
        with torch.autocast(device_type=code.device.type, enabled=False):
            vertices = self.deformation.decode(dr.float())
            pose = self.pose_head(code[:, self.shape_dim:].float())
        return {"dr": dr, "vertices": vertices, "pose": pose}

    def forward(self, image: torch.Tensor) -> dict[str, torch.Tensor]:
        """The training pass: image (B,3,S,S) normalised -> dict(dr (B,V,9), vertices (B,V,3) template units,
        pose (B,6) [, head_landmarks (B,68,2) crop px with the landmark head])."""
        code, head = self.encode(image)
        out = self.decode_code(code)
        if head is not None:
            out["head_landmarks"] = head
        return out

    def label_landmarks(self, vertices: torch.Tensor, pose: torch.Tensor, target: torch.Tensor,
                        rule: str = "label") -> torch.Tensor:
        """Training only: landmarks (B,68,2) crop px of vertices (B,V,3) and pose (B,6) with the contour
        vertices chosen by the labels ``target`` (B,68,2) (``rule`` "label": the paper's update, when
        ``silhouette_update``) or by the label-free rule inference uses (``rule`` "eval": the
        vertices the test scores, :meth:`_label_free_ids`)."""
        if rule == "eval":
            ids = self._label_free_ids(vertices.detach(), pose.detach())
        elif rule != "label":
            raise ValueError(f"contour rule must be 'label' or 'eval', got {rule!r}")
        elif not self.silhouette_update:
            ids = self.landmark_ids.expand(vertices.shape[0], NUM_LANDMARKS)
        else:
            ids = update_landmark_ids(vertices, pose, self.landmark_ids, self.contour_candidates, target, "label",
                                      self.faces)
        return project(gather_landmarks(vertices, ids), pose)

    # ------------------------------------------------------------- inference
    @torch.no_grad()
    def infer(self, crops: torch.Tensor | NetOutput, *, mesh: bool = True, chunk: int | str | None = "auto"
              ) -> NetOutput:
        """Label-free landmarks (and the mesh) of crops: the one inference call.

        Args:
            crops: (B, 3, S, S) float32 ImageNet-normalised crops; or the :class:`NetOutput` of an
                earlier ``mesh=False`` call, whose ``code`` is then decoded into the mesh (its
                landmarks are kept: the same numbers as a full call, to float round-off).
            mesh: decode the mesh, pose and ids. With False nothing is decoded or solved when the
                landmarks do not need the mesh (:attr:`landmarks_need_no_mesh`; the result then has
                ``vertices`` None); otherwise it changes nothing.
            chunk: faces per forward pass (:func:`faces_per_pass`; "auto": a few on the CPU). Every
                face's numbers are its own, to float round-off, whatever the chunk.
        Returns:
            :class:`NetOutput`. The contour vertices follow ``eval_contour``, never a label; with the
            landmark head its points replace the projected ones ``head_points`` names; with
            ``eval_flip`` the landmarks are the mean of the crop's and its mirror's (flipped back and
            re-ordered), while the mesh and pose stay the crop's.
        """
        if isinstance(crops, NetOutput):
            return self._mesh_later(crops, chunk)
        return infer_in_chunks(self._one_pass, crops, mesh, chunk)

    def _one_pass(self, image: torch.Tensor, mesh: bool) -> NetOutput:
        """:meth:`infer` of crops in one forward pass (the crop and its mirror in one batch with the flip)."""
        B, W = image.shape[0], image.shape[-1]
        x = torch.cat([image, torch.flip(image, dims=[-1])]) if self.eval_flip else image
        code, head = self.encode(x)
        if self.landmarks_need_no_mesh:
            # the landmarks are the head's: only the crops' codes are decoded, none with mesh=False
            lm = head[:B].to(torch.float32)  # the projected points' dtype: the solve runs in float32
            if self.eval_flip:
                lm = 0.5 * (lm + self.mirror_landmarks(head[B:].to(lm.dtype), W))
            if not mesh:
                return NetOutput(landmarks=lm, code=code[:B])
            return NetOutput(lm, code[:B], head_landmarks=head[:B], **self._mesh_of(code[:B]))
        out = self.decode_code(code)
        ids = self._label_free_ids(out["vertices"], out["pose"])
        if head is not None and self.head_gives_every_point:
            lm = head.to(out["vertices"].dtype)
        else:
            lm = self.with_head(project(gather_landmarks(out["vertices"], ids), out["pose"]), head)
        if self.eval_flip:
            lm = 0.5 * (lm[:B] + self.mirror_landmarks(lm[B:], W))
        return NetOutput(lm[:B], code[:B], out["vertices"][:B], out["pose"][:B], ids[:B],
                         None if out.get("dr") is None else out["dr"][:B], None if head is None else head[:B])

    def _mesh_later(self, earlier: NetOutput, chunk) -> NetOutput:
        """:meth:`infer` of an earlier ``mesh=False`` output: its code decoded, its landmarks kept."""
        if earlier.has_mesh:
            return earlier
        n = faces_per_pass(chunk, earlier.code.device)
        codes = (earlier.code,) if n is None or earlier.code.shape[0] <= n else earlier.code.split(n)
        parts = [self._mesh_of(c) for c in codes]
        return earlier._replace(**{k: torch.cat([p[k] for p in parts]) for k in parts[0]})

    def _mesh_of(self, code: torch.Tensor) -> dict[str, torch.Tensor]:
        """The NetOutput mesh fields (vertices, pose, landmark_ids, dr) of codes (B, shape_dim + 6)."""
        out = self.decode_code(code)
        return {"vertices": out["vertices"], "pose": out["pose"],
                "landmark_ids": self._label_free_ids(out["vertices"], out["pose"]), "dr": out.get("dr")}

    def _label_free_ids(self, vertices: torch.Tensor, pose: torch.Tensor) -> torch.Tensor:
        """(B,68) landmark vertex ids without labels: the visibility rule on the sub-mesh it reads
        (:class:`~cariface.model.silhouette.VisibilityRule`, the full-mesh update's ids without the
        normals of every vertex), or the template's ids."""
        if not self.visibility_contour:
            return self.landmark_ids.expand(vertices.shape[0], NUM_LANDMARKS)
        rule = self.__dict__.get("_visibility_rule")
        if rule is None:  # built once from the constant id buffers (a plain attribute: not in the state dict)
            rule = VisibilityRule(self.landmark_ids, self.contour_candidates, self.faces)
            self.__dict__["_visibility_rule"] = rule
        return rule(vertices, pose)

    # ---------------------------------------------------------------- helpers
    @property
    def visibility_contour(self) -> bool:
        """Whether the label-free landmarks re-choose the contour vertices (``eval_contour`` "visibility")."""
        return self.silhouette_update and self.eval_contour == "visibility"

    @property
    def head_gives_every_point(self) -> bool:
        """Whether the landmark head's points replace all 68 projected ones (``head_points`` "all")."""
        return self.landmark_head is not None and self.head_points == "all"

    @property
    def landmarks_need_no_mesh(self) -> bool:
        """Whether the label-free landmarks come from the landmark head alone, mirror included."""
        return self.head_gives_every_point

    def with_head(self, landmarks: torch.Tensor, head_landmarks: torch.Tensor | None) -> torch.Tensor:
        """(B,68,2) projected landmarks with the head's points put in (unchanged without a head)."""
        if head_landmarks is None or self.landmark_head is None:
            return landmarks
        if self.head_gives_every_point:
            return head_landmarks.to(landmarks.dtype)
        # inner points from the head, contour (0-16) from the mesh's silhouette rule
        return torch.cat([landmarks[:, :NUM_CONTOUR], head_landmarks[:, NUM_CONTOUR:].to(landmarks.dtype)], 1)

    def mirror_landmarks(self, landmarks: torch.Tensor, width: int) -> torch.Tensor:
        """(B,68,2) landmarks of a mirrored crop of ``width`` px -> those of the crop (x -> width - 1 - x,
        left and right re-ordered)."""
        lm = landmarks[:, self.flip_index]
        return torch.stack([(width - 1) - lm[..., 0], lm[..., 1]], -1)
