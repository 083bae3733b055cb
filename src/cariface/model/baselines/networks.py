"""The Table 2 rows' networks: :class:`~cariface.model.network.CariFaceNet` with another shape representation.

Each keeps the encoder, pose head, projection and contour rule and replaces what the
shape code becomes (:meth:`~cariface.model.network.CariFaceNet.decode_code`):

``FixedDRPCANet`` (DR-PCA, the paper's definition)
    shape code (k = ``shape_dim``, 210) -> DR = mean + code @ basis, a *fixed*
    linear map built from the first k DR PCA components of the training meshes
    (components times the square root of their variance), then the mesh solve.
    Nothing between the code and the DR is learned.
``VertexPCANet`` (V-PCA)
    shape code (k) -> vertices = mean + code @ basis, a fixed PCA of the
    centred training meshes in vertex coordinates (template units); no DR, no
    solve; landmarks by projection with the same pose and silhouette update.
``LandmarkPCANet`` (L-PCA)
    shape code (k) -> 68 box-normalised 2D landmarks = mean + code @ basis, a
    PCA of the training landmarks each mapped into its own bounding box's unit
    square; a 2D similarity (scale, in-plane angle, translation) places them in
    the crop. No mesh: its "vertices" are those 68 points.

The bases are buffers (saved in checkpoints) that the rows' modules fill before
training (:mod:`cariface.model.baselines.modules`). All three start the shape code
small (the encoder head's shape rows times ``start_scale``) so the first predictions
sit near the mean shape, as the network's PCA-initialised decoder does. The V-PCA and
L-PCA rows read no 2D landmark head (their representation has no place for it).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

from cariface.eval.baselines import frontal_landmarks, normalize_to_box
from cariface.geometry.camera import initial_pose
from cariface.model.baselines.linear_basis import LinearBasis
from cariface.model.decoder import START_SCALE
from cariface.model.network import CariFaceNet
from cariface.model.pose import PoseHead

__all__ = ["FixedDRPCANet", "LandmarkPCANet", "VertexPCANet"]


class FixedDRPCANet(CariFaceNet):
    """DR-PCA: the decoder is a fixed linear map onto the first ``shape_dim`` DR PCA components.

    Same arguments as :class:`CariFaceNet` plus ``start_scale`` (factor on the encoder head's
    shape rows at initialisation). ``decoder_hidden`` is ignored.
    """

    def __init__(self, *args: Any, start_scale: float = START_SCALE, **kwargs: Any):
        super().__init__(*args, **kwargs)
        V = self.template.num_vertices
        ident = torch.zeros(V, 9)
        ident[:, [3, 6, 8]] = 1.0
        self.decoder = LinearBasis(self.shape_dim, (V, 9), ident)
        self.scale_shape_head(start_scale)


class VertexPCANet(CariFaceNet):
    """V-PCA: vertices are a fixed PCA of the centred training meshes (no DR, no solve).

    Same arguments as :class:`CariFaceNet` plus ``start_scale``. ``decoder_hidden`` is ignored.
    """

    def __init__(self, *args: Any, start_scale: float = START_SCALE, **kwargs: Any):
        super().__init__(*args, **kwargs)
        self.landmark_head = None
        V = self.template.num_vertices
        tv = torch.as_tensor(np.asarray(self.template.vertices), dtype=torch.float32)
        self.decoder = LinearBasis(self.shape_dim, (V, 3), tv - tv.mean(0))
        self.scale_shape_head(start_scale)

    def decode_code(self, code: torch.Tensor) -> dict[str, torch.Tensor]:
        """code (B, shape_dim + 6) -> dict(vertices (B,V,3) centred template units, pose (B,6)); no ``dr``."""
        k = self.shape_dim
        vertices = self.decoder(code[:, :k].float())
        return {"vertices": vertices - vertices.mean(1, keepdim=True), "pose": self.pose_head(code[:, k:].float())}


class LandmarkPCANet(CariFaceNet):
    """L-PCA: a PCA of box-normalised 2D training landmarks plus a 2D similarity.

    The 68 points are kept as 3D points with z = 0, ``(u - 0.5, 0.5 - v, 0)`` for the
    box-normalised ``(u, v)`` (y up, like the template), so the shared weak-perspective
    projection with the rotation restricted to the z axis *is* the 2D similarity:
    ``landmark = t + s * Rz(theta) (u - 0.5, v - 0.5)`` in crop pixels. The silhouette
    update is off (there is no contour to slide along); the "vertices" are those 68
    points (B, 68, 3), box units. Same arguments as :class:`CariFaceNet` plus ``start_scale``.
    """

    gives_mesh = False  # its "vertices" are the 68 landmarks: nothing to score or fit as a face mesh

    def __init__(self, *args: Any, start_scale: float = START_SCALE, **kwargs: Any):
        kwargs["silhouette_update"] = False
        super().__init__(*args, **kwargs)
        self.landmark_head = None
        lm3 = np.asarray(self.template.vertices)[np.asarray(self.template.landmarks)]
        unit = normalize_to_box(frontal_landmarks(lm3)[None])[0]  # template's frontal shape until fitted
        self.decoder = LinearBasis(self.shape_dim, (68, 2), torch.as_tensor(unit.reshape(-1)))
        box = np.c_[unit[:, 0] - 0.5, 0.5 - unit[:, 1], np.zeros(68)]
        self.pose_head = PoseHead(self.image_size, *initial_pose(box, self.image_size, self.box_fill))
        self.register_buffer("landmark_ids", torch.arange(68), persistent=False)
        self.register_buffer("rotation_mask", torch.tensor([1.0, 0.0, 0.0, 1.0, 1.0, 1.0]), persistent=False)
        self.scale_shape_head(start_scale)

    def decode_code(self, code: torch.Tensor) -> dict[str, torch.Tensor]:
        """code -> dict(vertices (B,68,3) box units, z = 0; pose (B,6) with rotation about z only); no ``dr``."""
        k = self.shape_dim
        unit = self.decoder(code[:, :k].float())  # (B, 68, 2) box-normalised, image orientation
        pts = torch.stack([unit[..., 0] - 0.5, 0.5 - unit[..., 1], torch.zeros_like(unit[..., 0])], -1)
        return {"vertices": pts, "pose": self.pose_head(code[:, k:].float()) * self.rotation_mask}
