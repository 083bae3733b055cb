"""A fixed linear shape map and the PCA that fills it (the DR-PCA, V-PCA and L-PCA rows of Table 2)."""

from __future__ import annotations

import numpy as np
import torch
from torch import nn


def pca_basis(data: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """PCA of flat samples by SVD of the centred data.

    Args:
        data: (N, D) float samples.
        k: components wanted (at most ``N - 1`` come back).
    Returns:
        mean (D,), components (k', D) orthonormal, explained variance (k',) with ``/(N - 1)``.
    """
    x = np.asarray(data, dtype=np.float64)
    if x.ndim != 2 or x.shape[0] < 2 or not np.isfinite(x).all():
        raise ValueError(f"PCA data must be a finite (N >= 2, D) array, got shape {x.shape}")
    mean = x.mean(0)
    _, s, vt = np.linalg.svd(x - mean, full_matrices=False)
    keep = min(int(k), int((s > s[0] * 1e-9).sum()) if s[0] > 0 else 0, x.shape[0] - 1)
    return mean, vt[:keep], s[:keep] ** 2 / (x.shape[0] - 1)


class LinearBasis(nn.Module):
    """A fixed affine map ``code (B, k) -> mean + code @ basis.T`` reshaped to ``(B, *shape)``.

    ``basis`` columns beyond the PCA's rank stay zero (those code entries do nothing).
    Buffers, not parameters: the map is never trained.
    """

    def __init__(self, in_dim: int, out_shape: tuple[int, ...], mean: torch.Tensor | None = None):
        super().__init__()
        self.out_shape = tuple(int(s) for s in out_shape)
        n = int(np.prod(self.out_shape))
        self.register_buffer("mean", torch.zeros(n) if mean is None else mean.reshape(n).float().clone())
        self.register_buffer("basis", torch.zeros(n, int(in_dim)))
        self.initialised = False

    @property
    def basis_size(self) -> int:
        return int(self.basis.shape[1])

    @torch.no_grad()
    def init_from_pca(self, mean, components, explained_variance) -> None:
        """mean (D,), components (k, D), explained_variance (k,): basis = components * sqrt(variance)."""
        mean = torch.as_tensor(np.asarray(mean), dtype=torch.float64).reshape(-1)
        comp = torch.as_tensor(np.asarray(components), dtype=torch.float64)
        var = torch.as_tensor(np.asarray(explained_variance), dtype=torch.float64).reshape(-1)
        if mean.numel() != self.mean.numel() or comp.dim() != 2 or comp.shape[1] != mean.numel():
            raise ValueError(f"PCA must be mean ({self.mean.numel()},) and components (k, {self.mean.numel()}), "
                             f"got {tuple(mean.shape)} and {tuple(comp.shape)}")
        k = min(comp.shape[0], self.basis_size)
        self.basis.zero_()
        self.basis[:, :k] = (comp[:k] * var[:k].clamp_min(0).sqrt()[:, None]).T.float()
        self.mean.copy_(mean.float())
        self.initialised = True

    def forward(self, code: torch.Tensor) -> torch.Tensor:
        if code.dim() != 2 or code.shape[1] != self.basis_size:
            raise ValueError(f"expected codes (B, {self.basis_size}), got {tuple(code.shape)}")
        return (self.mean + code @ self.basis.T).reshape(code.shape[0], *self.out_shape)
