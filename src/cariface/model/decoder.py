"""Shape decoder: shape code (210) -> deformation representation (V, 9).

Three fully connected layers, ``210 -> 300 -> 500 -> 9V``: Linear -> ReLU ->
Linear -> [no activation] -> PCA layer. The 500 values feeding the last layer
are PCA coefficients and must take either sign (a ReLU there would let each
component move only in its + direction from the mean). The paper initialises the last layer with a PCA of
the training set's DRs: its 500 inputs are PCA coefficients, its weight the
basis and its bias the mean DR.

PCA scaling choice: the weight columns are the principal components times the
square root of their explained variance, so that a unit change of one of the
500 activations moves the DR by one standard deviation along that component.
To start from the mean shape, the layer feeding the basis is scaled down
(``start_scale``, 0.01) with a zero bias, so the first activations are small and
the first predictions sit near the mean DR; training then grows them. When the PCA has fewer than 500 components, the remaining columns are
small random values (std ``pad_std`` times the smallest used scale) so that they
can still learn. ``start_linear`` (``model.pca.start=linear``) instead starts the two
layers before the basis as the identity on the first ``in_dim`` coefficients, so the
decoder begins as DR-PCA's linear map.

The flattening of a DR ``(V, 9)`` to ``(9V,)`` is row-major (vertex-major):
index ``9 * v + c``, matching ``dr.reshape(B, -1)``.
"""

from __future__ import annotations

import functools
from collections.abc import Sequence

import numpy as np
import torch
from torch import nn

# Batches up to this size read only their active rows of the folded matrix on the CPU (see
# ShapeDecoder._forward_folded); wider ones would read most rows anyway and suit one dense product.
SPARSE_MAX_BATCH = 4
# Columns per block when a few faces share their active rows: one block of every active row
# (about 120 rows x 2 KB for a trained decoder) stays in a 512 KB L2 cache while each face sums it.
ROW_BLOCK = 512
# start_linear's ReLU margin, in code units (standard deviations of the training DRs): a PCA
# coefficient of a training shape is rarely below -4, so the start is linear for nearly all of them.
LINEAR_START_MARGIN = 4.0
START_SCALE = 0.01  # factor on the first weights that keeps the first shapes near the mean DR
DECODER_STARTS = ("random", "linear")
"""``model.pca.start``: how the layers before the PCA basis start (:meth:`ShapeDecoder.start_linear`)."""


