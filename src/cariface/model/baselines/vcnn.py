"""The VCNN row of Table 2: the vanilla CNN of Wu et al. 2017, regressing the 136 coordinates directly.

After "Facial landmark detection with tweaked convolutional neural networks" (Wu, Hassner, Kim,
Medioni, Natarajan, TPAMI 2017), Sec. 2.1: the crop resized to ``input_size`` (40 px, the paper's),
four valid convolutions with absolute-value-rectified tanh units, max pooling after the first three::

    conv 5x5, 16 -> pool -> conv 3x3, 48 -> pool -> conv 3x3, 64 -> pool -> conv 2x2, 64
    -> FC 100 -> FC 136

The last layer's 136 outputs are offsets in normalised crop coordinates
(:mod:`cariface.model.baselines.point_regressor`) added to the mean shape (a bias that starts at
the training mean; the layer's weights start small so the first predictions sit near it).
Differences from the paper: the crop is the colour crop of every other row (three channels, the
same ImageNet normalisation), and the loss is that of :class:`~.regressor_modules.VCNNModule`.
"""

from __future__ import annotations

from typing import Any

import torch
import torch.nn.functional as F
from torch import nn

from cariface.geometry.landmarks import NUM_LANDMARKS
from cariface.model.baselines.point_regressor import PointRegressorNet

__all__ = ["VCNNNet"]

# (out channels, kernel, pooled) of the four convolutions, and the hidden FC width (the paper's)
_CONVS = ((16, 5, True), (48, 3, True), (64, 3, True), (64, 2, False))
_HIDDEN = 100


class AbsTanh(nn.Module):
    """|tanh(x)|: the vanilla network's absolute-value-rectified tanh unit."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return torch.tanh(x).abs()


def _feature_side(size: int) -> int:
    """Side of the last convolution's map for an input of ``size`` px (valid convolutions, floor pooling)."""
    for _, k, pooled in _CONVS:
        size = size - k + 1
        if pooled:
            size //= 2
    return size


class VCNNNet(PointRegressorNet):
    """The vanilla CNN (module docstring). Same arguments as :class:`PointRegressorNet`;
    ``model.encoder.input_size`` (px, default 40, at least 32) is the side the crop is resized to."""

    row = "vcnn"
    settings = {"input_size": 40}

    def __init__(self, *args: Any, **kwargs: Any):
        super().__init__(*args, **kwargs)
        size = self.arch["input_size"]
        side = _feature_side(size)
        if side < 1:
            raise ValueError(f"model.encoder.input_size={size}: the vcnn row's four valid convolutions "
                             "and three poolings need at least 32 px")
        layers: list[nn.Module] = []
        c_in = 3
        for c_out, k, pooled in _CONVS:
            layers += [nn.Conv2d(c_in, c_out, k), AbsTanh()]
            if pooled:
                layers.append(nn.MaxPool2d(2))
            c_in = c_out
        self.features = nn.Sequential(*layers)
        self.fc = nn.Sequential(nn.Flatten(), nn.Linear(c_in * side * side, _HIDDEN), AbsTanh())
        self.out = nn.Linear(_HIDDEN, 2 * NUM_LANDMARKS)
        with torch.no_grad():  # start at the mean shape
            self.out.weight.mul_(0.01)
            self.out.bias.zero_()

    def regress(self, image: torch.Tensor) -> list[torch.Tensor]:
        """image (B,3,S,S) -> [points (B,68,2)], normalised crop coordinates (one stage)."""
        size = self.arch["input_size"]
        x = image if image.shape[-1] == size else F.interpolate(image, size=(size, size), mode="bilinear",
                                                                 align_corners=False, antialias=True)
        delta = self.out(self.fc(self.features(x))).reshape(-1, NUM_LANDMARKS, 2)
        return [self.mean_shape + delta]
