"""Decoder: sizes, PCA initialisation and the identity start without PCA."""

import numpy as np
import pytest
import torch

from cariface.model.decoder import ShapeDecoder


def test_decoder_shapes_and_identity_start():
    dec = ShapeDecoder(num_vertices=50, in_dim=12, hidden=(16, 20))
    dr = dec(torch.randn(3, 12))
    assert dr.shape == (3, 50, 9)
    ident = torch.tensor([0, 0, 0, 1, 0, 0, 1, 0, 1.0])
    assert (dr - ident).abs().max() < 0.2  # near r = 0, S = I


def test_pca_init_reproduces_mean_plus_scaled_components():
    V, k = 10, 4
    rng = np.random.default_rng(0)
    comp = np.linalg.qr(rng.normal(size=(9 * V, k)))[0].T  # (k, 9V) orthonormal rows
    var = np.array([4.0, 1.0, 0.25, 0.01])
    mean = rng.normal(size=9 * V)
    dec = ShapeDecoder(V, in_dim=5, hidden=(7, 6))  # basis size 6 > k: two padded columns
    dec.init_from_pca(mean, comp, var)
    W = dec.last.weight.detach().double().numpy()
    np.testing.assert_allclose(W[:, :k], (comp * np.sqrt(var)[:, None]).T, rtol=1e-6, atol=1e-7)
    np.testing.assert_allclose(dec.last.bias.detach().double().numpy(), mean, rtol=1e-6, atol=1e-6)
    # padding columns are small compared with the smallest used component (0.1)
    assert np.linalg.norm(W[:, k:], axis=0).max() < 0.01
    # a unit activation along component 0 moves the DR by one std (2.0) along it
    h = torch.zeros(1, 6, dtype=torch.float32)
    h[0, 0] = 1.0
    moved = (dec.last(h)[0].detach().double().numpy() - mean) @ comp[0]
    assert moved == pytest.approx(2.0, rel=1e-5)


def test_pca_init_validates_shapes():
    dec = ShapeDecoder(10, in_dim=5, hidden=(7, 6))
    with pytest.raises(ValueError, match="9V"):
        dec.init_from_pca(np.zeros(80), np.zeros((2, 90)), np.ones(2))
    with pytest.raises(ValueError, match="NaN"):
        dec.init_from_pca(np.full(90, np.nan), np.zeros((2, 90)), np.ones(2))


def test_pca_init_starts_near_the_mean_dr():
    V, k = 10, 6
    rng = np.random.default_rng(1)
    comp = np.linalg.qr(rng.normal(size=(9 * V, k)))[0].T
    mean = rng.normal(size=9 * V)
    dec = ShapeDecoder(V, in_dim=5, hidden=(7, 6))
    dec.init_from_pca(mean, comp, np.ones(k))
    dr = dec(torch.randn(4, 5)).detach().double().numpy().reshape(4, -1)
    # every coefficient along the (unit-std) components stays far below one std
    assert np.abs((dr - mean) @ comp.T).max() < 0.2


def test_decoder_reaches_minus_one_sigma_along_the_first_component():
    """The PCA coefficients are unconstrained: training can move a DR to -1 std along PC1."""
    V, k = 10, 4
    rng = np.random.default_rng(2)
    comp = np.linalg.qr(rng.normal(size=(9 * V, k)))[0].T
    var = np.array([4.0, 1.0, 0.5, 0.25])
    mean = rng.normal(size=9 * V)
    torch.manual_seed(0)
    dec = ShapeDecoder(V, in_dim=5, hidden=(7, 6))
    dec.init_from_pca(mean, comp, var)
    target = torch.as_tensor(mean - 2.0 * comp[0], dtype=torch.float32)  # -1 sigma (sigma = 2)
    code = torch.randn(1, 5)
    opt = torch.optim.Adam(dec.body.parameters(), lr=0.05)
    for _ in range(300):
        opt.zero_grad()
        loss = (dec(code).reshape(-1) - target).square().sum()
        loss.backward()
        opt.step()
    coeff = (dec(code).reshape(-1).detach().double().numpy() - mean) @ comp[0] / 2.0
    assert coeff == pytest.approx(-1.0, abs=0.02)


def test_one_face_path_matches_the_linear_layer_and_trains():
    torch.manual_seed(0)
    dec = ShapeDecoder(50, in_dim=12, hidden=(16, 20))
    with torch.no_grad():
        dec.last.weight.normal_(0, 0.1)
        dec.last.bias.normal_(0, 1.0)
    code = torch.randn(3, 12)
    ref = dec.last(dec.body(code)).reshape(3, 50, 9)
    for i in range(3):  # batch 1 takes the matrix-vector path: the values of the linear layer's
        one = dec(code[i : i + 1])
        assert one.shape == (1, 50, 9)
        torch.testing.assert_close(one[0], ref[i], rtol=1e-6, atol=1e-6)
    code1 = code[:1].clone().requires_grad_(True)
    dec(code1).square().sum().backward()
    assert dec.last.weight.grad is not None and code1.grad is not None and code1.grad.abs().sum() > 0


