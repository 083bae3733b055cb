"""benchmarks/mesh_fit_synthetic.py: its inner 3D landmark error, the real 3D score's synthetic twin."""

import importlib.util
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

SCRIPT = Path(__file__).resolve().parents[2] / "benchmarks" / "mesh_fit_synthetic.py"


@pytest.fixture(scope="module")
def bench():
    spec = importlib.util.spec_from_file_location("mesh_fit_synthetic", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _face(rng):
    """A (100, 3) point set whose first 68 rows (in a shuffled order) are the landmarks."""
    return rng.normal(size=(100, 3)), rng.permutation(100)[:68]


def test_a_similar_copy_scores_zero(bench):
    rng = np.random.default_rng(0)
    truth, ids = _face(rng)
    rot = Rotation.from_euler("xyz", [20, -35, 10], degrees=True).as_matrix()
    copy = 2.5 * truth @ rot.T + np.array([1.0, -2.0, 0.5])
    assert bench._inner_landmark_error(copy, truth, ids) == pytest.approx(0.0, abs=1e-12)


def test_it_is_the_real_scores_lm3d_with_the_true_mesh_as_reference(bench):
    """Same figure as :func:`cariface.eval.mesh3d.score_mesh` (hand-checked in tests/eval) gives."""
    from cariface.eval.mesh3d import MeshReference, score_mesh

    rng = np.random.default_rng(1)
    truth, ids = _face(rng)
    pred = 0.7 * truth + 0.05 * rng.normal(size=truth.shape)
    faces = np.array([[0, 1, 2], [1, 2, 3]])
    ref = MeshReference("synthetic", truth, faces, ids, np.zeros(len(truth), dtype=bool))
    got = bench._inner_landmark_error(pred, truth, ids)
    assert got > 0.01
    assert got == pytest.approx(score_mesh(pred, faces, ids, ref).lm3d, rel=1e-9)
    # units: the truth's eye-corner distance, so scaling both leaves it
    assert bench._inner_landmark_error(3 * pred, 3 * truth, ids) == pytest.approx(got, rel=1e-9)
