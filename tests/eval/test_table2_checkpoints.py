"""Table 2 modules reload through the generic checkpoint loader (the evaluate / Predictor path) as themselves."""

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


@pytest.mark.parametrize("name", ["FixedDRPCAModule", "VertexPCAModule", "LandmarkPCAModule"])
def test_table2_network_rows_reload_with_load_module(name, template, tmp_path):
    """Trained two steps with a non-zero fixed basis, saved, loaded by ``load_module``: same class, same outputs."""
    import cariface.eval.representations as rep
    from cariface.model.checkpoint import MODULE_KEY, load_module

    cls = getattr(rep, name)
    m = cls(template="tiny", template_obj=template, image_size=32, encoder={"arch": "resnet18"}, pca_init=False,
            decoder_hidden=[8, 8], shape_dim=6)
    D = m.decoder.mean.numel()
    rng = np.random.default_rng(0)
    comps = np.linalg.qr(rng.normal(size=(D, 4)))[0].T  # orthonormal (4, D)
    m.decoder.init_from_pca(m.decoder.mean.numpy().astype(np.float64), comps, np.full(4, 1e-3))
    dm = ToyFaceData(template, num_train=4, num_val=2, num_test=2, image_size=32, batch_size=2)
    trainer = _trainer(tmp_path)
    trainer.fit(m, datamodule=dm)
    path = tmp_path / "m.ckpt"
    trainer.save_checkpoint(path)
    assert torch.load(path, weights_only=True)[MODULE_KEY] == f"cariface.eval.representations.{name}"

    back = load_module(path)
    assert type(back) is cls
    assert torch.equal(back.decoder.basis, m.decoder.basis) and back.decoder.basis.abs().sum() > 0
    x = torch.randn(2, 3, 32, 32)
    m.eval()
    with torch.no_grad():
        a, b = m(x), back(x)
    assert a.keys() == b.keys()
    for key in a:
        assert torch.allclose(a[key], b[key], atol=1e-6), key


def test_ert_row_reloads_with_its_predictor(template, tmp_path):
    """An ERT checkpoint carries the predictor bytes; ``load_module`` rebuilds it and predicts the same points."""
    pytest.importorskip("dlib")
    from cariface.eval.ert_module import ERTModule
    from cariface.model.checkpoint import load_module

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


def test_foreign_module_class_is_refused(template, tmp_path):
    """The recorded class is resolved through the allow-list only."""
    from cariface.model.checkpoint import MODULE_KEY, load_module
    from cariface.model.module import CariFaceModule

    m = CariFaceModule(template="tiny", template_obj=template, image_size=32, encoder={"arch": "resnet18"},
                       pca_init=False, decoder_hidden=[8, 8], shape_dim=6)
    path = tmp_path / "edited.ckpt"
    torch.save({"state_dict": m.state_dict(), "hyper_parameters": dict(m.hparams),
                MODULE_KEY: "shutil.copyfile"}, path)
    with pytest.raises(ValueError, match="shutil.copyfile.*not allowed"):
        load_module(path)
