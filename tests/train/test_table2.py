"""Table 2: every method's experiment composes, trains a few real steps on toy data, and the summary has a row each."""

import csv
import json
import math

import pytest
import torch
import yaml

from .conftest import TOY_OVERRIDES, compose_cfg, use_toy_data

TABLE2 = {
    "table2_ours": "CariFaceModule",
    "table2_drpca": "FixedDRPCAModule",
    "table2_vpca": "VertexPCAModule",
    "table2_lpca": "LandmarkPCAModule",
    "table2_ert": "ERTModule",
    "table2_dan": "DANModule",
    "table2_vcnn": "VCNNModule",
}
REGRESSORS = {"table2_dan": "dan", "table2_vcnn": "vcnn"}  # 2D landmark regressors: their own CNN, no mesh


@pytest.mark.parametrize("name", sorted(TABLE2))
def test_table2_experiment_composes(name, tmp_path):
    cfg = compose_cfg([f"+experiment={name}"], tmp_path)
    assert cfg.model._target_.endswith(TABLE2[name])
    assert cfg.data.image_size == 224 and cfg.data.batch_size == 32  # the same data as the paper row
    if name != "table2_ert":
        assert cfg.model.encoder.arch == REGRESSORS.get(name, "resnet34") and cfg.trainer.max_steps == 2000


def _toy_cfg(name, out, tmp_path):
    if name == "table2_ert":
        over = [o for o in TOY_OVERRIDES if not o.startswith("model.")]
        over += ["model.options.cascade_depth=2", "model.options.num_trees_per_cascade_level=10",
                 "model.options.oversampling_amount=2", f"model.cache_dir={tmp_path / 'ert'}"]
    elif name in REGRESSORS:  # the row's own CNN, small (model.encoder holds its settings)
        over = [o for o in TOY_OVERRIDES if not o.startswith("model.encoder.")]
        over += ["model.pca_init=true", "trainer.max_steps=2", "trainer.val_check_interval=1"]
        if name == "table2_dan":
            over += ["model.encoder.input_size=32", "model.encoder.width=8"]
    else:
        over = [*TOY_OVERRIDES, "model.pca_init=true", "model.pca.source=encoded",  # fitted DRs need the built-in template
                "trainer.max_steps=2", "trainer.val_check_interval=1"]
    return use_toy_data(compose_cfg([f"+experiment={name}", *over], out))


@pytest.mark.slow  # seven real runs; about a minute of CPU
def test_table2_methods_train_and_tabulate(tmp_path):
    """Each method really trains (2 steps; ERT one fit) and is tested; the summary has one row per method."""
    from cariface.eval.report import summarize_sweep
    from cariface.train import train

    sweep = tmp_path / "sweep"
    for job, name in enumerate(sorted(TABLE2)):
        out = sweep / str(job)
        metrics, objects = train(_toy_cfg(name, out, tmp_path))
        model = objects["model"]
        assert type(model).__name__ == TABLE2[name]
        saved = json.loads((out / "metrics.json").read_text())
        for key in ("test/mean_px", "test/nme_ipn", "test/nme_iod", "test/nme_diag", "test/ms_per_image"):
            assert saved.get(key) is not None and math.isfinite(saved[key]), (name, key)
        if name in ("table2_drpca", "table2_vpca", "table2_lpca"):
            # the fixed basis was built from the training split and is not trained
            assert model.net.decoder.basis.abs().sum() > 0 and not list(model.net.decoder.parameters())
        if name in ("table2_lpca", *REGRESSORS):
            assert "test/vertex_rmse" not in saved  # no mesh, no vertex figure
        (out / ".hydra").mkdir(exist_ok=True)  # what a Hydra multirun leaves next to each job
        (out / ".hydra" / "overrides.yaml").write_text(yaml.safe_dump([f"+experiment={name}"]))
    table, csv_path = summarize_sweep(sweep)
    rows = list(csv.DictReader(csv_path.open()))
    assert [r["experiment"] for r in rows] == sorted(TABLE2)
    assert all(r["status"] == "ok" and float(r["ms / image"]) > 0 for r in rows)
    assert "ms / image" in table and (sweep / "summary_ced_nme_iod.png").stat().st_size > 0


def test_ert_predictor_is_cached(tmp_path):
    """A second fit on the same crops and options reads the predictor back instead of training again."""
    from cariface.train import train

    _, first = train(_toy_cfg("table2_ert", tmp_path / "a", tmp_path))
    cached = first["model"].cache_file
    assert cached.is_file()
    stamp = cached.stat().st_mtime_ns
    _, second = train(_toy_cfg("table2_ert", tmp_path / "b", tmp_path))
    assert second["model"].cache_file == cached and cached.stat().st_mtime_ns == stamp
    a = json.loads((tmp_path / "a" / "metrics.json").read_text())
    b = json.loads((tmp_path / "b" / "metrics.json").read_text())
    assert a["test/nme_iod"] == pytest.approx(b["test/nme_iod"])


def test_fixed_drpca_map_is_the_pca(tmp_path):
    """DR-PCA's decoder output is mean + code @ (components * sqrt(variance)), nothing learned in between."""
    from cariface.model.baselines.modules import FixedDRPCAModule
    from cariface.utils.testing import tiny_template

    m = FixedDRPCAModule(template="toy", template_obj=tiny_template(), shape_dim=3, image_size=32,
                         encoder={"arch": "resnet18", "weights": None})
    V = m.template.num_vertices
    g = torch.Generator().manual_seed(0)
    comp = torch.linalg.qr(torch.randn(9 * V, 3, generator=g, dtype=torch.float64))[0].T
    mean, var = torch.randn(9 * V, generator=g, dtype=torch.float64), torch.tensor([4.0, 1.0, 0.25], dtype=torch.float64)
    m.init_decoder_from_pca(mean.numpy(), comp.numpy(), var.numpy())
    code = torch.randn(2, 3, generator=g)
    want = mean + code.double() @ (comp * var.sqrt()[:, None])
    assert torch.allclose(m.net.decoder(code).double().reshape(2, -1), want, atol=1e-5)
