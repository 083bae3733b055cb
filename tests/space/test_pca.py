"""DR PCA: exact reconstruction at full rank, variance ratios, the content-keyed cache, the baseline."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from cariface.geometry import DeformationModel, Template
from cariface.space import pca as pca_mod
from cariface.space.pca import DRPCA, dataset_vertex_files, drpca_representation, load_or_build_pca
from cariface.space.reference_set import reference_set_from_meshes
from tests.conftest import cap_mesh
from tests.space.test_reference_weights import smooth_deformations


def low_rank_drs(n: int = 12, nv: int = 30, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return rng.standard_normal((n, nv, 9)) * np.linspace(2.0, 0.1, 9)


@pytest.fixture(scope="module")
def cap():
    v, f = cap_mesh(10)
    tpl = Template(vertices=v, faces=f, name="cap10")
    return tpl, DeformationModel(tpl), smooth_deformations(v, 7, seed=11)


def write_dataset(root, meshes):
    (root / "vertices").mkdir(parents=True)
    lines = []
    for k, m in enumerate(meshes):
        np.save(root / "vertices" / f"{k:06d}.npy", (m - m.mean(0)).T)
        lines.append(f"vertices/{k:06d}.npy")
    (root / "train_vertex.txt").write_text("\n".join(lines) + "\n")


def test_full_rank_reproduces_the_training_drs():
    dr = low_rank_drs()
    pca = DRPCA().fit(dr)
    assert pca.n_components == 11  # N - 1 for N = 12 generic samples
    np.testing.assert_allclose(pca.explained_variance_ratio.sum(), 1.0, atol=1e-12)
    assert np.all(np.diff(pca.explained_variance) <= 0)
    np.testing.assert_allclose(pca.components @ pca.components.T, np.eye(11), atol=1e-12)
    np.testing.assert_allclose(pca.project(dr), dr, atol=1e-10)
    coef = pca.transform(dr)
    np.testing.assert_allclose(coef.var(0, ddof=1), pca.explained_variance, rtol=1e-10)
    assert pca.n_components_for(0.95) <= 11 and pca.n_components_for(1.0) == 11


def test_torch_and_numpy_paths_agree():
    dr = low_rank_drs()
    pca = DRPCA(5).fit(torch.as_tensor(dr))
    coef_t = pca.transform(torch.as_tensor(dr, dtype=torch.float32))
    assert coef_t.dtype == torch.float32 and coef_t.shape == (12, 5)
    np.testing.assert_allclose(coef_t.numpy(), pca.transform(dr), rtol=1e-4, atol=1e-4)
    back = pca.inverse_transform(coef_t[:, :3].double())
    np.testing.assert_allclose(back.numpy(), pca.inverse_transform(pca.transform(dr)[:, :3]), atol=1e-5)
    assert pca.explained_variance_ratio.sum() < 1.0


def test_gram_route_matches_svd(monkeypatch):
    dr = low_rank_drs(20, 8)
    ref = DRPCA(10).fit(dr)
    monkeypatch.setattr(pca_mod, "_SVD_MAX_SAMPLES", 0)
    gram = DRPCA(10).fit(dr)
    np.testing.assert_allclose(gram.explained_variance, ref.explained_variance, rtol=1e-9)
    np.testing.assert_allclose(gram.components, ref.components, atol=1e-8)


def test_fewer_samples_than_components_warns_and_returns_fewer():
    with pytest.warns(UserWarning, match="requested"):
        pca = DRPCA(500).fit(low_rank_drs(6))
    assert pca.n_components == 5 and pca.components.shape == (5, 270)


def test_save_load_round_trip(tmp_path):
    pca = DRPCA(4).fit(low_rank_drs())
    pca.meta = {"source": "encoded"}
    path = pca.save(tmp_path / "p.npz")
    back = DRPCA.load(path)
    assert back.n_components == 4 and back.meta == {"source": "encoded"} and back.source == path
    for name in ("mean", "components", "explained_variance", "explained_variance_ratio"):
        np.testing.assert_array_equal(getattr(back, name), getattr(pca, name))
    with pytest.raises(ValueError, match="NaN"):
        DRPCA().fit(np.full((3, 2, 9), np.nan))
    with pytest.raises(ValueError, match=r"\(N, V, 9\)"):
        DRPCA().fit(np.zeros((3, 2, 8)))


def test_dataset_pca_is_cached_by_content(cap, tmp_path):
    tpl, dm, meshes = cap
    root = tmp_path / "ds"
    write_dataset(root, meshes)
    first = load_or_build_pca(root, tpl, n_components=3, dm=dm)
    cached = list((root / "cache").glob("pca_*.npz"))
    assert first.source is None and len(cached) == 1 and first.n_components == 3
    mtime = cached[0].stat().st_mtime_ns
    second = load_or_build_pca(root, tpl, n_components=3, dm=dm)
    assert second.source == cached[0] and cached[0].stat().st_mtime_ns == mtime
    np.testing.assert_array_equal(second.components, first.components)
    # The basis is that of the encoded training meshes.
    direct = DRPCA(3).fit(dm.encode(torch.as_tensor(meshes)))
    np.testing.assert_allclose(np.abs(first.components), np.abs(direct.components), atol=1e-8)
    # Another file content -> another key.
    np.save(root / "vertices" / "000000.npy", (meshes[0] * 1.01).T)
    third = load_or_build_pca(root, tpl, n_components=3, dm=dm)
    assert third.source is None and len(list((root / "cache").glob("pca_*.npz"))) == 2


def test_fitted_source_and_drpca_representation(cap, tmp_path):
    tpl, dm, meshes = cap
    ref = reference_set_from_meshes(meshes[:4], tpl, dm=dm, cache=False)
    with pytest.warns(UserWarning, match="pads"):
        pca = load_or_build_pca(list(meshes), tpl, n_components=50, source="fitted", reference=ref, dm=dm,
                                cache_dir=tmp_path)
    assert pca.n_components == 6 and pca.meta["source"] == "fitted"
    assert list(tmp_path.glob("fitted_*/chunk_00000.npz"))  # finished fits are kept (resumable)
    # The basis holds the fitted DRs of the training meshes: full rank reproduces them.
    fitted_dr = torch.as_tensor(np.load(next(tmp_path.glob("fitted_*/chunk_00000.npz")))["dr"])
    torch.testing.assert_close(pca.project(fitted_dr), fitted_dr, rtol=0, atol=1e-9)
    full = drpca_representation(pca, dm, meshes[:2], n_components=pca.n_components)
    one = drpca_representation(pca, dm, meshes[:2], n_components=1)
    assert one.shape == (2, tpl.num_vertices, 3)
    target = torch.as_tensor(meshes[:2] - meshes[:2].mean(1, keepdims=True))
    assert (full - target).norm() < (one - target).norm()
    assert fitted_dr.shape == (7, tpl.num_vertices, 9)
    # Another n_components reuses the finished fits (same chunk file, untouched).
    chunk = next(tmp_path.glob("fitted_*/chunk_00000.npz"))
    mtime = chunk.stat().st_mtime_ns
    again = load_or_build_pca(list(meshes), tpl, n_components=3, source="fitted", reference=ref, dm=dm,
                              cache_dir=tmp_path)
    assert again.n_components == 3 and chunk.stat().st_mtime_ns == mtime
    np.testing.assert_allclose(np.abs(again.components), np.abs(pca.components[:3]), atol=1e-8)


def test_bad_dataset_inputs(cap, tmp_path):
    tpl, dm, meshes = cap
    with pytest.raises(FileNotFoundError, match="train_vertex.txt"):
        dataset_vertex_files(tmp_path)
    (tmp_path / "train_vertex.txt").write_text("vertices/nope.npy\n")
    with pytest.raises(FileNotFoundError, match="nope.npy"):
        load_or_build_pca(tmp_path, tpl, dm=dm)
    with pytest.raises(ValueError, match="source"):
        load_or_build_pca(list(meshes), tpl, source="pca", dm=dm)
    with pytest.raises(FileNotFoundError, match="does not exist"):
        load_or_build_pca(tmp_path / "absent", tpl, dm=dm)
