"""The 2D landmark regressor rows of Table 2 (DAN, VCNN): they train, predict in crop pixels, reload,
and DAN's similarity fit and warp move points and pixels the same way."""

import math

import lightning as L
import numpy as np
import pytest
import torch

from cariface.utils.testing import ToyFaceData, tiny_template

S = 32  # toy crop side, px

ROWS = {
    # row: (module, network, model.encoder small enough for CPU steps, steps for a clear fall)
    "dan": ("DANModule", "DANNet", {"arch": "dan", "input_size": 32, "width": 8, "dropout": 0.0}, 12),
    "vcnn": ("VCNNModule", "VCNNNet", {"arch": "vcnn"}, 24),
}


@pytest.fixture(scope="module")
def template():
    return tiny_template()


class _Losses(L.Callback):
    def __init__(self):
        self.values = []

    def on_train_batch_end(self, trainer, pl_module, outputs, batch, batch_idx):
        self.values.append(float(outputs["loss"]))


@pytest.mark.parametrize("row", sorted(ROWS))
def test_row_trains_predicts_in_crop_pixels_and_reloads(row, template, tmp_path):
    """A few real steps on one toy batch: the loss falls; the label-free points are (B, 68, 2) crop pixels
    inside the crop whose "mesh" projects back onto them; the checkpoint reloads as the same classes
    (``load_module`` and the Lightning-free ``load_network``) and predicts the same points."""
    import cariface.model.baselines.regressor_modules as rows
    from cariface.geometry.camera import project
    from cariface.model.checkpoint import MODULE_KEY, NETWORK_KEY, load_network
    from cariface.model.module_classes import load_module

    module_name, network_name, encoder, steps = ROWS[row]
    torch.manual_seed(0)
    m = getattr(rows, module_name)(template="tiny", template_obj=template, image_size=S, encoder=encoder,
                                   pca_init=True, optimizer={"_target_": "torch.optim.Adam", "_partial_": True,
                                                             "lr": 2e-3})
    dm = ToyFaceData(template, num_train=4, num_val=2, num_test=2, image_size=S, batch_size=4)
    losses = _Losses()
    trainer = L.Trainer(max_steps=steps, accelerator="cpu", logger=False, enable_progress_bar=False,
                        enable_model_summary=False, default_root_dir=tmp_path, limit_val_batches=0,
                        enable_checkpointing=False, callbacks=[losses])
    trainer.fit(m, datamodule=dm)
    # pca_init put the training landmarks' mean into the network (normalised crop coordinates)
    want = m.net.to_normalised(torch.as_tensor(dm.train_landmarks().mean(0), dtype=torch.float32))
    assert torch.allclose(m.net.mean_shape, want, atol=1e-5)
    first, last = np.mean(losses.values[:2]), np.mean(losses.values[-2:])
    assert len(losses.values) == steps and math.isfinite(last) and last < 0.8 * first, losses.values

    m.eval()
    crops = next(iter(dm.test_dataloader()))["image"]
    res = m.net.infer(crops)
    assert res.landmarks.shape == (2, 68, 2) and res.landmarks.dtype == torch.float32
    assert bool(((res.landmarks > -0.5) & (res.landmarks < S - 0.5)).all())
    assert res.dr is None and res.head_landmarks is None and not m.net.gives_mesh
    assert torch.allclose(project(res.vertices, res.pose), res.landmarks, atol=1e-4)
    lm_only = m.net.infer(crops, mesh=False)
    assert lm_only.vertices is None and torch.equal(m.net.infer(lm_only).vertices, res.vertices)

    path = tmp_path / f"{row}.ckpt"
    trainer.save_checkpoint(path)
    saved = torch.load(path, weights_only=True)
    assert saved[MODULE_KEY] == f"cariface.model.baselines.regressor_modules.{module_name}"
    assert saved[NETWORK_KEY] == f"cariface.model.baselines.{row}.{network_name}"
    back = load_module(path)
    assert type(back) is type(m) and torch.equal(back.net.mean_shape, m.net.mean_shape)
    assert torch.allclose(back.net.infer(crops).landmarks, res.landmarks, atol=1e-5)
    net = load_network(path)
    assert type(net).__name__ == network_name and not isinstance(net, L.LightningModule)
    assert torch.allclose(net.infer(crops).landmarks, res.landmarks, atol=1e-5)


def test_test_step_reports_points_and_no_mesh(template, tmp_path):
    """The test outputs the TestReport reads: predictions in crop pixels, NaN vertex errors, no wireframe."""
    from cariface.model.baselines.regressor_modules import VCNNModule

    m = VCNNModule(template="tiny", template_obj=template, image_size=S, encoder={"arch": "vcnn"}, pca_init=False)
    dm = ToyFaceData(template, num_train=2, num_val=2, num_test=2, image_size=S, batch_size=2)
    L.Trainer(accelerator="cpu", logger=False, enable_progress_bar=False, enable_model_summary=False,
              default_root_dir=tmp_path).test(m, datamodule=dm)
    out = m.test_outputs
    assert out["pred"].shape == (2, 68, 2) and np.isnan(out["vertex_rmse"]).all()
    assert out["faces"].shape == (0, 3) and np.allclose(out["mesh_2d"], out["pred"], atol=1e-4)


