"""CariFaceModule and its network: initial pose, finite geometry near rotation pi, overfitting, checkpoints
(old ones too), Predictor."""

import math

import lightning as L
import numpy as np
import pytest
import torch

from cariface.geometry.camera import initial_pose, project
from cariface.model.module import CariFaceModule
from cariface.model.pose import PoseHead
from cariface.utils.testing import ToyFaceData, tiny_template


@pytest.fixture(scope="module")
def template():
    return tiny_template()


def _model(template, **kw):
    args = dict(template="tiny", template_obj=template, image_size=64, encoder={"arch": "resnet18"},
                pca_init=False, decoder_hidden=[32, 16], shape_dim=24)
    args.update(kw)
    return CariFaceModule(**args)


def test_pose_zero_frames_template_landmarks(template):
    lm3d = template.vertices[template.landmarks]
    s0, tx, ty = initial_pose(lm3d, 100)
    pose = PoseHead(100, s0, tx, ty)(torch.zeros(1, 6))
    px = project(torch.as_tensor(lm3d, dtype=torch.float32)[None], pose)[0]
    lo, hi = px.min(0).values, px.max(0).values
    assert float((hi - lo).max()) == pytest.approx(100 / 1.2, rel=1e-4)  # box fills 1/1.2 of the crop
    assert torch.allclose((lo + hi) / 2, torch.tensor([49.5, 49.5]), atol=1e-3)  # centred (pixel centres)
    assert torch.equal(pose[0, 1:4], torch.zeros(3))  # frontal


def test_forward_starts_frontal_and_centred(template):
    m = _model(template).eval()
    with torch.no_grad():
        out = m(torch.randn(2, 3, 64, 64))
    assert out["vertices"].shape == (2, template.num_vertices, 3)
    assert out["vertices"].dtype == torch.float32
    assert torch.allclose(out["pose"][:, 1:4], torch.zeros(2, 3))
    assert torch.allclose(out["pose"][0], out["pose"][1])


def test_geometry_finite_with_rotations_near_pi(template):
    """Decode + projection + losses stay finite with DR rotations at/near pi (short CI variant)."""
    from cariface.model.losses import landmark_loss, vertex_loss

    m = _model(template)
    V = template.num_vertices
    dr = m.net.deformation.identity_dr(2).clone()
    axis = torch.nn.functional.normalize(torch.randn(2, V, 3, generator=torch.Generator().manual_seed(0)), dim=-1)
    angle = torch.tensor([math.pi - 1e-4, math.pi])[:, None, None]
    dr[..., :3] = axis * angle
    dr.requires_grad_(True)
    verts = m.net.deformation.decode(dr)
    pose = torch.tensor([[40.0, 0.0, math.pi - 1e-3, 0.0, 32.0, 32.0]] * 2, requires_grad=True)
    lm = m.net.label_landmarks(verts, pose, torch.zeros(2, 68, 2))
    loss = vertex_loss(verts, torch.zeros_like(verts)) + 1e-3 * landmark_loss(lm, torch.zeros(2, 68, 2))
    loss.backward()
    assert torch.isfinite(verts).all() and torch.isfinite(loss)
    assert torch.isfinite(dr.grad).all() and torch.isfinite(pose.grad).all()


def test_overfit_cuts_training_loss_tenfold(template):
    """Forty Adam steps on two samples cut E = E_ver + 1e-2 E_lan by at least 10x."""
    L.seed_everything(0)
    dm = ToyFaceData(template, num_train=2, num_val=2, num_test=2, image_size=32, batch_size=2)
    dm.setup()
    m = _model(template, image_size=32, lambda_lan=1e-2,
               optimizer={"_target_": "torch.optim.Adam", "_partial_": True, "lr": 5e-4})
    opt = m.configure_optimizers()
    batch = next(iter(dm.train_dataloader()))
    m.train()
    losses = []
    for _ in range(40):
        out = m(batch["image"])
        lm = m.net.label_landmarks(out["vertices"], out["pose"], batch["landmarks"])
        l_ver, l_lan = m._losses(batch, out, lm)
        loss = l_ver + m.lambda_lan * l_lan
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(loss.item())
    assert all(math.isfinite(x) for x in losses)
    assert min(losses[-5:]) < losses[0] / 10, losses