def _dense(dec, code):
    with torch.enable_grad():  # the training path: two layers, no fold
        return dec.last(dec.body(code)).detach().reshape(code.shape[0], dec.num_vertices, 9)


def test_inference_fold_equals_the_two_layers():
    """Without autograd the last two layers run as one folded matrix (sparse rows at batch 1): same DR."""
    torch.manual_seed(0)
    dec = ShapeDecoder(40, in_dim=12, hidden=(30, 20))
    with torch.no_grad():
        dec.body[0].bias.sub_(0.3)  # many ReLU zeros, as in trained decoders
        dec.last.weight.normal_()
    code = torch.randn(4, 12)
    with torch.no_grad():
        active = (dec.body[1](dec.body[0](code[:1])) > 0).sum()
        assert 0 < active < 30  # the sparse path really skips rows
        one, four = dec(code[:1]), dec(code)
    torch.testing.assert_close(one, _dense(dec, code[:1]), atol=1e-5, rtol=1e-5)
    torch.testing.assert_close(four, _dense(dec, code), atol=1e-5, rtol=1e-5)
    with torch.no_grad():  # no active unit: the folded bias alone
        dec.body[0].bias.fill_(-1e3)
        assert (dec.body[1](dec.body[0](code[:1])) > 0).sum() == 0
        torch.testing.assert_close(dec(code[:1]), _dense(dec, code[:1]), atol=1e-5, rtol=1e-5)


@pytest.mark.parametrize("row_block", [None, 7])
def test_inference_fold_reads_each_faces_rows_at_small_batches(row_block):
    """Two and three faces (the flip pair, one with no active unit): the per-face sparse sums equal the layers.

    ``row_block`` 7: the 360 columns in 52 blocks, the last one padded (the default, 512: a single block)."""
    torch.manual_seed(1)
    dec = ShapeDecoder(40, in_dim=12, hidden=(60, 20))
    if row_block is not None:
        dec.row_block = row_block
    with torch.no_grad():
        w = dec.body[0].weight.abs_()  # positive weights: a negative code turns every unit off
        # units 0-9 on for both faces below, 10-19 for the first only, the rest off
        offset = torch.full((60,), -0.2)
        offset[:10], offset[10:20] = 0.2, 0.01
        dec.body[0].bias.copy_(-0.5 * w.sum(1) + offset)
        dec.last.weight.normal_()
    code = torch.stack([torch.full((12,), 0.5), torch.full((12,), 0.49), torch.full((12,), -1.0)])
    with torch.no_grad():
        counts = (dec.body[1](dec.body[0](code)) > 0).sum(1)
        assert counts.tolist() == [20, 10, 0]  # 30 rows of 60 read: the per-face sparse path is taken
        two, three = dec(code[:2]), dec(code)
    torch.testing.assert_close(two, _dense(dec, code[:2]), atol=1e-5, rtol=1e-5)
    torch.testing.assert_close(three, _dense(dec, code), atol=1e-5, rtol=1e-5)
    # the face with no active unit sits between two that have some: its empty bag gives the bias alone
    mixed = code[[0, 2, 1]]
    with torch.no_grad():
        got = dec(mixed)
    torch.testing.assert_close(got, _dense(dec, mixed), atol=1e-5, rtol=1e-5)


def test_inference_fold_follows_the_weights():
    """The cached fold is rebuilt after an optimiser step and after load_state_dict."""
    torch.manual_seed(0)
    dec = ShapeDecoder(30, in_dim=8, hidden=(16, 12))
    code = torch.randn(2, 8)
    with torch.no_grad():
        before = dec(code[:1])
    opt = torch.optim.Adam(dec.parameters(), lr=0.1)
    dec(code).square().sum().backward()
    opt.step()
    with torch.no_grad():
        after = dec(code[:1])
    assert not torch.allclose(before, after, atol=1e-3)
    torch.testing.assert_close(after, _dense(dec, code[:1]), atol=1e-5, rtol=1e-5)
    other = ShapeDecoder(30, in_dim=8, hidden=(16, 12))
    dec.load_state_dict(other.state_dict())
    with torch.no_grad():
        torch.testing.assert_close(dec(code), _dense(other, code), atol=1e-5, rtol=1e-5)
