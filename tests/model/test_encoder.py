"""Encoder: output size, architectures, and the no-download weights rule."""

import pytest
import torch

from cariface.model.encoder import Encoder, cached_weights_path


@pytest.mark.parametrize("arch", ["resnet18", "resnet34"])
def test_encoder_output_shape(arch):
    enc = Encoder(arch, out_dim=216).eval()
    with torch.no_grad():
        out = enc(torch.randn(2, 3, 64, 64))
    assert out.shape == (2, 216)
    assert torch.isfinite(out).all()


def test_encoder_rejects_bad_input():
    with pytest.raises(ValueError, match="arch"):
        Encoder("vgg16")
    with pytest.raises(ValueError, match="B,3,H,W"):
        Encoder("resnet18")(torch.randn(2, 1, 64, 64))


def test_imagenet_weights_never_downloaded(tmp_path, monkeypatch):
    monkeypatch.setattr(torch.hub, "get_dir", lambda: str(tmp_path))
    expected = tmp_path / "checkpoints" / "resnet18-f37072fd.pth"
    assert cached_weights_path("resnet18", "imagenet") == expected
    with pytest.raises(FileNotFoundError, match="never downloads"):
        Encoder("resnet18", weights="imagenet")


def test_imagenet_weights_loaded_from_cache(tmp_path, monkeypatch):
    monkeypatch.setattr(torch.hub, "get_dir", lambda: str(tmp_path))
    from torchvision.models import resnet18

    ref = resnet18(weights=None)
    path = cached_weights_path("resnet18", "IMAGENET1K_V1")
    path.parent.mkdir(parents=True)
    torch.save(ref.state_dict(), path)
    enc = Encoder("resnet18", out_dim=10, weights="IMAGENET1K_V1")
    assert torch.equal(enc.net.conv1.weight, ref.conv1.weight)
    assert enc.head.out_features == 10