def _similarity(scale, angle, shift):
    c, s = scale * math.cos(angle), scale * math.sin(angle)
    return torch.tensor([[[c, -s], [s, c]]]), torch.tensor([shift])


def test_fit_similarity_recovers_a_known_one_and_maps_back_to_the_mean_shape(template):
    """Points put through a known similarity: the fit finds it, and its map sends them back onto the
    mean shape (what each DAN stage does to the previous estimate); the inverse undoes it."""
    from cariface.model.baselines.dan import DANNet, apply_similarity, fit_similarity

    net = DANNet(template, image_size=S, encoder={"arch": "dan", "input_size": 32, "width": 2})
    mean = net.mean_shape
    A, b = _similarity(0.8, 0.3, [0.1, -0.05])
    seen = apply_similarity(mean[None], A, b, inverse=True)  # a face 1/0.8 larger, turned, moved
    assert not torch.allclose(seen, mean[None], atol=0.05)
    A_fit, b_fit = fit_similarity(seen, mean)
    assert torch.allclose(A_fit, A, atol=1e-5) and torch.allclose(b_fit, b, atol=1e-5)
    assert torch.allclose(apply_similarity(seen, A_fit, b_fit), mean[None], atol=1e-5)
    # hand-made: a unit square turned by 90 degrees and doubled is fitted by exactly that
    sq = torch.tensor([[[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]]])
    A2, b2 = fit_similarity(sq, 2.0 * sq.flip(-1) * torch.tensor([-1.0, 1.0]) + torch.tensor([3.0, 4.0]))
    assert torch.allclose(A2, torch.tensor([[[0.0, -2.0], [2.0, 0.0]]]), atol=1e-6)
    assert torch.allclose(b2, torch.tensor([[3.0, 4.0]]), atol=1e-6)


def test_warp_moves_pixels_where_the_similarity_moves_points():
    """A bright spot at x in the image shows up at A x + b in the warped image (same coordinates for
    points and pixels: normalised crop coordinates, grid_sample's align_corners=False)."""
    from cariface.model.baselines.dan import apply_similarity, warp_by_similarity

    size = 64
    x = torch.tensor([[[0.3, -0.2]]])  # normalised crop coordinates
    px = (x + 1) * size / 2 - 0.5
    ax = torch.arange(size, dtype=torch.float32)
    yy, xx = torch.meshgrid(ax, ax, indexing="ij")
    spot = torch.exp(-((xx - px[0, 0, 0]) ** 2 + (yy - px[0, 0, 1]) ** 2) / (2 * 2.0 ** 2))
    A, b = _similarity(1.25, -0.5, [-0.2, 0.15])
    out = warp_by_similarity(spot[None, None], A, b)[0, 0]
    w = out / out.sum()
    found = torch.stack([(w * xx).sum(), (w * yy).sum()])
    want = (apply_similarity(x, A, b) + 1) * size / 2 - 0.5
    assert torch.allclose(found, want[0, 0], atol=0.15), (found, want)


def test_heat_map_is_dans_inverse_distance():
    """1 at a point's pixel, 1 / (1 + d) at distance d, 0 beyond the radius."""
    from cariface.model.baselines.dan import landmark_heat_map

    size = 16
    pts = torch.tensor([[[(2 * 4 + 1) / size - 1, (2 * 10 + 1) / size - 1]]])  # pixel (x 4, y 10)
    heat = landmark_heat_map(pts, size, radius=3.0)[0, 0]
    assert heat[10, 4] == pytest.approx(1.0) and heat[10, 7] == pytest.approx(0.25)
    assert heat[12, 6] == pytest.approx(1 / (1 + math.sqrt(8)), rel=1e-5) and heat[10, 8] == 0.0


def test_dan_stages_and_bad_settings(template):
    """Every stage gives its points; stage 2 starts from stage 1's estimate (its correction starts small);
    unknown or impossible encoder settings are refused by name."""
    from cariface.model.baselines.dan import DANNet
    from cariface.model.baselines.vcnn import VCNNNet

    net = DANNet(template, image_size=S, encoder={"arch": "dan", "input_size": 32, "width": 4}).eval()
    out = net(torch.randn(3, 3, S, S))
    assert out["stage_landmarks"].shape == (2, 3, 68, 2) and torch.equal(out["landmarks"], out["stage_landmarks"][-1])
    assert (out["stage_landmarks"][1] - out["stage_landmarks"][0]).abs().max() < 0.05 * S
    with pytest.raises(ValueError, match="unknown model.encoder settings \\['depth'\\]"):
        DANNet(template, image_size=S, encoder={"arch": "dan", "depth": 3})
    with pytest.raises(ValueError, match="multiple of 16"):
        DANNet(template, image_size=S, encoder={"input_size": 40})
    with pytest.raises(ValueError, match="at least 32 px"):
        VCNNNet(template, image_size=S, encoder={"input_size": 24})
    with pytest.raises(ValueError, match="trained from scratch"):
        VCNNNet(template, image_size=S, encoder={"arch": "vcnn", "weights": "imagenet"})
