"""``model.pca.start=linear``: the trained decoder starts as DR-PCA's linear map."""

import numpy as np
import pytest
import torch

from cariface.model.decoder import LINEAR_START_MARGIN, ShapeDecoder
from cariface.model.hparams import module_hparams


def _pca(V, k, seed):
    rng = np.random.default_rng(seed)
    comp = np.linalg.qr(rng.normal(size=(9 * V, k)))[0].T  # (k, 9V) orthonormal rows
    var = rng.uniform(0.2, 4.0, size=k)
    return rng.normal(size=9 * V), comp, var


def test_linear_start_is_the_dr_pca_map_inside_the_margin():
    V, in_dim, k = 12, 4, 6
    mean, comp, var = _pca(V, k, 0)
    torch.manual_seed(0)
    dec = ShapeDecoder(V, in_dim=in_dim, hidden=(9, 7))
    dec.init_from_pca(mean, comp, var)
    dec.start_linear()
    code = torch.tensor([[1.5, -2.0, 0.3, -3.5], [-0.7, 2.5, -1.0, 0.0]])
    dr = dec(code).detach().double().numpy().reshape(2, -1)
    # DR-PCA: mean + sum over the first in_dim components of code_k * sigma_k * u_k
    want = mean + code.double().numpy() @ (comp[:in_dim] * np.sqrt(var[:in_dim])[:, None])
    # the first layer's random units reach the coefficients only through weights of 0.01 x their start
    np.testing.assert_allclose(dr, want, atol=0.05 * np.sqrt(var.max()))
    coeff = (dr - mean) @ comp.T / np.sqrt(var)  # in standard deviations
    np.testing.assert_allclose(coeff[:, :in_dim], code.numpy(), atol=0.05)
    assert np.abs(coeff[:, in_dim:]).max() < 0.05  # the components past in_dim start at zero


def test_linear_start_clips_below_the_margin():
    """Past -margin the ReLU cuts the code: the start is linear only inside it (why the margin is wide)."""
    V, in_dim = 8, 3
    mean, comp, var = _pca(V, 5, 1)
    dec = ShapeDecoder(V, in_dim=in_dim, hidden=(3, 5))  # no extra units: exactly the identity inside
    dec.init_from_pca(mean, comp, var)
    dec.start_linear()
    code = torch.tensor([[-(LINEAR_START_MARGIN + 2.0), 1.0, 0.0]])
    coeff = ((dec(code).detach().double().numpy().reshape(-1) - mean) @ comp.T) / np.sqrt(var)
    assert coeff[0] == pytest.approx(-LINEAR_START_MARGIN, abs=1e-4)  # not -6
    assert coeff[1] == pytest.approx(1.0, abs=1e-4)


def test_linear_start_trains_every_layer():
    V = 8
    mean, comp, var = _pca(V, 5, 2)
    torch.manual_seed(1)
    dec = ShapeDecoder(V, in_dim=3, hidden=(6, 5))
    dec.init_from_pca(mean, comp, var)
    dec.start_linear()
    dec(torch.randn(4, 3)).square().sum().backward()
    for name, p in dec.named_parameters():
        assert p.grad is not None and p.grad.abs().sum() > 0, name


def test_linear_start_needs_two_wide_enough_layers():
    mean, comp, var = _pca(8, 4, 3)
    for hidden in ((2, 5), (5, 2), (5, 5, 5)):
        dec = ShapeDecoder(8, in_dim=3, hidden=hidden)
        dec.init_from_pca(mean, comp, var)
        with pytest.raises(ValueError, match="model.pca.start=linear"):
            dec.start_linear()


def test_module_linear_start_scales_the_shape_head(tmp_path):
    """On the module: the decoder is DR-PCA's map and the encoder's first codes are small (the mean shape)."""
    from cariface.model.module import CariFaceModule
    from cariface.utils.testing import tiny_template

    tpl = tiny_template()
    torch.manual_seed(0)
    m = CariFaceModule(template="toy", template_obj=tpl, shape_dim=3, decoder_hidden=(5, 6), image_size=32,
                       encoder={"arch": "resnet18", "weights": None}, pca={"start": "linear"})
    V = tpl.num_vertices
    mean, comp, var = _pca(V, 6, 4)
    head = m.net.encoder.head.weight[:3].detach().clone()
    m.init_decoder_from_pca(mean, comp, var, start="linear")
    np.testing.assert_allclose(m.net.encoder.head.weight[:3].detach().numpy(), 0.01 * head.numpy(), rtol=1e-6)
    assert m.net.encoder.head.bias[:3].abs().max() == 0
    code = torch.tensor([[0.5, -1.0, 2.0]])
    dr = m.net.decoder(code).detach().double().numpy().reshape(-1)
    want = mean + code.double().numpy()[0] @ (comp[:3] * np.sqrt(var[:3])[:, None])
    np.testing.assert_allclose(dr, want, atol=0.05 * np.sqrt(var.max()))


def test_unknown_start_is_refused_by_name():
    args = dict(template="bfm", image_size=32, encoder=None, shape_dim=3, decoder_hidden=(5, 6), pca_init=True,
                silhouette_update=True, eval_contour="visibility", train_contour="label", decoder_lr_scale=1.0,
                lambda_ver=1.0, lambda_lan=1e-5, loss_reduction="sum", optimizer=None, solver_backend="auto",
                box_fill=0.8, test_keep_images=0, landmark_head=None, eval_flip=False, lr_schedule=None,
                predict_refine=None)
    assert module_hparams(pca={"start": "linear"}, **args)["pca"]["start"] == "linear"
    with pytest.raises(ValueError, match="model.pca.start"):
        module_hparams(pca={"start": "identity"}, **args)