class ShapeDecoder(nn.Module):
    """MLP decoder from shape code to per-vertex DR.

    Args:
        num_vertices: V of the template.
        in_dim: shape code size (210 in the paper).
        hidden: hidden sizes, the last one being the PCA size (default (300, 500)).

    forward: code (B, in_dim) -> dr (B, V, 9) in the DR layout of
    docs/architecture.md (identity = r 0, S = I).
    """

    def __init__(self, num_vertices: int, in_dim: int = 210, hidden: Sequence[int] = (300, 500)):
        super().__init__()
        hidden = [int(h) for h in hidden]
        if num_vertices <= 0 or in_dim <= 0 or not hidden or min(hidden) <= 0:
            raise ValueError(f"decoder sizes must be positive: V={num_vertices}, in_dim={in_dim}, hidden={hidden}")
        self.num_vertices = int(num_vertices)
        layers: list[nn.Module] = []
        prev = int(in_dim)
        for i, h in enumerate(hidden):
            layers.append(nn.Linear(prev, h))
            if i < len(hidden) - 1:  # the PCA coefficients (last hidden layer) stay unconstrained
                layers.append(nn.ReLU(inplace=True))
            prev = h
        self.body = nn.Sequential(*layers)
        self.last = nn.Linear(prev, 9 * self.num_vertices)
        self.set_identity_bias()

    @property
    def basis_size(self) -> int:
        """Number of inputs of the last layer (the PCA size)."""
        return self.last.in_features

    @torch.no_grad()
    def set_identity_bias(self) -> None:
        """Make the default-initialised last layer output the identity DR plus small noise.

        Without PCA the default init would centre S on 0 (a degenerate mesh);
        centring on S = I keeps the first meshes well defined.
        """
        ident = torch.zeros(self.num_vertices, 9)
        ident[:, [3, 6, 8]] = 1.0
        self.last.bias.copy_(ident.reshape(-1))
        self.last.weight.mul_(0.01)

    @torch.no_grad()
    def init_from_pca(
        self,
        mean: np.ndarray | torch.Tensor,
        components: np.ndarray | torch.Tensor,
        explained_variance: np.ndarray | torch.Tensor,
        pad_std: float = 0.01,
        seed: int = 0,
        start_scale: float = START_SCALE,
    ) -> None:
        """Set the last layer to the (scaled) PCA basis.

        Args:
            mean: (9V,) mean DR, row-major flattening of (V, 9).
            components: (k, 9V) orthonormal principal directions.
            explained_variance: (k,) variance of each component.
            pad_std: std of the random columns used when k < basis_size,
                relative to the smallest used component scale.
            start_scale: factor on the weights of the layer feeding the basis
                (its bias is zeroed), so that the first outputs sit near the mean DR.
        """
        mean = torch.as_tensor(np.asarray(mean), dtype=torch.float64).reshape(-1)
        comp = torch.as_tensor(np.asarray(components), dtype=torch.float64)
        var = torch.as_tensor(np.asarray(explained_variance), dtype=torch.float64).reshape(-1)
        n = 9 * self.num_vertices
        if mean.numel() != n:
            raise ValueError(f"PCA mean must have 9V = {n} values, got {mean.numel()}")
        if comp.dim() != 2 or comp.shape[1] != n or comp.shape[0] != var.numel():
            raise ValueError(
                f"PCA components must be (k, {n}) with k = len(explained_variance) = {var.numel()}, got {tuple(comp.shape)}"
            )
        if not (torch.isfinite(comp).all() and torch.isfinite(mean).all() and torch.isfinite(var).all()):
            raise ValueError("PCA mean/components/explained_variance contain NaN or inf")
        k = min(comp.shape[0], self.basis_size)
        scale = var[:k].clamp_min(0).sqrt()
        weight = torch.zeros(n, self.basis_size, dtype=torch.float64)
        weight[:, :k] = (comp[:k] * scale[:, None]).T
        if k < self.basis_size:
            gen = torch.Generator().manual_seed(seed)
            small = float(scale[scale > 0].min()) if (scale > 0).any() else 1e-3
            pad = torch.randn(n, self.basis_size - k, generator=gen, dtype=torch.float64)
            weight[:, k:] = pad * (pad_std * small / np.sqrt(n))
        self.last.weight.copy_(weight.to(self.last.weight.dtype))
        self.last.bias.copy_(mean.to(self.last.bias.dtype))
        # Start at the mean shape: with default init the 500 coefficients are of
        # unit size, which would add ~sqrt(k) standard deviations to every first prediction.
        prev = self.body[-1]
        prev.weight.mul_(start_scale)
        prev.bias.zero_()

    @torch.no_grad()
    def start_linear(self, margin: float = LINEAR_START_MARGIN) -> None:
        """Make the body pass the code straight to the first ``in_dim`` PCA coefficients.

        Called after :meth:`init_from_pca`. The first ``in_dim`` units of the first layer copy the
        code with a bias of ``margin`` (so the ReLU passes every code value above ``-margin``), and
        the layer feeding the basis takes them back with the identity and a bias of ``-margin``.
        The decoder then starts as DR-PCA's linear map, ``mean + sum_k code_k sigma_k u_k`` for
        the first ``in_dim`` components (a code unit is one standard deviation of the training
        DRs), instead of a random ReLU layer that the encoder has to learn to invert. The other
        units of the first layer keep their random start and reach the coefficients through
        the small (``start_scale``) weights ``init_from_pca`` left; the coefficients past
        ``in_dim`` start at zero. Everything stays trainable.

        Raises:
            ValueError: unless the body is two layers, each at least ``in_dim`` wide.
        """
        layers = [m for m in self.body if isinstance(m, nn.Linear)]
        k = self.body[0].in_features
        if len(layers) != 2 or min(m.out_features for m in layers) < k:
            raise ValueError(f"model.pca.start=linear needs decoder_hidden of two sizes, each >= shape_dim = {k}; "
                             f"got {[m.out_features for m in layers]}")
        first, mid = layers
        eye = torch.eye(k, dtype=first.weight.dtype)
        first.weight[:k].copy_(eye)
        first.bias[:k].fill_(float(margin))
        mid.weight[:, :k].zero_()
        mid.weight[:k, :k].copy_(eye)
        mid.bias.zero_()
        mid.bias[:k].fill_(-float(margin))

    def forward(self, code: torch.Tensor) -> torch.Tensor:
        """code (B, shape_dim) -> DR (B, V, 9) in the layout of :mod:`cariface.geometry`."""
        if code.dim() != 2 or code.shape[1] != self.body[0].in_features:
            raise ValueError(f"decoder expects codes (B,{self.body[0].in_features}), got {tuple(code.shape)}")
        B = code.shape[0]
        if not torch.is_grad_enabled() and not torch.is_autocast_enabled(code.device.type):
            out = self._forward_folded(code)
        else:
            out = self.last(self.body(code))
        return out.reshape(B, self.num_vertices, 9)

    # ------------------------------------------------------------ inference
    def _folded(self) -> tuple[torch.Tensor, torch.Tensor]:
        """The last two layers as one: ((hidden[-2], 9V) weight, transposed; (9V,) bias).

        Nothing lies between the layer feeding the PCA coefficients and the PCA layer,
        so ``last(mid(r)) = r @ (W_last W_mid)^T + (W_last b_mid + b_last)``: one matrix of
        300 rows instead of 500 (computed in float64, then cast to the weights' dtype).
        The weight is a view of :meth:`_padded_fold`'s storage (rows padded to whole blocks).
        """
        padded, bias, _ = self._padded_fold()
        return padded[:, : bias.numel()], bias

    def _padded_fold(self) -> tuple[torch.Tensor, torch.Tensor, int]:
        """(hidden[-2], nb * w) folded weight, zero-padded to ``nb`` blocks of ``w = row_block`` columns; bias; w.

        Cached per weights: the key holds each parameter's storage and in-place version
        counter, which optimiser steps and ``load_state_dict`` bump, and the block width.
        """
        mid = self.body[-1]
        params = (mid.weight, mid.bias, self.last.weight, self.last.bias)
        w = int(getattr(self, "row_block", ROW_BLOCK))  # an instance attribute may override it (tests)
        key = (tuple((t.data_ptr(), t._version, t.device, t.dtype) for t in params), w)
        cached = self.__dict__.get("_fold")  # a plain attribute: not in the state dict
        if cached is None or cached[0] != key:
            with torch.no_grad():
                wl = self.last.weight.double()
                n = wl.shape[0]
                padded = wl.new_zeros(mid.weight.shape[1], -(-n // w) * w, dtype=self.last.weight.dtype)
                padded[:, :n] = (wl @ mid.weight.double()).T
                bias = (wl @ mid.bias.double() + self.last.bias.double()).to(self.last.bias.dtype)
            cached = (key, padded, bias)
            self.__dict__["_fold"] = cached
        return cached[1], cached[2], w

    def graph_forward(self, code: torch.Tensor, rows: torch.Tensor, bias: torch.Tensor) -> torch.Tensor:
        """The exported decoder: code (B, in_dim) -> DR (B, V, 9) through the batch ``If`` of :func:`_graph_product`.

        Args:
            rows, bias: :meth:`_folded`'s (hidden[-2], 9V) weight and (9V,) bias, held by the
                exported module as buffers: a buffer is stored once in the ONNX file and both
                branches read it, where a traced constant is stored again in each branch.
        """
        r = self.body[:-1](code).to(rows.dtype)
        return _graph_product(r, rows, bias).reshape(code.shape[0], self.num_vertices, 9)

    def _forward_folded(self, code: torch.Tensor) -> torch.Tensor:
        """(B, in_dim) -> (B, 9V) without autograd: the folded layers, reading only the active rows at small B.

        After the ReLU most of the 300 values are zero on trained checkpoints (docs/benchmarks.md),
        and a zero contributes nothing:
        for one face the product is a weighted sum of the active rows of the folded matrix
        (``embedding_bag``), which reads a fifth to two fifths of the ~60 MB it would
        otherwise. A few faces (a crop and its mirror: the test-time flip) share most of
        their active units (about 90 % for the flip pair), so they go block by block of
        columns: each face sums the same block of its rows while it is still in cache, and
        each shared row comes from memory once (:func:`_blocked_product`). Wider batches and
        GPUs: one dense product.
        """
        padded, bias, w = self._padded_fold()
        wt = padded[:, : bias.numel()]
        r = self.body[:-1](code).to(wt.dtype)  # the ReLU's output (the code itself with one hidden layer)
        if torch.onnx.is_in_onnx_export():
            return _graph_product(r, wt.contiguous(), bias)  # the padding left out of the graph's constant
        # a traced or compiled graph keeps static shapes; on a GPU the dense product is cheap and
        # nonzero() would wait for the device
        B = code.shape[0]
        if B > SPARSE_MAX_BATCH or code.device.type != "cpu" or _tracing():
            return torch.addmm(bias, r, wt)
        face, unit = torch.nonzero(r, as_tuple=True)  # row-major: each face's active units in turn
        if unit.numel() == 0:
            return bias.expand(B, -1).clone()
        if B > 1 and bool((r != 0).any(0).all()):  # every row is read anyway: BLAS does it best
            return torch.addmm(bias, r, wt)
        return _blocked_product(r, face, unit, padded, w)[:, : bias.numel()].add_(bias)


def _blocked_product(r: torch.Tensor, face: torch.Tensor, unit: torch.Tensor, padded: torch.Tensor,
                     w: int) -> torch.Tensor:
    """``r @ padded`` (B, nb * w) from the nonzeros of r (B, hidden) at (face, unit), row-major.

    The padded fold (hidden, nb * w) seen as a table of ``hidden * nb`` rows of ``w`` columns
    (row ``u * nb + j``: block j of unit u's row). One bag per (block, face), blocks
    outermost, so the faces read one block of their active rows in turn. One face needs no
    blocks (nothing is read twice): a single bag over whole rows.
    """
    B = r.shape[0]
    weights = r[face, unit]
    sizes = torch.bincount(face, minlength=B)
    if B == 1:
        bags, table, nb = unit, padded, 1
    else:
        nb = padded.shape[1] // w
        table = padded.view(-1, w)
        bags = (unit[None, :] * nb + torch.arange(nb, device=unit.device)[:, None]).reshape(-1)
        weights, sizes = weights.repeat(nb), sizes.repeat(nb)
    offsets = torch.cumsum(sizes, 0) - sizes  # where each bag starts; a face with no active unit: empty bags
    out = nn.functional.embedding_bag(bags, table, offsets, mode="sum", per_sample_weights=weights)
    return out.view(nb, B, -1).transpose(0, 1).reshape(B, -1)


def _graph_product(r: torch.Tensor, wt: torch.Tensor, bias: torch.Tensor) -> torch.Tensor:
    """``bias + r @ wt`` in an exported graph: (B, hidden) -> (B, 9V), with an ONNX ``If`` on the batch.

    One face reads only its active rows (NonZero, Gather), about a fifth of the matrix. For
    more, ONNX Runtime's product with the constant matrix (packed once) beats the gathered
    rows, which it packs on every call (docs/benchmarks.md has the timings).
    The branch is a scripted function (the tracing exporter turns its ``if`` into the ``If``),
    scripted on first export rather than at import, where ``torch.jit.script`` warns.
    """
    return _scripted_product()(r, wt, bias)


@functools.cache
def _scripted_product():
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", FutureWarning)  # "torch.jit.script is deprecated"
        return torch.jit.script(_product_by_batch)


def _product_by_batch(r: torch.Tensor, wt: torch.Tensor, bias: torch.Tensor) -> torch.Tensor:
    if r.shape[0] == 1:
        used = torch.nonzero(r.abs().amax(0) > 0).reshape(-1)
        return torch.addmm(bias, r.index_select(1, used), wt.index_select(0, used))
    return torch.addmm(bias, r, wt)


def _tracing() -> bool:
    """Whether the forward is being traced or compiled (no data-dependent shapes there; ONNX export has its own branch)."""
    return bool(torch.jit.is_tracing() or torch.compiler.is_compiling())
