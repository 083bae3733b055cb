"""The DAN row of Table 2: the Deep Alignment Network of Kowalski et al. 2017, in stages.

After "Deep Alignment Network: a convolutional neural network for robust face alignment"
(Kowalski, Naruniec, Trzcinski, CVPR Workshops 2017). The crop is resized to ``input_size``
(112 px, the paper's); every stage is the same VGG-like CNN (four blocks of two 3x3
convolutions with batch norm and ReLU, each block halving the map; dropout; FC 256; FC 136)
with ``width`` channels in the first block (64, the paper's), doubling per block::

    stage 1:  resized crop                              -> S1 = mean shape + correction
    stage t:  T = similarity taking S(t-1) onto the mean shape (least squares, fit_similarity)
              [ crop warped by T  |  heat map of T(S(t-1))  |  stage t-1's feature image ]
                                                        -> S(t) = T^-1(T(S(t-1)) + correction)

The warp is differentiable (``affine_grid`` / ``grid_sample`` in normalised crop coordinates,
:mod:`cariface.model.baselines.point_regressor`, so the same similarity moves points and pixels).
The heat map is DAN's ``1 / (1 + distance to the nearest point)`` in input pixels, zero farther
than ``heat_radius`` px; the feature image is a dense layer of the previous stage's FC 256
features reshaped to half the input side and upscaled x2.

Simplified (docs/training.md, Table 2): colour crops (3 channels) where the paper uses grey;
all stages trained together, each on its own landmark loss, with the estimate that drives a
stage's warp and heat map detached (the paper trains stage by stage, each until it converges,
which a fixed 2,000-step budget cannot split); two stages by default, as the paper's results.
"""

from __future__ import annotations

from typing import Any

import torch
import torch.nn.functional as F
from torch import nn

from cariface.geometry.landmarks import NUM_LANDMARKS
from cariface.model.baselines.point_regressor import PointRegressorNet

__all__ = ["DANNet", "apply_similarity", "fit_similarity", "landmark_heat_map", "warp_by_similarity"]

_FC = 256  # the stages' hidden FC width (the paper's)


