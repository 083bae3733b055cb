"""``python -m cariface.fit.table3``: the Hydra command fits faces whose true meshes are known and tabulates."""

from __future__ import annotations

import sys

import cv2
import numpy as np
import torch
from hydra import compose, initialize_config_module
from hydra.core.global_hydra import GlobalHydra

from cariface.data.formats import write_landmarks, write_release_lists, write_vertices
from cariface.fit import table3 as table3_command
from cariface.geometry.camera import project

from .conftest import known_pose


def _release_with_meshes(root, face_model, n=4, seed=0):
    """``n`` faces of the built-in model (identity and expression) in the release layout, with their meshes."""
    rng = np.random.default_rng(seed)
    tpl = face_model.template
    pose = known_pose(2)
    images, landmarks, vertices = [], [], []
    for i in range(n):
        v = face_model.compose(rng.normal(size=40), 1.5 * rng.normal(size=10))
        lm = project(torch.as_tensor(v[tpl.landmarks])[None], pose[i % 2 : i % 2 + 1])[0].numpy()
        cv2.imwrite(str(root / f"f{i}.png"), np.zeros((224, 224, 3), np.uint8))  # listed, never read
        write_landmarks(root / f"f{i}_lm.npy", lm)
        write_vertices(root / f"f{i}_v.npy", v)
        images.append(root / f"f{i}.png")
        landmarks.append(root / f"f{i}_lm.npy")
        vertices.append(root / f"f{i}_v.npy")
    write_release_lists(root, "test", images, landmarks, vertices)
    return root


def _cfg(overrides):
    GlobalHydra.instance().clear()
    with initialize_config_module("cariface.conf", version_base="1.3"):
        return compose("table3", overrides=overrides)


def test_table3_command_ranks_the_models_on_faces_of_the_expression_model(tmp_path, face_model):
    root = _release_with_meshes(tmp_path, face_model)
    out = tmp_path / "table3.md"
    rows = table3_command.run(_cfg([f"root={root}", "num=4", "models=[linear_id,linear_id_exp]", "batch_size=4",
                                    "max_iter=15", f"out={out}"]))
    by = {r["method"]: r for r in rows}
    assert list(by) == ["linear_id", "linear_id_exp"] and all(r["images"] == 4 for r in rows)
    # the faces are in the identity + expression span: that model lands on the landmarks and the mesh,
    # the identity-only model cannot follow the expressions
    assert by["linear_id_exp"]["mean_px"] < 0.5 < by["linear_id"]["mean_px"]
    assert by["linear_id_exp"]["vertex_rmse_pct_diag"] < by["linear_id"]["vertex_rmse_pct_diag"]
    table = out.read_text()
    assert table.startswith("| method | images |") and table.count("\n| linear_id") == 2


def test_table3_help_lists_the_options(monkeypatch, capsys):
    GlobalHydra.instance().clear()
    monkeypatch.setattr(sys, "argv", ["table3", "--help"])
    try:
        table3_command.main()
    except SystemExit:  # Hydra exits after printing the help
        pass
    text = capsys.readouterr().out
    for line in ("root: ???", "num: 40", "split: test", "batch_size: 8", "max_iter: 20", "network: null", "out: null",
                 "- linear_id_exp"):
        assert line in text
