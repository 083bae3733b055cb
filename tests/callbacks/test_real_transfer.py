"""The real-transfer callback logs real/* during a real Lightning + Hydra run on a tiny real-like folder."""

from __future__ import annotations

import json
import math

import cv2
import numpy as np
import pytest

from tests.train.conftest import TOY_OVERRIDES, compose_cfg, use_toy_data


def _real_folder(root, n: int = 3, references: int = 0):
    """Caricature-Data layout: N.jpg of odd sizes and N.txt of 68 'x y' lines; with ``references``, an
    ``alive/`` folder with reference meshes for the first that many: the tiny template under a similarity."""
    from cariface.utils.testing import _layout68, tiny_template

    root.mkdir()
    rng = np.random.default_rng(0)
    base = _layout68()  # (68, 2) a face-like layout in [-0.4, 0.4], y up
    for i in range(n):
        h, w = 90 + 17 * i, 70 + 11 * i
        img = rng.integers(0, 255, size=(h, w, 3), dtype=np.uint8)
        lm = base * np.array([80.0 + 10 * i, -(80.0 + 10 * i)]) + [w / 2, h / 2]  # y down
        cv2.imwrite(str(root / f"{i + 1}.jpg"), img)
        np.savetxt(root / f"{i + 1}.txt", lm, fmt="%.3f")
    if references:
        from scipy.spatial.transform import Rotation

        from tests.eval.test_mesh3d import write_reference_folder

        tpl = tiny_template()
        meshes = {str(i + 1): (1.5 + i) * tpl.vertices @ Rotation.from_rotvec([0.1 * i, 0.3, 0]).as_matrix().T + i
                  for i in range(references)}
        write_reference_folder(root / "alive", tpl, meshes)
    return root


def test_real_transfer_logs_real_figures_and_the_scale_sweep(tmp_path):
    from cariface.callbacks.real_transfer import RealTransfer
    from cariface.train import train

    folder = _real_folder(tmp_path / "real", references=2)
    out = tmp_path / "run"
    cfg = compose_cfg([*TOY_OVERRIDES, "trainer.max_steps=2", "trainer.val_check_interval=1",
                       f"callbacks.real_transfer.folder={folder}", "callbacks.real_transfer.test_scales=[1.0,1.4]",
                       "model.predict_refine.passes=1", "model.predict_refine.context=1.0"],
                      out)
    metrics, objects = train(use_toy_data(cfg))
    cb = next(c for c in objects["trainer"].callbacks if isinstance(c, RealTransfer))
    for key in ("real/nme_iod", "real/nme_contour", "real/nme_mouth", "real/bias_contour_y", "real/fr_nme_iod@0.1"):
        assert key in cb.metrics and math.isfinite(cb.metrics[key]), key
    assert cb.metrics["real/num_images"] == 3
    # the meshes against alive/ (2 of the 3 pictures have a reference): the references are the template
    # itself under similarities, so the mean-shape baseline scores 0 and our untrained meshes cannot be closer
    assert (cb.metrics["real/mesh_num_images"], cb.metrics["real/mesh_num_skipped"]) == (2, 1)
    assert cb.metrics["real/mesh_lm3d_mean_shape"] == pytest.approx(0, abs=1e-6)
    assert cb.metrics["real/mesh_surface_mean_shape"] == pytest.approx(0, abs=1e-6)
    assert cb.metrics["real/mesh_lm3d"] > 0 and cb.metrics["real/mesh_surface"] > 0  # 2 steps: near the template
    assert cb.metrics["real/mesh_closer_than_mean"] == 0
    assert [r.name for r in cb.mesh_rows] == ["1.jpg", "2.jpg"]
    saved = json.loads((out / "metrics.json").read_text())
    # the checkpoint choice still watches the synthetic validation
    ckpt = next(c for c in objects["trainer"].callbacks if getattr(c, "monitor", None))
    assert ckpt.monitor == "val/nme_iod"
    for s in ("1", "1.4"):
        assert math.isfinite(saved[f"real_test/s{s}/nme_iod"])
        assert math.isfinite(saved[f"real_test/s{s}/mesh_lm3d"]) and saved[f"real_test/s{s}/mesh_num_images"] == 2
    assert not any(k.startswith("real_test/refined/") and "/mesh_" in k for k in saved)
    assert not any(k.startswith("test/mesh_") for k in saved)  # the synthetic test split has no references
    spread = abs(saved["real_test/s1/nme_iod"] - saved["real_test/s1.4/nme_iod"])
    assert saved["real_test/scale_spread"] == pytest.approx(spread)
    assert {"test/nme_contour", "test/bias_share"} <= set(saved)
    assert (out / "bias.png").stat().st_size > 0 and (out / "ced.png").stat().st_size > 0

    # the command-line sweep of the tested checkpoint gives the figures the callback logged after testing
    from cariface.eval.transfer import main

    best = next((out / "checkpoints").glob("best-*.ckpt"))
    assert main([str(best), "--folder", str(folder), "--scales", "1.0", "1.4", "--out", str(tmp_path / "tr")]) == 0
    sweep = json.loads((tmp_path / "tr" / "transfer.json").read_text())
    for s in ("1", "1.4"):
        assert sweep[s]["nme_iod"] == pytest.approx(saved[f"real_test/s{s}/nme_iod"], rel=1e-5)
    for name in ("transfer_per_image.csv", "transfer_bias.png", "transfer_ced.png", "transfer_grid.png"):
        assert (tmp_path / "tr" / name).stat().st_size > 0, name

    # the recipe's recommended refinement (model.predict_refine) is scored again after testing, and
    # gives what the command-line sweep gives with the same passes and mask
    assert main([str(best), "--folder", str(folder), "--scales", "1.0", "1.4", "--refine", "1",
                 "--refine-context", "1.0", "--out", str(tmp_path / "tr1")]) == 0
    refined = json.loads((tmp_path / "tr1" / "transfer.json").read_text())
    for s in ("1", "1.4"):
        assert refined[s]["nme_iod"] == pytest.approx(saved[f"real_test/refined/s{s}/nme_iod"], rel=1e-5)
        assert refined[s]["nme_iod"] != pytest.approx(saved[f"real_test/s{s}/nme_iod"], rel=1e-6)
    spread = abs(saved["real_test/refined/s1/nme_iod"] - saved["real_test/refined/s1.4/nme_iod"])
    assert saved["real_test/refined/scale_spread"] == pytest.approx(spread)
    assert set(cb.test_errors_refined) == {1.0, 1.4}