# --------------------------------------------------------------- the similarity
def fit_similarity(src: torch.Tensor, dst: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """The 2D similarity (scale, rotation, translation; no reflection) that best maps ``src`` onto ``dst``.

    Least squares, closed form: with centred points p, q, ``A = [[a, -c], [c, a]]``,
    ``a = sum(p . q) / sum|p|^2``, ``c = sum(p x q) / sum|p|^2``, ``b = mean(q) - A mean(p)``.

    Args:
        src: (B, N, 2) points.
        dst: (B, N, 2) or (N, 2) points, same units.
    Returns:
        (A (B, 2, 2), b (B, 2)) with ``dst ~ src @ A^T + b``.
    """
    dst = dst.expand_as(src)
    ms, md = src.mean(1, keepdim=True), dst.mean(1, keepdim=True)
    p, q = src - ms, dst - md
    norm = p.square().sum((1, 2)).clamp_min(1e-12)
    a = (p * q).sum((1, 2)) / norm
    c = (p[..., 0] * q[..., 1] - p[..., 1] * q[..., 0]).sum(1) / norm
    A = torch.stack([torch.stack([a, -c], -1), torch.stack([c, a], -1)], -2)
    b = md[:, 0] - (A @ ms[:, 0, :, None])[..., 0]
    return A, b


def apply_similarity(points: torch.Tensor, A: torch.Tensor, b: torch.Tensor, inverse: bool = False) -> torch.Tensor:
    """(B, N, 2) points mapped by ``x -> A x + b`` (or, with ``inverse``, by ``x -> A^-1 (x - b)``)."""
    if inverse:
        return (points - b[:, None]) @ torch.linalg.inv(A).transpose(1, 2)
    return points @ A.transpose(1, 2) + b[:, None]


def warp_by_similarity(image: torch.Tensor, A: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """The image seen through the similarity: output(z) = image(A^-1 (z - b)), z in normalised crop
    coordinates, so that a point at x in ``image`` lands at A x + b in the output.

    Args:
        image: (B, C, H, W); A (B, 2, 2), b (B, 2) as :func:`fit_similarity` returns.
    Returns:
        (B, C, H, W), bilinear, zero (the normalised mean colour) outside the image.
    """
    inv = torch.linalg.inv(A)
    theta = torch.cat([inv, -(inv @ b[..., None])], -1)  # output -> input coordinates, as affine_grid wants
    grid = F.affine_grid(theta.to(image.dtype), list(image.shape), align_corners=False)
    return F.grid_sample(image, grid, mode="bilinear", padding_mode="zeros", align_corners=False)


def landmark_heat_map(points: torch.Tensor, size: int, radius: float) -> torch.Tensor:
    """DAN's landmark heat map of (B, N, 2) normalised crop coordinates on a ``size`` px square.

    Returns:
        (B, 1, size, size): ``1 / (1 + d)``, d the distance in pixels from each pixel centre to the
        nearest point, and 0 where d > ``radius``.
    """
    px = (points + 1.0) * (0.5 * size) - 0.5
    ax = torch.arange(size, dtype=px.dtype, device=px.device)
    grid = torch.stack(torch.meshgrid(ax, ax, indexing="xy"), -1).reshape(1, -1, 2)  # (1, size^2, (x, y))
    d = torch.cdist(grid.expand(px.shape[0], -1, -1), px).amin(-1)
    heat = torch.where(d <= radius, 1.0 / (1.0 + d), torch.zeros_like(d))
    return heat.reshape(-1, 1, size, size)


# --------------------------------------------------------------------- a stage
class DANStage(nn.Module):
    """One stage: a VGG-like CNN on ``in_channels`` maps of ``size`` px -> (correction (B,68,2), FC features).

    Args:
        in_channels: 3 (stage 1) or 5 (warped crop, heat map, feature image).
        size: input side, a multiple of 16.
        width: channels of the first block (x2 per block).
        dropout: before the first FC layer.
        feature_image: also give the feature image (B,1,size,size) for the next stage.
    """

    def __init__(self, in_channels: int, size: int, width: int, dropout: float, feature_image: bool):
        super().__init__()
        layers: list[nn.Module] = []
        c_in = in_channels
        for k in range(4):
            c_out = width * 2 ** k
            for _ in range(2):
                layers += [nn.Conv2d(c_in, c_out, 3, padding=1, bias=False), nn.BatchNorm2d(c_out),
                           nn.ReLU(inplace=True)]
                c_in = c_out
            layers.append(nn.MaxPool2d(2))
        self.features = nn.Sequential(*layers)
        # no batch norm on the FC layer (the paper has one): a training batch of one face must still run
        self.fc = nn.Sequential(nn.Flatten(), nn.Dropout(dropout), nn.Linear(c_in * (size // 16) ** 2, _FC),
                                nn.ReLU(inplace=True))
        self.out = nn.Linear(_FC, 2 * NUM_LANDMARKS)
        with torch.no_grad():  # the first correction is small: the stage starts from its input estimate
            self.out.weight.mul_(0.01)
            self.out.bias.zero_()
        self.half = size // 2
        self.to_image = nn.Sequential(nn.Linear(_FC, self.half ** 2), nn.ReLU(inplace=True)) if feature_image else None

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor | None]:
        h = self.fc(self.features(x))
        delta = self.out(h).reshape(-1, NUM_LANDMARKS, 2)
        if self.to_image is None:
            return delta, None
        img = self.to_image(h).reshape(-1, 1, self.half, self.half)
        return delta, F.interpolate(img, scale_factor=2, mode="bilinear", align_corners=False)


class DANNet(PointRegressorNet):
    """The Deep Alignment Network (module docstring). Same arguments as :class:`PointRegressorNet`;
    ``model.encoder`` settings: ``stages`` (2), ``input_size`` (112 px, a multiple of 16), ``width`` (64),
    ``dropout`` (0.5), ``heat_radius`` (8 px of the input: DAN's 16 px patch)."""

    row = "dan"
    settings = {"stages": 2, "input_size": 112, "width": 64, "dropout": 0.5, "heat_radius": 8.0}

    def __init__(self, *args: Any, **kwargs: Any):
        super().__init__(*args, **kwargs)
        a = self.arch
        if a["stages"] < 1 or a["width"] < 1 or a["input_size"] < 16 or a["input_size"] % 16:
            raise ValueError(f"model.encoder for the dan row: stages and width must be >= 1 and input_size a "
                             f"multiple of 16 (four poolings), got {a}")
        if not 0 <= a["dropout"] < 1 or not a["heat_radius"] > 0:
            raise ValueError(f"model.encoder for the dan row: dropout must be in [0, 1) and heat_radius > 0, got {a}")
        n, size = a["stages"], a["input_size"]
        self.stages = nn.ModuleList(
            DANStage(3 if t == 0 else 5, size, a["width"], a["dropout"], feature_image=t < n - 1) for t in range(n))

    def regress(self, image: torch.Tensor) -> list[torch.Tensor]:
        """image (B,3,S,S) -> every stage's points (B,68,2), normalised crop coordinates."""
        size = self.arch["input_size"]
        x = image if image.shape[-1] == size else F.interpolate(image, size=(size, size), mode="bilinear",
                                                                 align_corners=False, antialias=True)
        delta, feature = self.stages[0](x)
        shape = self.mean_shape + delta
        shapes = [shape]
        for stage in self.stages[1:]:
            # the estimate only places this stage's input: each stage learns its own correction
            A, b = fit_similarity(shape.detach(), self.mean_shape)
            aligned = apply_similarity(shape.detach(), A, b)
            heat = landmark_heat_map(aligned, size, self.arch["heat_radius"])
            delta, feature = stage(torch.cat([warp_by_similarity(x, A, b), heat.to(x.dtype), feature], 1))
            shape = apply_similarity(aligned + delta, A, b, inverse=True)
            shapes.append(shape)
        return shapes
