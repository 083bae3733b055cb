"""A 2D landmark head on the encoder's stride-8 and stride-16 feature maps (sim-to-real switch).

The paper's network regresses shape and pose from globally pooled features, so
where a landmark lands is learnt as a function of the whole crop; on real
caricatures such a model mostly predicts "a face filling the crop"
(docs/sim2real.md). This head instead predicts one heat map per landmark on a
grid tied to the image and takes its expectation (soft-argmax, "integral
regression"): shifting the face in the crop shifts the heat maps with it, so the
answer has to come from where the features are. It is trained with the same 2D
labels as E_lan and, when enabled, gives the label-free landmarks of validation,
test, ``evaluate`` and the Predictor for the points it is set to (the mesh and
pose still come from the paper's path). ``model.landmark_head.enabled: false``
(the default) leaves the paper's network unchanged.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

HEAD_POINTS = ("inner", "all")
"""``inner``: the head gives points 17-67 and the mesh the contour 0-16; ``all``: all 68."""


def soft_argmax(logits: torch.Tensor, image_size: int) -> torch.Tensor:
    """Expected position of each heat map, crop pixels.

    Args:
        logits: (B, P, h, w) unnormalised log-probabilities over the grid.
        image_size: crop side S in pixels; grid cell (i, j) covers pixels
            [j S/w, (j+1) S/w) and stands for its centre (pixel centres are integers).
    Returns:
        (B, P, 2) float (x, y) crop pixels.
    """
    B, P, h, w = logits.shape
    prob = torch.softmax(logits.float().reshape(B, P, h * w), dim=-1).reshape(B, P, h, w)
    xs = (torch.arange(w, device=logits.device, dtype=prob.dtype) + 0.5) * (float(image_size) / w) - 0.5
    ys = (torch.arange(h, device=logits.device, dtype=prob.dtype) + 0.5) * (float(image_size) / h) - 0.5
    x = (prob.sum(2) * xs).sum(-1)
    y = (prob.sum(3) * ys).sum(-1)
    return torch.stack([x, y], -1)


class LandmarkHead(nn.Module):
    """Stride-16 features, upsampled onto the stride-8 grid and added, -> P heat maps -> soft-argmax.

    Args:
        c8, c16: channels of the encoder's stride-8 and stride-16 maps.
        num_points: landmarks (68).
        width: channels inside the head.

    forward: f8 (B, c8, S/8, S/8), f16 (B, c16, S/16, S/16), image_size S -> (B, P, 2) crop pixels.
    """

    def __init__(self, c8: int, c16: int, num_points: int = 68, width: int = 64):
        super().__init__()
        w = int(width)
        self.lat8 = nn.Conv2d(int(c8), w, 1)
        self.lat16 = nn.Conv2d(int(c16), w, 1)

        def block() -> nn.Sequential:
            return nn.Sequential(nn.Conv2d(w, w, 3, padding=1, bias=False), nn.BatchNorm2d(w), nn.ReLU(inplace=True))

        # two 3x3 blocks widen the stride-8 view to the neighbourhood a landmark needs (jaw line, lips)
        self.body = nn.Sequential(nn.ReLU(), block(), block())
        self.out = nn.Conv2d(w, int(num_points), 1)

    def forward(self, f8: torch.Tensor, f16: torch.Tensor, image_size: int) -> torch.Tensor:
        up = F.interpolate(self.lat16(f16), size=f8.shape[-2:], mode="bilinear", align_corners=False)
        x = self.lat8(f8) + up
        if self.training or torch.is_grad_enabled():
            return soft_argmax(self.out(self.body(x)), image_size)
        return soft_argmax(self.out(self._folded_body(x)), image_size)

    def _folded_body(self, x: torch.Tensor) -> torch.Tensor:
        """:attr:`body` in evaluation without autograd: each batch norm folded into its convolution's
        weights and bias (a batch-norm pass fewer per block). Numbers agree with :attr:`body` to float
        rounding. Channels-last blocks were faster alone but not after the encoder (measured).
        """
        x = x.relu()
        for weight, bias in self._folded():
            x = F.conv2d(x, weight, bias, padding=1).relu_()
        return x

    def _folded(self) -> list[tuple[torch.Tensor, torch.Tensor]]:
        """Per block (conv weight scaled by its batch norm, bias), cached per weights and statistics."""
        blocks = [(b[0], b[1]) for b in self.body[1:]]
        tensors = [t for conv, bn in blocks for t in (conv.weight, bn.weight, bn.bias, bn.running_mean, bn.running_var)]
        key = tuple((t.data_ptr(), t._version, t.device, t.dtype) for t in tensors)
        cached = self.__dict__.get("_fold")  # a plain attribute: not in the state dict
        if cached is None or cached[0] != key:
            folded = []
            with torch.no_grad():
                for conv, bn in blocks:
                    scale = bn.weight.double() / (bn.running_var.double() + bn.eps).sqrt()
                    weight = (conv.weight.double() * scale[:, None, None, None]).to(conv.weight.dtype)
                    bias = (bn.bias.double() - bn.running_mean.double() * scale).to(conv.weight.dtype)
                    folded.append((weight, bias))
            cached = (key, folded)
            self.__dict__["_fold"] = cached
        return cached[1]


def head_loss(pred: torch.Tensor, target: torch.Tensor, image_size: int) -> torch.Tensor:
    """Mean Euclidean distance of (B, P, 2) predictions to (B, P, 2) labels, in units of the crop side."""
    if pred.shape != target.shape:
        raise ValueError(f"head_loss expects pred and target of one shape (B,P,2), got {tuple(pred.shape)}, {tuple(target.shape)}")
    return (pred - target).norm(dim=-1).mean() / float(image_size)