def test_checkpoint_roundtrip_weights_only_and_predictor(template, tmp_path):
    from cariface.api import Predictor
    from cariface.model.module_classes import load_module

    dm = ToyFaceData(template, num_train=4, num_val=2, num_test=2, image_size=64, batch_size=2)
    m = _model(template)
    trainer = L.Trainer(max_steps=1, accelerator="cpu", logger=False, enable_progress_bar=False,
                        enable_model_summary=False, default_root_dir=tmp_path, limit_val_batches=0)
    trainer.fit(m, datamodule=dm)
    path = tmp_path / "m.ckpt"
    trainer.save_checkpoint(path)
    raw = torch.load(path, map_location="cpu", weights_only=True)  # plain types only
    assert raw["hyper_parameters"]["image_size"] == 64
    back = load_module(path, overrides={"silhouette_update": False})
    assert back.hparams.silhouette_update is False
    x = torch.randn(1, 3, 64, 64)
    m.eval()
    with torch.no_grad():
        assert torch.allclose(back(x)["vertices"], m(x)["vertices"], atol=1e-6)

    pred = Predictor.from_checkpoint(path)
    img = np.random.default_rng(0).integers(0, 255, (90, 120, 3), dtype=np.uint8)
    out = pred.predict(img, box=(20, 10, 100, 80))
    assert out.landmarks.shape == (68, 2) and out.vertices.shape == (template.num_vertices, 3)
    assert out.pose.shape == (6,) and np.isfinite(out.landmarks).all()
    # crop-pixel prediction maps into the box region of the original image
    assert 0 < np.median(out.landmarks[:, 0]) < 120
    obj = out.save_mesh(tmp_path / "face.obj")
    from cariface.geometry.template import read_obj

    v, f = read_obj(obj)
    np.testing.assert_allclose(v, out.vertices)
    with pytest.raises(ValueError, match="box"):
        pred.predict(img, box=(50, 10, 20, 80))


def test_predictor_at_pose_zero_puts_the_landmark_box_on_the_given_box(template):
    """Raw outputs zero and an identity DR: the template's landmarks land exactly on the face box.

    The crop is 1.2 x the box side and the pose at zero fills 1/1.2 of the crop with the
    landmark box, so in the original image the landmark box's larger side equals the box
    side and its centre the box centre.
    """
    from cariface.api import Predictor

    m = _model(template, silhouette_update=False, image_size=96)
    with torch.no_grad():  # decoder -> identity DR (the template), pose part -> raw zero
        m.net.decoder.last.weight.zero_()
        m.net.decoder.last.bias.copy_(m.net.deformation.identity_dr(1)[0].reshape(-1))
        m.net.encoder.head.weight.zero_()
        m.net.encoder.head.bias.zero_()
    img = np.random.default_rng(1).integers(0, 255, (200, 240, 3), dtype=np.uint8)
    box = np.array([60.0, 40.0, 160.0, 140.0])  # square, side 100
    out = Predictor(m).predict(img, box=box)
    lm3d = template.vertices[template.landmarks]
    np.testing.assert_allclose(out.vertices, template.vertices - template.vertices.mean(0), atol=1e-5)
    lo, hi = out.landmarks.min(0), out.landmarks.max(0)
    assert max(hi - lo) == pytest.approx(100.0, abs=0.05)
    np.testing.assert_allclose((lo + hi) / 2, box.reshape(2, 2).mean(0), atol=0.05)
    # the aspect ratio of the template's landmark box is kept (weak perspective, frontal)
    ext = lm3d[:, :2].max(0) - lm3d[:, :2].min(0)
    np.testing.assert_allclose((hi - lo) / max(hi - lo), ext / ext.max(), atol=1e-3)


