"""The 2D landmark head (soft-argmax geometry, the encoder's feature pyramid, the module switch) and the test-time flip."""

import lightning as L
import pytest
import torch

from cariface.geometry.camera import project
from cariface.model.encoder import Encoder
from cariface.model.landmark_head import LandmarkHead, head_loss, soft_argmax
from cariface.model.module import CariFaceModule
from cariface.model.silhouette import gather_landmarks
from cariface.utils.testing import ToyFaceData, tiny_template


def test_soft_argmax_peak_and_uniform():
    S, g = 64, 8  # cells of 8 px
    logits = torch.full((1, 2, g, g), -1e4)
    logits[0, 0, 2, 5] = 0.0  # row 2, column 5: centre (5.5 * 8 - 0.5, 2.5 * 8 - 0.5)
    logits[0, 1] = 0.0  # uniform: the crop's centre
    out = soft_argmax(logits, S)
    torch.testing.assert_close(out[0, 0], torch.tensor([43.5, 19.5]))
    torch.testing.assert_close(out[0, 1], torch.tensor([(S - 1) / 2, (S - 1) / 2]))


def test_soft_argmax_moves_with_the_map():
    g = torch.Generator().manual_seed(0)
    base = torch.randn(1, 3, 12, 12, generator=g) * 3
    base[..., -2:] = -1e4  # room to shift right by two cells with nothing falling off
    shifted = torch.roll(base, shifts=2, dims=-1)
    d = soft_argmax(shifted, 96) - soft_argmax(base, 96)
    torch.testing.assert_close(d[..., 0], torch.full((1, 3), 16.0), atol=1e-4, rtol=0)  # 2 cells of 8 px
    torch.testing.assert_close(d[..., 1], torch.zeros(1, 3), atol=1e-4, rtol=0)


@pytest.mark.parametrize("arch", ["resnet18", "efficientnet_lite0"])
def test_pyramid_code_equals_forward(arch):
    if arch.startswith("efficientnet"):
        pytest.importorskip("efficientnet_lite_pytorch")
    enc = Encoder(arch, 30).eval()
    x = torch.randn(2, 3, 64, 64)
    code, f8, f16 = enc.pyramid(x)
    torch.testing.assert_close(code, enc(x))
    c8, c16 = enc.pyramid_channels
    assert f8.shape == (2, c8, 8, 8) and f16.shape == (2, c16, 4, 4)


def _model(lr=1e-4, **head):
    return CariFaceModule(template="tiny", template_obj=tiny_template(), image_size=32, encoder={"arch": "resnet18"},
                          pca_init=False, decoder_hidden=[32, 16], shape_dim=24, lambda_lan=1e-3,
                          optimizer={"_target_": "torch.optim.Adam", "_partial_": True, "lr": lr},
                          landmark_head={"enabled": True, "width": 8, **head})


@pytest.mark.parametrize("points", ["inner", "all"])
def test_head_points_replace_the_projected_ones(points):
    torch.manual_seed(0)
    m = _model(points=points).eval()
    res = m.net.infer(torch.randn(2, 3, 32, 32))
    lm, head = res.landmarks, res.head_landmarks
    mesh = project(gather_landmarks(res.vertices, res.landmark_ids), res.pose)  # the mesh's own points
    torch.testing.assert_close(lm[:, 17:], head[:, 17:])
    if points == "inner":
        torch.testing.assert_close(lm[:, :17], mesh[:, :17])
    else:
        torch.testing.assert_close(lm[:, :17], head[:, :17])
    assert not torch.allclose(mesh[:, 17:], head[:, 17:])


def test_head_off_by_default_and_bad_settings():
    m = CariFaceModule(template="tiny", template_obj=tiny_template(), image_size=32, encoder={"arch": "resnet18"},
                       pca_init=False, decoder_hidden=[32, 16], shape_dim=24)
    assert m.net.landmark_head is None and "head_landmarks" not in m.eval()(torch.randn(1, 3, 32, 32))
    with pytest.raises(ValueError, match="landmark_head.points"):
        _model(points="contour")
    with pytest.raises(ValueError, match="unknown model.landmark_head"):
        _model(sigma=2)


