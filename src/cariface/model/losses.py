"""The paper's losses: E_ver (vertices) and E_lan (projected landmarks).

Both are sums over points of squared distances, averaged over the batch
(``reduction="sum"``, the default, which keeps the paper's lambda balance),
or means over points and batch (``reduction="mean"``).
E = lambda_ver * E_ver + lambda_lan * E_lan.
"""

from __future__ import annotations

import torch

REDUCTIONS = ("sum", "mean")


def _reduce(sq: torch.Tensor, reduction: str) -> torch.Tensor:
    """sq: (B, N) squared distances -> (B,) per-sample loss."""
    if reduction == "sum":
        return sq.sum(1)
    if reduction == "mean":
        return sq.mean(1)
    raise ValueError(f"loss reduction must be one of {REDUCTIONS}, got {reduction!r}")


def vertex_loss(
    pred: torch.Tensor, target: torch.Tensor, has_vertices: torch.Tensor | None = None, reduction: str = "sum"
) -> torch.Tensor:
    """E_ver.

    Args:
        pred: (B, V, 3) predicted vertices, template units.
        target: (B, V, 3) ground-truth vertices, same frame.
        has_vertices: (B,) bool; samples without a mesh are skipped.
        reduction: "sum" (over vertices, then mean over samples) or "mean".
    Returns:
        scalar; 0 (still attached to the graph) when no sample has a mesh.
    """
    if pred.shape != target.shape or pred.dim() != 3 or pred.shape[-1] != 3:
        raise ValueError(f"vertex_loss expects pred and target (B,V,3), got {tuple(pred.shape)}, {tuple(target.shape)}")
    target = target.to(pred.dtype)
    if has_vertices is None:
        return _reduce((pred - target).square().sum(-1), reduction).mean()
    mask = has_vertices.to(device=pred.device, dtype=torch.bool).reshape(-1)
    if mask.numel() != pred.shape[0]:
        raise ValueError(f"has_vertices must be (B,) with B={pred.shape[0]}, got {tuple(has_vertices.shape)}")
    if not mask.any():
        return pred.sum() * 0.0
    # absent meshes may hold NaN placeholders: replace them before the square so
    # that no NaN reaches the gradient (NaN * 0 is NaN)
    target = torch.where(mask[:, None, None], target, pred.detach())
    per = _reduce((pred - target).square().sum(-1), reduction)
    return per[mask].mean()


def landmark_loss(pred: torch.Tensor, target: torch.Tensor, reduction: str = "sum") -> torch.Tensor:
    """E_lan.

    Args:
        pred: (B, 68, 2) projected landmark vertices, crop pixels.
        target: (B, 68, 2) labelled landmarks, crop pixels.
        reduction: "sum" (over landmarks, then mean over samples) or "mean".
    Returns:
        scalar, squared pixels.
    """
    if pred.shape != target.shape or pred.dim() != 3 or pred.shape[-1] != 2:
        raise ValueError(f"landmark_loss expects pred and target (B,N,2), got {tuple(pred.shape)}, {tuple(target.shape)}")
    return _reduce((pred - target.to(pred.dtype)).square().sum(-1), reduction).mean()
