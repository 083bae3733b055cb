"""Table 2 modules reload through the generic checkpoint loaders (evaluate's module, the Predictor's network)
as themselves, from today's checkpoints and from those written while the rows lived in ``cariface.eval``."""

import lightning as L
import numpy as np
import pytest
import torch

from cariface.utils.testing import ToyFaceData, tiny_template


@pytest.fixture(scope="module")
def template():
    return tiny_template()


def _trainer(tmp_path, steps=2):
    return L.Trainer(max_steps=steps, accelerator="cpu", logger=False, enable_progress_bar=False,
                     enable_model_summary=False, default_root_dir=tmp_path, limit_val_batches=0,
                     enable_checkpointing=False)


@pytest.mark.parametrize("name, network", [("FixedDRPCAModule", "FixedDRPCANet"), ("VertexPCAModule", "VertexPCANet"),
                                           ("LandmarkPCAModule", "LandmarkPCANet")])
def test_table2_network_rows_reload_with_load_module(name, network, template, tmp_path):
    """Trained two steps with a non-zero fixed basis, saved, loaded by ``load_module`` and ``load_network``:
    same classes, same outputs; an old-layout copy (former class name, keys without ``net.``) too."""
    import cariface.model.baselines.modules as rows
    from cariface.model.checkpoint import MODULE_KEY, NETWORK_KEY, load_network
    from cariface.model.module_classes import load_module

    cls = getattr(rows, name)
    m = cls(template="tiny", template_obj=template, image_size=32, encoder={"arch": "resnet18"}, pca_init=False,
            decoder_hidden=[8, 8], shape_dim=6)
    D = m.net.decoder.mean.numel()
    rng = np.random.default_rng(0)
    comps = np.linalg.qr(rng.normal(size=(D, 4)))[0].T  # orthonormal (4, D)
    m.net.decoder.init_from_pca(m.net.decoder.mean.numpy().astype(np.float64), comps, np.full(4, 1e-3))
    dm = ToyFaceData(template, num_train=4, num_val=2, num_test=2, image_size=32, batch_size=2)
    trainer = _trainer(tmp_path)
    trainer.fit(m, datamodule=dm)
    path = tmp_path / "m.ckpt"
    trainer.save_checkpoint(path)
    saved = torch.load(path, weights_only=True)
    assert saved[MODULE_KEY] == f"cariface.model.baselines.modules.{name}"
    assert saved[NETWORK_KEY] == f"cariface.model.baselines.networks.{network}"
    old = {k: v for k, v in saved.items() if k != NETWORK_KEY}
    old[MODULE_KEY] = f"cariface.eval.representations.{name}"
    old["state_dict"] = {k[len("net."):]: v for k, v in saved["state_dict"].items()}
    torch.save(old, tmp_path / "old.ckpt")

    x = torch.randn(2, 3, 32, 32)
    m.eval()
    with torch.no_grad():
        a = m(x)
    want = m.net.infer(x)
    for p in (path, tmp_path / "old.ckpt"):
        back = load_module(p)
        assert type(back) is cls
        assert torch.equal(back.net.decoder.basis, m.net.decoder.basis) and back.net.decoder.basis.abs().sum() > 0
        with torch.no_grad():
            b = back(x)
        assert a.keys() == b.keys()
        for key in a:
            assert torch.allclose(a[key], b[key], atol=1e-6), key
        net = load_network(p)
        assert type(net).__name__ == network and not isinstance(net, L.LightningModule)
        got = net.infer(x)
        assert torch.equal(got.landmarks, want.landmarks) and torch.equal(got.vertices, want.vertices)


def test_ert_row_reloads_with_its_predictor(template, tmp_path):
    """An ERT checkpoint carries the predictor bytes; ``load_module`` rebuilds it and predicts the same points;
    ``load_network`` says it holds no network."""
    pytest.importorskip("dlib")
    from cariface.model.baselines.ert import ERTModule
    from cariface.model.checkpoint import load_network
    from cariface.model.module_classes import load_module

    m = ERTModule(template="tiny", template_obj=template, image_size=32, cache_dir=str(tmp_path / "ert"),
                  options={"cascade_depth": 2, "num_trees_per_cascade_level": 10, "oversampling_amount": 2})
    dm = ToyFaceData(template, num_train=6, num_val=2, num_test=2, image_size=32, batch_size=2)
    trainer = L.Trainer(max_epochs=1, limit_train_batches=1, accelerator="cpu", logger=False,
                        enable_progress_bar=False, enable_model_summary=False, default_root_dir=tmp_path,
                        limit_val_batches=0, enable_checkpointing=False)
    trainer.fit(m, datamodule=dm)
    path = tmp_path / "ert.ckpt"
    trainer.save_checkpoint(path)
    m.cache_file.unlink()  # the reload must not depend on the predictor cache
    back = load_module(path)
    assert type(back) is ERTModule
    batch = next(iter(dm.test_dataloader()))
    assert np.array_equal(back._predict(batch)[0], m._predict(batch)[0])
    with pytest.raises(ValueError, match="ERTModule checkpoint holds no network"):
        load_network(path)


def test_foreign_module_class_is_refused(template, tmp_path):
    """The recorded classes are resolved through the allow-lists only."""
    from cariface.model.checkpoint import MODULE_KEY, NETWORK_KEY, load_network
    from cariface.model.module import CariFaceModule
    from cariface.model.module_classes import load_module

    m = CariFaceModule(template="tiny", template_obj=template, image_size=32, encoder={"arch": "resnet18"},
                       pca_init=False, decoder_hidden=[8, 8], shape_dim=6)
    path = tmp_path / "edited.ckpt"
    torch.save({"state_dict": m.state_dict(), "hyper_parameters": dict(m.hparams),
                MODULE_KEY: "shutil.copyfile"}, path)
    with pytest.raises(ValueError, match="shutil.copyfile.*not allowed"):
        load_module(path)
    torch.save({"state_dict": m.state_dict(), "hyper_parameters": dict(m.hparams),
                NETWORK_KEY: "shutil.copyfile"}, path)
    with pytest.raises(ValueError, match="network 'shutil.copyfile' is not allowed"):
        load_network(path)