def test_real_scores_match_predictor_and_a_missing_folder_is_off(tmp_path):
    """The batched real path gives what Predictor gives image by image (same crop, same contour rule)."""
    import torch

    from cariface.callbacks.real_transfer import RealTransfer
    from cariface.eval.transfer import landmark_box, load_real_set, predict_real
    from cariface.api import Predictor
    from cariface.model.module import CariFaceModule
    from cariface.utils.testing import tiny_template

    torch.manual_seed(0)
    model = CariFaceModule(image_size=32, encoder={"arch": "resnet18"}, shape_dim=24, decoder_hidden=[32, 16],
                           template_obj=tiny_template()).eval()
    folder = _real_folder(tmp_path / "real", 2)
    real = load_real_set(folder, 32, 1.2)
    pred = predict_real(model, real)
    pr = Predictor(model, crop_scale=1.2)
    for i, name in enumerate(real.names):
        one = pr.predict(folder / name, box=landmark_box(real.gt[i]))
        np.testing.assert_allclose(pred[i], one.landmarks, atol=1e-3)
    assert not RealTransfer(folder=str(tmp_path / "nowhere")).active


def test_transfer_scoring_overrides_head_points_and_flip(tmp_path):
    """eval.transfer's --head-points / --flip change the scored predictions of one checkpoint; a plain one refuses --head-points."""
    from cariface.eval.transfer import score_checkpoint
    from tests.api.conftest import tiny_checkpoint

    folder = _real_folder(tmp_path / "real", 2)
    head = tiny_checkpoint(tmp_path / "head.ckpt", steps=1, landmark_head={"enabled": True, "width": 8})
    kw = dict(scales=(1.2,))
    base = score_checkpoint(head, folder, **kw)["pred"][1.2]
    every = score_checkpoint(head, folder, head_points="all", **kw)["pred"][1.2]
    flipped = score_checkpoint(head, folder, flip=True, **kw)["pred"][1.2]
    np.testing.assert_allclose(every[:, 17:], base[:, 17:])  # the inner points come from the head either way
    assert np.abs(every[:, :17] - base[:, :17]).max() > 1e-3  # the contour now too
    assert np.abs(flipped - base).max() > 1e-3
    plain = tiny_checkpoint(tmp_path / "plain.ckpt", steps=1)
    with pytest.raises(ValueError, match="landmark head"):
        score_checkpoint(plain, folder, head_points="all", **kw)


