"""Reference set of the parametric model: meshes from arrays / files / the face model, DR cache."""

from __future__ import annotations

import numpy as np
import pytest
import torch
import trimesh

from cariface.assets import FaceModel
from cariface import space
from cariface.geometry import DeformationModel, Template
from cariface.space.reference_set import (
    builtin_reference_meshes,
    builtin_reference_set,
    load_vertices,
    reference_set_from_meshes,
)
from tests.conftest import cap_mesh
from tests.space.test_reference_weights import smooth_deformations


@pytest.fixture(scope="module")
def cap():
    v, f = cap_mesh(10)
    tpl = Template(vertices=v, faces=f, name="cap10")
    return tpl, DeformationModel(tpl), smooth_deformations(v, 4, seed=7)


def test_files_and_arrays_give_the_same_reference_set(cap, tmp_path):
    tpl, dm, meshes = cap
    paths = []
    for k, m in enumerate(meshes):
        if k % 2:
            p = tmp_path / f"m{k}.npy"
            np.save(p, m.T)  # the release's (3, V) layout
        else:
            p = tmp_path / f"m{k}.obj"
            trimesh.Trimesh(m, tpl.faces, process=False).export(p)
        paths.append(p)
    from_files = reference_set_from_meshes(paths, tpl, dm=dm, cache=False)
    from_arrays = reference_set_from_meshes(meshes, tpl, dm=dm, cache=False)
    assert from_files.names == ["m0", "m1", "m2", "m3"]
    assert from_arrays.dr.shape == (4, tpl.num_vertices, 9)
    np.testing.assert_allclose(from_files.dr, from_arrays.dr, atol=1e-5)  # obj text keeps ~8 digits
    np.testing.assert_allclose(from_arrays.dr, dm.encode(torch.as_tensor(meshes)).numpy(), atol=1e-12)


def test_reference_cache_is_reused_and_keyed_by_content(cap, tmp_path):
    tpl, dm, meshes = cap
    first = reference_set_from_meshes(meshes, tpl, dm=dm, cache_dir=tmp_path)
    files = list(tmp_path.glob("refset_*.npz"))
    assert first.source is None and len(files) == 1
    mtime = files[0].stat().st_mtime_ns
    second = reference_set_from_meshes(meshes, tpl, dm=dm, cache_dir=tmp_path)
    assert second.source == files[0] and files[0].stat().st_mtime_ns == mtime
    np.testing.assert_array_equal(second.dr, first.dr)
    changed = meshes.copy()
    changed[0, 0, 0] += 1e-3
    third = reference_set_from_meshes(changed, tpl, dm=dm, cache_dir=tmp_path)
    assert third.source is None and third.key != first.key and len(list(tmp_path.glob("refset_*.npz"))) == 2


def test_builtin_reference_meshes_push_each_direction_both_ways(cap, tmp_path, monkeypatch):
    tpl, dm, _ = cap
    rng = np.random.default_rng(0)
    nv = tpl.num_vertices
    fm = FaceModel(
        template=tpl,
        id_basis=0.05 * rng.standard_normal((3, nv, 3)),
        id_std=np.array([1.0, 0.5, 0.25]),
        exp_basis=0.05 * rng.standard_normal((2, nv, 3)),
        exp_std=np.array([1.0, 2.0]),
    )
    verts, names, t = builtin_reference_meshes(fm, sigma=3.0, exp_sigma=2.0, num_random=2)
    assert verts.shape == (2 * 3 + 2 * 2 + 2, nv, 3) and len(names) == 12 and t is tpl
    np.testing.assert_allclose(verts[3], tpl.vertices - 3.0 * 0.5 * fm.id_basis[1])
    np.testing.assert_allclose(verts[8], tpl.vertices + 2.0 * 2.0 * fm.exp_basis[1])
    assert names[3] == "id01-3.0" and names[8] == "exp01+2.0"
    monkeypatch.setenv("CARIFACE_CACHE", str(tmp_path))
    ref = builtin_reference_set(fm, dm=dm)
    assert ref.num_meshes == 10 and ref.source is None
    assert len(list((tmp_path / "reference_sets").glob("refset_*.npz"))) == 1
    assert builtin_reference_set(fm, dm=dm).source is not None


def test_load_vertices_rejects_bad_input(tmp_path):
    with pytest.raises(FileNotFoundError, match="missing.npy"):
        load_vertices(tmp_path / "missing.npy", 5)
    np.save(tmp_path / "wrong.npy", np.zeros((4, 3)))
    with pytest.raises(ValueError, match=r"wrong.npy.*\(5, 3\)"):
        load_vertices(tmp_path / "wrong.npy", 5)
    (tmp_path / "mesh.ply").write_text("ply")
    with pytest.raises(ValueError, match="suffix"):
        load_vertices(tmp_path / "mesh.ply", 5)
    (tmp_path / "bad.npy").write_bytes(b"not numpy")
    with pytest.raises(ValueError, match="bad.npy"):
        load_vertices(tmp_path / "bad.npy", 5)
    np.testing.assert_array_equal(load_vertices(np.arange(15.0).reshape(3, 5), 5), np.arange(15.0).reshape(3, 5).T)


def test_space_facade_exports():
    for name in ("DRPCA", "fit_meshes", "builtin_reference_set", "load_or_build_pca", "drpca_representation"):
        assert hasattr(space, name)


@pytest.mark.slow
def test_builtin_reference_set_on_the_face_model(tmp_path):
    from cariface.assets import FaceModelUnavailableError, load_face_model

    try:
        fm = load_face_model()
    except FaceModelUnavailableError as err:
        pytest.skip(str(err))
    ref = builtin_reference_set(fm, cache_dir=tmp_path)
    assert ref.dr.shape == (100, fm.num_vertices, 9) and np.isfinite(ref.dr).all()
