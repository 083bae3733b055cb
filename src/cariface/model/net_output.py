"""What the network's one inference call gives (:meth:`cariface.model.network.CariFaceNet.infer`).

Apart from the network so that the inference pipeline and the mesh consistency step can
handle outputs without importing the network's modules.
"""

from __future__ import annotations

from typing import NamedTuple

import torch

class NetOutput(NamedTuple):
    """What :meth:`CariFaceNet.infer` gives for B crops (tensors on the network's device).

    Attributes:
        landmarks: (B, 68, 2) float32 label-free landmarks, crop pixels (x right, y down).
        code: (B, shape_dim + 6) the encoder's output (shape code, then the raw pose).
        vertices: (B, V, 3) float32 mesh, template units, centred; None when not asked for.
        pose: (B, 6) ``[s, r_x, r_y, r_z, t_x, t_y]`` (cariface.geometry.camera); None with ``vertices``.
        landmark_ids: (B, 68) int64 the vertex behind each projected landmark (contour by the
            label-free rule); None with ``vertices``.
        dr: (B, V, 9) the decoded DR; None with ``vertices`` or for a row without one (V-PCA, L-PCA).
        head_landmarks: (B, 68, 2) the 2D landmark head's own points, or None (no head; or the
            mesh was decoded later from ``code``).
    """

    landmarks: torch.Tensor
    code: torch.Tensor
    vertices: torch.Tensor | None = None
    pose: torch.Tensor | None = None
    landmark_ids: torch.Tensor | None = None
    dr: torch.Tensor | None = None
    head_landmarks: torch.Tensor | None = None

    @property
    def has_mesh(self) -> bool:
        return self.vertices is not None


def concat_outputs(parts: list[NetOutput]) -> NetOutput:
    """Outputs of consecutive batches -> one (fields None in every part stay None)."""
    return NetOutput(*(None if vals[0] is None else torch.cat(vals) for vals in zip(*parts)))