def test_head_learns_the_labels_with_lightning(tmp_path):
    """A few Lightning steps on one toy batch bring the head's points much closer to the labels."""
    L.seed_everything(0)
    dm = ToyFaceData(tiny_template(), num_train=4, num_val=2, num_test=2, image_size=32, batch_size=4)
    dm.setup()
    m = _model(lr=2e-3, weight=10.0)
    batch = next(iter(dm.train_dataloader()))

    def err():
        m.eval()
        with torch.no_grad():
            return float(head_loss(m(batch["image"])["head_landmarks"], batch["landmarks"].float(), 32))

    before = err()
    trainer = L.Trainer(max_steps=100, accelerator="cpu", logger=False, enable_progress_bar=False,
                        enable_model_summary=False, enable_checkpointing=False, default_root_dir=tmp_path,
                        limit_val_batches=0)
    trainer.fit(m, datamodule=dm)  # one batch of 4 per epoch
    assert err() < 0.5 * before


def test_head_checkpoint_round_trip(tmp_path):
    from cariface.model.checkpoint import load_network
    from cariface.model.module_classes import load_module
    from tests.api.conftest import tiny_checkpoint

    path = tiny_checkpoint(tmp_path / "h.ckpt", steps=1, landmark_head={"enabled": True, "points": "all", "width": 8})
    m = load_module(path).eval()
    assert m.net.landmark_head is not None and m.hparams.landmark_head["points"] == "all"
    x = torch.randn(1, 3, 32, 32)
    with torch.no_grad():
        out = m(x)
    for net in (m.net, load_network(path)):
        assert net.head_points == "all"
        torch.testing.assert_close(net.infer(x).landmarks, out["head_landmarks"])


def test_landmark_head_module_shapes():
    h = LandmarkHead(16, 32, 68, 8)
    out = h(torch.randn(2, 16, 8, 8), torch.randn(2, 32, 4, 4), 64)
    assert out.shape == (2, 68, 2) and bool(((out >= -0.5) & (out <= 63.5)).all())


@pytest.mark.parametrize("head", [False, True])
def test_flip_averaged_landmarks_are_mirror_symmetric(head):
    """With eval_flip, mirroring the crop mirrors the landmarks exactly (x -> S-1-x, left/right re-ordered)."""
    from cariface.geometry.landmarks import flip_landmarks

    torch.manual_seed(0)
    kw = {"landmark_head": {"enabled": True, "width": 8}} if head else {}
    m = CariFaceModule(template="tiny", template_obj=tiny_template(), image_size=32, encoder={"arch": "resnet18"},
                       pca_init=False, decoder_hidden=[32, 16], shape_dim=24, eval_flip=True, **kw).eval()
    x = torch.randn(2, 3, 32, 32)
    lm = m.net.infer(x).landmarks
    lm_flipped = m.net.infer(torch.flip(x, dims=[-1])).landmarks
    m.net.eval_flip = False
    plain = m.net.infer(x).landmarks
    torch.testing.assert_close(lm_flipped, torch.as_tensor(flip_landmarks(lm.numpy(), 32)), atol=1e-4, rtol=0)
    assert not torch.allclose(lm, plain, atol=1e-3)  # the flip changed the answer (an untrained net is not symmetric)


def _fields(out) -> set[str]:
    """The fields of a NetOutput that are set."""
    return {k for k, v in out._asdict().items() if v is not None}


def _eval_model(points: str, flip: bool) -> CariFaceModule:
    """A tiny module in evaluation mode with an 8-channel head giving ``points``, the test-time flip on or off."""
    return CariFaceModule(template="tiny", template_obj=tiny_template(), image_size=32, encoder={"arch": "resnet18"},
                          pca_init=False, decoder_hidden=[32, 16], shape_dim=24, eval_flip=flip,
                          landmark_head={"enabled": True, "width": 8, "points": points}).eval()