def test_transfer_scoring_with_refinement_starts_from_the_swept_crop(tmp_path):
    """--refine 0 is the plain path; refinement re-crops with the checkpoint's rule, whatever the first crop's scale."""
    from cariface.eval.transfer import main, score_checkpoint
    from tests.api.conftest import tiny_checkpoint

    folder = _real_folder(tmp_path / "real", 2)
    ckpt = tiny_checkpoint(tmp_path / "t.ckpt", steps=1)
    kw = dict(scales=(1.0, 1.4))
    base = score_checkpoint(ckpt, folder, **kw)["pred"]
    once = score_checkpoint(ckpt, folder, refine_passes=1, **kw)["pred"]
    ctx = score_checkpoint(ckpt, folder, refine_passes=1, refine_context=1.1, **kw)["pred"]
    assert once[1.0].shape == base[1.0].shape == (2, 68, 2)
    assert np.abs(once[1.0] - base[1.0]).max() > 1e-3 and np.abs(ctx[1.0] - once[1.0]).max() > 1e-4
    assert main([str(ckpt), "--folder", str(folder), "--scales", "1.2", "--refine", "1", "--refine-context", "1.1"]) == 0


def test_box_ratio_by_hand():
    from cariface.eval.transfer import box_ratio

    gt = np.zeros((3, 68, 2))
    gt[:, :, 0] = np.linspace(0, 10, 68)  # 10 px wide, 5 px tall: the larger side is 10
    gt[:, :, 1] = np.linspace(0, 5, 68)
    pred = gt * np.array([1.5, 0.9, 1.1])[:, None, None]  # sides 15, 9, 11
    assert box_ratio(pred, gt) == pytest.approx(1.1)


def test_transfer_scoring_with_a_tolerance_matches_the_predictor(tmp_path):
    """--refine-tol: the sweep's refinement stops where the Predictor's does; a huge tolerance is one refinement."""
    from cariface.api import Predictor
    from cariface.eval.transfer import landmark_box, score_checkpoint
    from tests.api.conftest import tiny_checkpoint

    folder = _real_folder(tmp_path / "real", 2)
    ckpt = tiny_checkpoint(tmp_path / "t.ckpt", steps=1)
    kw = dict(scales=(1.2,), refine_context=1.0)
    settled = score_checkpoint(ckpt, folder, refine_passes=4, refine_tol=0.02, **kw)
    pr = Predictor.from_checkpoint(ckpt, refine_passes=4, refine_context=1.0, refine_tol=0.02)
    for i, name in enumerate(settled["names"]):
        one = pr.predict(folder / name, box=landmark_box(settled["gt"][i]))
        np.testing.assert_allclose(settled["pred"][1.2][i], one.landmarks, atol=1e-3)
    huge = score_checkpoint(ckpt, folder, refine_passes=4, refine_tol=0.99, **kw)["pred"][1.2]
    once = score_checkpoint(ckpt, folder, refine_passes=1, **kw)["pred"][1.2]
    every = score_checkpoint(ckpt, folder, refine_passes=4, **kw)["pred"][1.2]
    np.testing.assert_allclose(huge, once)
    assert np.abs(every - once).max() > 1e-4


def test_evaluate_scores_the_meshes_of_a_folder_with_references(tmp_path):
    """cariface.evaluate on a Caricature-Data folder with alive/: test/mesh_* in metrics.json and a per-image CSV;
    mesh_reference names another folder instead."""
    import csv

    from cariface.evaluate import evaluate
    from tests.api.conftest import tiny_checkpoint
    from tests.train.conftest import compose_cfg

    ckpt = tiny_checkpoint(tmp_path / "t.ckpt", steps=1)
    folder = _real_folder(tmp_path / "real", 3, references=2)
    base = [f"ckpt_path={ckpt}", "data=caricature_data", f"data.root={folder}", "data.test_fraction=0.99",
            "data.num_workers=0", "data.batch_size=2", "trainer.accelerator=cpu", "logger=none",
            "trainer.enable_progress_bar=false", "callbacks.test_report.grid_images=0"]
    metrics, _ = evaluate(compose_cfg(base, tmp_path / "eval", config_name="evaluate"))
    n_test = int(metrics["test/num_images"])
    assert metrics["test/mesh_num_images"] + metrics["test/mesh_num_skipped"] == n_test
    assert metrics["test/mesh_num_images"] >= 1 and metrics["test/mesh_lm3d_mean_shape"] == pytest.approx(0, abs=1e-6)
    assert metrics["test/mesh_lm3d"] > 0 and metrics["test/mesh_closer_than_mean"] == 0
    saved = json.loads((tmp_path / "eval" / "metrics.json").read_text())
    assert saved["test/mesh_lm3d"] == pytest.approx(metrics["test/mesh_lm3d"])
    with open(tmp_path / "eval" / "test_mesh_per_image.csv") as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == metrics["test/mesh_num_images"]
    assert np.mean([float(r["mesh_lm3d"]) for r in rows]) == pytest.approx(metrics["test/mesh_lm3d"])

    other = _real_folder(tmp_path / "other", 3, references=3) / "alive"
    metrics, _ = evaluate(compose_cfg([*base, f"callbacks.test_report.mesh_reference={other}"], tmp_path / "eval2",
                                      config_name="evaluate"))
    assert (metrics["test/mesh_num_images"], metrics["test/mesh_num_skipped"]) == (n_test, 0)
    metrics, _ = evaluate(compose_cfg([*base, "callbacks.test_report.mesh_reference=null"], tmp_path / "eval3",
                                      config_name="evaluate"))
    assert not any(k.startswith("test/mesh_") for k in metrics)