def test_fit_starts_from_the_training_pca_and_a_resume_keeps_its_weights(template, tmp_path):
    """pca_init: on_fit_start puts the DR PCA mean into the decoder; fitting from a checkpoint does not."""
    from cariface.space.pca import load_or_build_pca, training_items

    dm = ToyFaceData(template, num_train=6, num_val=2, num_test=2, image_size=64, batch_size=2)
    still = {"_target_": "torch.optim.SGD", "_partial_": True, "lr": 0.0}  # the step leaves weights as set
    m = _model(template, pca_init=True, pca={"cache_dir": str(tmp_path / "pca")}, optimizer=still)
    kw = dict(accelerator="cpu", logger=False, enable_progress_bar=False, enable_model_summary=False,
              default_root_dir=tmp_path, limit_val_batches=0, enable_checkpointing=False)
    trainer = L.Trainer(max_steps=1, **kw)
    trainer.fit(m, datamodule=dm)
    pca = load_or_build_pca(training_items(dm), template, n_components=m.net.decoder.basis_size,
                            cache_dir=tmp_path / "pca", dm=m.net.deformation)
    torch.testing.assert_close(m.net.decoder.last.bias.detach().double(), torch.as_tensor(pca.mean), atol=1e-6, rtol=0)

    with torch.no_grad():  # a trained state that differs from the PCA initialisation
        m.net.decoder.last.bias.add_(0.5)
    path = tmp_path / "moved.ckpt"
    trainer.save_checkpoint(path)
    again = _model(template, pca_init=True, pca={"cache_dir": str(tmp_path / "pca")}, optimizer=still)
    L.Trainer(max_steps=2, **kw).fit(again, datamodule=dm, ckpt_path=path, weights_only=True)
    torch.testing.assert_close(again.net.decoder.last.bias, m.net.decoder.last.bias)  # restored, not re-initialised


def test_a_template_spec_that_names_no_mesh_is_a_clear_error(template):
    with pytest.raises(ValueError, match="template=bfm"):
        CariFaceModule(template="dataset", image_size=64, encoder={"arch": "resnet18"}, pca_init=False,
                       decoder_hidden=[32, 16], shape_dim=24)


def _replaced_gt(batch, seed):
    """The batch with its ground-truth landmarks swapped for random points in the crop."""
    gen = torch.Generator().manual_seed(seed)
    return {**batch, "landmarks": torch.rand(batch["landmarks"].shape, generator=gen) * 64}


def test_eval_predictions_do_not_see_the_ground_truth(template, tmp_path):
    """Validation, test and evaluate (a loaded checkpoint under trainer.test) predict the same
    landmarks whatever the batch's ground truth; only the scores change."""
    from cariface.eval.metrics import landmark_errors
    from cariface.model.module_classes import load_module

    dm = ToyFaceData(template, num_train=2, num_val=2, num_test=4, image_size=64, batch_size=4, max_angle=0.6)
    dm.setup()
    batch = next(iter(dm.test_dataloader()))
    other = _replaced_gt(batch, 1)
    m = _model(template).eval()
    with torch.no_grad():
        out = m(batch["image"])
        # the check is sensitive: the label rule picks other contour vertices for the other labels
        by_label = [m.net.label_landmarks(out["vertices"], out["pose"], b["landmarks"]) for b in (batch, other)]
        assert not torch.equal(*by_label)
        _, val_a = m._eval_step(batch, "val")
        _, val_b = m._eval_step(other, "val")
    errs_a, errs_b = (landmark_errors(v.double().numpy(), b["landmarks"].double().numpy())
                      for v, b in ((val_a, batch), (val_b, other)))
    assert torch.equal(val_a, val_b)
    assert not np.allclose(errs_a["nme_iod"], errs_b["nme_iod"])

    trainer = L.Trainer(max_steps=1, accelerator="cpu", logger=False, enable_progress_bar=False,
                        enable_model_summary=False, default_root_dir=tmp_path, limit_val_batches=0)
    trainer.fit(m, datamodule=dm)
    path = tmp_path / "m.ckpt"
    trainer.save_checkpoint(path)
    preds = []
    for b in (batch, other):
        loaded = load_module(path)
        one_batch = torch.utils.data.DataLoader([b], batch_size=None)
        res = trainer.test(loaded, dataloaders=one_batch, verbose=False)[0]
        preds.append(loaded.test_outputs["pred"])
        assert "test_oracle/nme_iod" in res  # diagnosis only, under its own name
    np.testing.assert_array_equal(preds[0], preds[1])