@pytest.mark.parametrize("points", ["all", "inner"])
def test_flip_in_one_batch_equals_two_passes(points):
    """The crop and its mirror run as one batch (the mirror's mesh skipped when the head gives every point):
    the landmarks, mesh, pose and ids of two separate passes."""
    torch.manual_seed(1)
    m = _eval_model(points, flip=True)
    x = torch.randn(3, 3, 32, 32)
    out = m.net.infer(x)
    m.net.eval_flip = False  # the same network, one pass per crop
    ref = m.net.infer(x)
    ref_lm = 0.5 * (ref.landmarks + m.net.mirror_landmarks(m.net.infer(torch.flip(x, dims=[-1])).landmarks, 32))
    torch.testing.assert_close(out.landmarks, ref_lm, atol=1e-4, rtol=0)
    assert _fields(out) == _fields(ref)
    for k in ("vertices", "pose", "head_landmarks"):
        torch.testing.assert_close(getattr(out, k), getattr(ref, k), atol=1e-5, rtol=1e-5)
    assert torch.equal(out.landmark_ids, ref.landmark_ids)


@pytest.mark.parametrize("flip", [True, False])
@pytest.mark.parametrize("points", ["all", "inner"])
def test_landmarks_without_the_mesh_and_the_mesh_later(points, flip):
    """infer(mesh=False) skips the mesh only when the head gives every point; the same landmarks, and infer
    of that output decodes its codes into the same mesh, pose and ids as the full pass."""
    torch.manual_seed(2)
    m = _eval_model(points, flip)
    x = torch.randn(5, 3, 32, 32)
    out = m.net.infer(x)
    quick = m.net.infer(x, chunk=2, mesh=False)
    assert m.net.landmarks_need_no_mesh == (points == "all")
    if points == "inner":  # the contour comes from the mesh: nothing to skip
        assert _fields(quick) == _fields(out)
        torch.testing.assert_close(quick.landmarks, out.landmarks, atol=1e-4, rtol=0)  # other chunks: round-off
        return
    assert _fields(quick) == {"landmarks", "code"} and quick.code.shape == (5, 24 + 6)
    torch.testing.assert_close(quick.landmarks, out.landmarks, atol=1e-5, rtol=0)
    later = m.net.infer(quick, chunk=3)  # other chunks than either pass: round-off only
    assert _fields(later) == _fields(out) - {"head_landmarks"}
    assert torch.equal(later.landmarks, quick.landmarks)
    for k in ("dr", "vertices", "pose"):
        torch.testing.assert_close(getattr(later, k), getattr(out, k), atol=1e-5, rtol=1e-5)
    assert torch.equal(later.landmark_ids, out.landmark_ids)


def test_folded_batch_norms_give_the_heads_points_in_evaluation():
    """Evaluation without autograd runs the blocks with each batch norm folded into its convolution."""
    torch.manual_seed(0)
    head = LandmarkHead(12, 20, num_points=5, width=16)
    for block in head.body[1:]:  # statistics and affine terms far from the identity
        bn = block[1]
        bn.running_mean.uniform_(-1, 1)
        bn.running_var.uniform_(0.2, 3)
        bn.weight.data.uniform_(0.5, 2)
        bn.bias.data.uniform_(-1, 1)
    head.eval()
    f8, f16 = torch.randn(2, 12, 8, 8), torch.randn(2, 20, 4, 4)
    with torch.no_grad():
        fast = head(f8, f16, 64)
    slow = head(f8, f16, 64)  # autograd on: the modules themselves
    torch.testing.assert_close(fast, slow.detach(), atol=1e-4, rtol=0)
    with torch.no_grad():  # a weight update changes the fold
        head.body[1][1].bias.add_(5.0)
        moved = head(f8, f16, 64)
    assert (moved - fast).abs().max() > 1e-3
    torch.testing.assert_close(moved, head(f8, f16, 64).detach(), atol=1e-4, rtol=0)