def test_a_relative_real_folder_is_found_from_the_repository_root(tmp_path, monkeypatch):
    from cariface.eval.real_mesh import reference_folder, repository_root, resolve_folder

    repo = repository_root()
    if repo is None:
        pytest.skip("an installed copy: no repository to resolve against")
    monkeypatch.chdir(tmp_path)
    assert resolve_folder("src/cariface/conf") == repo / "src/cariface/conf"  # not under the cwd: the repository's
    (tmp_path / "src/cariface/conf").mkdir(parents=True)
    assert resolve_folder("src/cariface/conf") == tmp_path / "src/cariface/conf"  # the cwd comes first
    assert resolve_folder(str(tmp_path / "x")) == tmp_path / "x" and resolve_folder(None) is None
    assert resolve_folder("no/such/place") == tmp_path / "no/such/place"  # for the caller's message
    assert reference_folder(tmp_path, "auto") is None and reference_folder(tmp_path, None) is None
    with pytest.raises(FileNotFoundError, match="mesh reference folder"):
        reference_folder(tmp_path, "no/such/place")


def test_the_3d_table_command_scores_the_predictor_meshes(tmp_path, capsys):
    """benchmarks/score_mesh3d.py: one row per picture with a reference, the mean, the count closer, a CSV."""
    import csv
    import importlib.util
    from pathlib import Path

    from tests.api.conftest import tiny_checkpoint

    script = Path(__file__).resolve().parents[2] / "benchmarks" / "score_mesh3d.py"
    spec = importlib.util.spec_from_file_location("score_mesh3d", script)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    ckpt = tiny_checkpoint(tmp_path / "t.ckpt", steps=1)
    folder = _real_folder(tmp_path / "real", 3, references=2)
    assert mod.main([str(ckpt), str(folder), "--refine", "0", "--csv", str(tmp_path / "m.csv")]) == 0
    out = capsys.readouterr().out
    assert "scored 2, skipped 1" in out and "| 1.jpg |" in out and "| 2.jpg |" in out and "| 3.jpg |" not in out
    assert "closer than the mean shape on 0 of 2" in out  # the references are the template: the baseline is 0
    with open(tmp_path / "m.csv") as fh:
        rows = list(csv.DictReader(fh))
    assert [r["name"] for r in rows] == ["1.jpg", "2.jpg"]
    assert all(float(r["mesh_lm3d_mean_shape"]) < 1e-6 < float(r["mesh_lm3d"]) for r in rows)
    # the truth diagnosis: the fit sees the labels, so its mesh projects closer to them than the
    # fit to the (one-step) network's own landmarks does
    projected = lambda text: float(text.split("projected landmarks ")[1].split(" %")[0])  # noqa: E731
    assert mod.main([str(ckpt), str(folder), "--refine", "0", "--fit-landmarks", "truth"]) == 0
    truth = capsys.readouterr().out
    assert "DIAGNOSIS" in truth and "written landmarks 0.00 %" in truth
    assert projected(truth) < projected(out)
    with pytest.raises(SystemExit, match="needs --mesh-fit fit"):
        mod.main([str(ckpt), str(folder), "--fit-landmarks", "truth", "--mesh-fit", "network"])
    with pytest.raises(SystemExit, match="no reference meshes"):
        mod.main([str(ckpt), str(_real_folder(tmp_path / "bare", 1))])