def test_eval_contour_fixed_uses_the_template_ids(template):
    m = _model(template, eval_contour="fixed").eval()
    res = m.net.infer(torch.randn(2, 3, 64, 64))
    fixed = project(res.vertices[:, torch.as_tensor(template.landmarks)], res.pose)
    assert torch.equal(res.landmarks, fixed)
    assert torch.equal(res.landmark_ids, torch.as_tensor(template.landmarks).expand(2, 68))
    with pytest.raises(ValueError, match="eval_contour"):
        _model(template, eval_contour="label")


def test_checkpoints_from_before_the_network_moved_load_everywhere(template, tmp_path):
    """A checkpoint in the layout written before the network moved into ``CariFaceModule.net`` (state-dict keys
    without ``net.``, no network class entry) loads as the plain network, as the module and as a resume."""
    from cariface.model.checkpoint import NETWORK_KEY, load_network
    from cariface.model.module_classes import load_module

    dm = ToyFaceData(template, num_train=4, num_val=2, num_test=2, image_size=32, batch_size=2)
    still = {"_target_": "torch.optim.SGD", "_partial_": True, "lr": 0.0}  # the resumed step leaves weights as set
    m = _model(template, image_size=32, optimizer=still)
    kw = dict(accelerator="cpu", logger=False, enable_progress_bar=False, enable_model_summary=False,
              default_root_dir=tmp_path, limit_val_batches=0, enable_checkpointing=False)
    trainer = L.Trainer(max_steps=1, **kw)
    trainer.fit(m, datamodule=dm)
    trainer.save_checkpoint(tmp_path / "new.ckpt")
    new = torch.load(tmp_path / "new.ckpt", map_location="cpu", weights_only=True)
    assert new[NETWORK_KEY] == "cariface.model.network.CariFaceNet"
    assert all(k.startswith("net.") for k in new["state_dict"])
    old = {k: v for k, v in new.items() if k != NETWORK_KEY}
    old["state_dict"] = {k[len("net."):]: v for k, v in new["state_dict"].items()}
    torch.save(old, tmp_path / "old.ckpt")
    x = torch.randn(3, 3, 32, 32, generator=torch.Generator().manual_seed(0))
    want = m.eval().net.infer(x)
    for net in (load_network(tmp_path / "old.ckpt"), load_module(tmp_path / "old.ckpt").net):
        got = net.infer(x)
        assert torch.equal(got.landmarks, want.landmarks) and torch.equal(got.vertices, want.vertices)
    again = _model(template, image_size=32, optimizer=still)
    L.Trainer(max_steps=2, **kw).fit(again, datamodule=dm, ckpt_path=tmp_path / "old.ckpt", weights_only=True)
    for a, b in zip(again.net.parameters(), m.net.parameters()):  # (batch-norm statistics move in the step)
        torch.testing.assert_close(a, b)  # restored from the old keys, not left at the new module's start


def test_train_contour_eval_trains_the_vertices_the_test_scores(template):
    """``train_contour="eval"``: E_lan's contour vertices are the label-free ones inference scores, whatever
    the labels; "both" averages that term with the paper's label-chosen one."""
    from cariface.model.losses import landmark_loss

    torch.manual_seed(0)
    m = _model(template, train_contour="eval").eval()  # eval mode: batch norm gives the same numbers twice
    image = torch.randn(2, 3, 64, 64)
    res = m.net.infer(image)
    out = m(image)
    for far in (torch.zeros(2, 68, 2), torch.full((2, 68, 2), 500.0)):
        lm = m.net.label_landmarks(out["vertices"], out["pose"], far, "eval")
        torch.testing.assert_close(lm, res.landmarks, atol=1e-4, rtol=0)
    target = res.landmarks + torch.randn(2, 68, 2) * 3
    by_label = m.net.label_landmarks(out["vertices"], out["pose"], target, "label")
    batch = {"image": image, "landmarks": target, "vertices": out["vertices"].detach() + 0.01}
    both = _model(template, train_contour="both").eval()
    both.load_state_dict(m.state_dict())
    l_ver = ((out["vertices"] - batch["vertices"]) ** 2).sum(-1).sum(-1).mean()
    want = l_ver + both.lambda_lan * 0.5 * (landmark_loss(by_label, target) + landmark_loss(res.landmarks, target))
    torch.testing.assert_close(both.training_step(batch, 0), want, rtol=1e-4, atol=1e-6)
    with pytest.raises(ValueError, match="model.train_contour"):
        _model(template, train_contour="labels")
