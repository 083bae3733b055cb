"""Silhouette update of the 17 contour landmarks (iBUG 0..16).

Under a turned head the visible jaw line is not a fixed set of vertices. Each
contour landmark j therefore has K candidate vertices (``template.contour_candidates``
row j, back of the face -> front); at every step the landmark vertex of j is
re-chosen among them. Two criteria:

* ``label`` (training, validation, test - the paper's update): the candidate
  whose projection is closest to the labelled 2D landmark j.
* ``outline`` (inference, no labels): the candidate that lies furthest out
  from the projected face centre along its row's direction, i.e. on the
  silhouette as seen by the camera.

The choice is an index; no gradient flows through it.
"""

from __future__ import annotations

import torch

from cariface.geometry.camera import project


def _candidate_pixels(vertices: torch.Tensor, pose: torch.Tensor, candidates: torch.Tensor) -> torch.Tensor:
    B = vertices.shape[0]
    J, K = candidates.shape
    pts = vertices[:, candidates.reshape(-1)]  # (B, J*K, 3)
    return project(pts, pose).reshape(B, J, K, 2)


@torch.no_grad()
def update_landmark_ids(
    vertices: torch.Tensor,
    pose: torch.Tensor,
    landmark_ids: torch.Tensor,
    candidates: torch.Tensor,
    target: torch.Tensor | None = None,
    mode: str = "label",
) -> torch.Tensor:
    """Per-sample landmark vertex ids with the contour ids re-chosen.

    Args:
        vertices: (B, V, 3) predicted vertices, template units.
        pose: (B, 6) predicted pose.
        landmark_ids: (68,) int64 fixed landmark vertex ids.
        candidates: (17, K) int64 candidate vertex ids per contour landmark.
        target: (B, 68, 2) labelled landmarks in crop pixels (needed for ``label``).
        mode: "label" or "outline" (see module docstring).
    Returns:
        (B, 68) int64 vertex ids; rows 17..67 equal ``landmark_ids``.
    """
    if candidates.dim() != 2 or candidates.shape[0] != 17:
        raise ValueError(f"contour candidates must be (17, K), got {tuple(candidates.shape)}")
    if landmark_ids.shape != (68,):
        raise ValueError(f"landmark_ids must be (68,), got {tuple(landmark_ids.shape)}")
    B = vertices.shape[0]
    pix = _candidate_pixels(vertices, pose, candidates)  # (B,17,K,2)
    if mode == "label":
        if target is None or target.shape != (B, 68, 2):
            raise ValueError(f"label mode needs target (B,68,2) landmarks, got {None if target is None else tuple(target.shape)}")
        d = (pix - target[:, :17, None, :].to(pix.dtype)).square().sum(-1)  # (B,17,K)
        best = d.argmin(-1)
    elif mode == "outline":
        centre = project(vertices.mean(1, keepdim=True), pose)  # (B,1,2)
        rel = pix - centre[:, :, None, :]
        direction = rel.mean(2, keepdim=True)
        direction = direction / direction.norm(dim=-1, keepdim=True).clamp_min(1e-6)
        best = (rel * direction).sum(-1).argmax(-1)
    else:
        raise ValueError(f"silhouette mode must be 'label' or 'outline', got {mode!r}")
    ids = landmark_ids.to(vertices.device).expand(B, 68).clone()
    ids[:, :17] = torch.gather(candidates.to(vertices.device).expand(B, -1, -1), 2, best[..., None])[..., 0]
    return ids


def gather_landmarks(vertices: torch.Tensor, ids: torch.Tensor) -> torch.Tensor:
    """Landmark vertices: vertices (B, V, 3), ids (68,) or (B, 68) -> (B, 68, 3) (differentiable)."""
    if ids.dim() == 1:
        return vertices[:, ids]
    return torch.gather(vertices, 1, ids[..., None].expand(-1, -1, 3))
