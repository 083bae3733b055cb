"""The 3D score against reference meshes (cariface.eval.mesh3d): known transforms, hand-computed errors, bad folders."""

from __future__ import annotations

import numpy as np
import pytest

ABSENT = (10, 65, 66, 67)  # the landmarks the Alive front part lacks


def _rotation(rotvec) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    return Rotation.from_rotvec(rotvec).as_matrix()


def write_reference_folder(folder, template, meshes: dict, drop=ABSENT, seed: int = 0):
    """An Alive-like reference folder: ``NAME.obj`` per entry of ``meshes`` ((V, 3) on the template's
    topology, the "full head"), the front part being every vertex but the landmark vertices of ``drop``,
    in a shuffled order; ``landmark_index.txt`` the template's landmarks. Returns (folder, front-part ids)."""
    from cariface.geometry.template import write_obj

    folder.mkdir(parents=True, exist_ok=True)
    lm = np.asarray(template.landmarks)
    keep = np.setdiff1d(np.arange(template.num_vertices), lm[list(drop)])
    front = np.random.default_rng(seed).permutation(keep)
    new = np.full(template.num_vertices, -1)
    new[front] = np.arange(len(front))
    faces = np.asarray(template.faces)
    faces = new[faces[(new[faces] >= 0).all(axis=1)]]
    for name, v in meshes.items():
        write_obj(folder / f"{name}.obj", np.asarray(v)[front], faces)
    (folder / "landmark_index.txt").write_text("".join(f"{i}\n" for i in lm))
    (folder / "front_part_v_new.txt").write_text("# line i: full-head id of vertex i\r\n"
                                                 + "".join(f"{i}\r\n" for i in front))
    return folder, front


def _reference(vertices, template, drop=ABSENT, name="ref"):
    """A MeshReference on the template's topology (every vertex kept), landmarks ``drop`` absent."""
    from cariface.eval.mesh3d import MeshReference, face_region

    ids = np.asarray(template.landmarks).copy()
    ids[list(drop)] = -1
    v = np.asarray(vertices, dtype=np.float64)
    return MeshReference(name, v, np.asarray(template.faces), ids, face_region(v, ids))


def test_a_reference_under_a_known_similarity_scores_zero_and_the_fit_recovers_it():
    from cariface.eval.mesh3d import align_to_reference, score_mesh
    from cariface.utils.testing import tiny_template

    tpl = tiny_template()
    R, s, t = _rotation([0.3, -0.5, 0.2]), 1.7, np.array([0.4, -1.0, 2.5])
    ref = _reference(s * tpl.vertices @ R.T + t, tpl)
    _, sim = align_to_reference(tpl.vertices, tpl.landmarks, ref)
    assert sim.scale == pytest.approx(s, rel=1e-9)
    np.testing.assert_allclose(sim.rotation, R, atol=1e-9)
    np.testing.assert_allclose(sim.translation, t, atol=1e-9)
    assert np.linalg.det(sim.rotation) == pytest.approx(1.0)
    score = score_mesh(tpl.vertices, tpl.faces, tpl.landmarks, ref)
    assert score.lm3d == pytest.approx(0, abs=1e-9) and score.lm3d_all == pytest.approx(0, abs=1e-9)
    assert score.surface == pytest.approx(0, abs=1e-9) and score.num_region > 50
    assert (score.num_inner, score.num_all) == (48, 64)


def test_a_perturbation_the_fit_cannot_absorb_gives_the_hand_computed_errors():
    """Reference landmarks moved along one direction by c_i with sum c_i = 0 and sum c_i x_i = 0 (x: our inner
    landmarks, centred): no similarity can take any of it up, so the fit is the unperturbed one and the error
    of landmark i is |c_i|, in units of the (perturbed) reference's eye-corner distance."""
    from cariface.eval.mesh3d import INNER, score_mesh
    from cariface.utils.testing import tiny_template

    tpl = tiny_template()
    R, s, t = _rotation([-0.2, 0.4, 0.1]), 0.8, np.array([1.0, 2.0, -0.5])
    ref_v = s * tpl.vertices @ R.T + t
    inner = np.array([k for k in INNER if k not in ABSENT])
    x = tpl.vertices[tpl.landmarks[inner]]
    basis = np.c_[np.ones(len(inner)), x - x.mean(0)]  # the directions a similarity's fit would use
    c = np.random.default_rng(1).normal(0, 0.03, len(inner))
    c -= basis @ np.linalg.lstsq(basis, c, rcond=None)[0]
    n = np.array([0.6, 0.0, 0.8])
    ref_v[tpl.landmarks[inner]] += c[:, None] * n
    # two contour landmarks moved too: out of the fit, in lm3d_all only
    ref_v[tpl.landmarks[[0, 16]]] += np.array([0.0, 0.0, 0.05])
    ref = _reference(ref_v, tpl)
    unit = np.linalg.norm(ref_v[tpl.landmarks[36]] - ref_v[tpl.landmarks[45]])
    score = score_mesh(tpl.vertices, tpl.faces, tpl.landmarks, ref)
    assert score.lm3d == pytest.approx(np.abs(c).mean() / unit, rel=1e-7)
    assert score.lm3d_all == pytest.approx((np.abs(c).sum() + 2 * 0.05) / 64 / unit, rel=1e-7)
    assert score.scale == pytest.approx(s, rel=1e-7)


def test_the_fit_is_a_proper_rotation_a_mirror_image_does_not_fit():
    from cariface.eval.mesh3d import fit_similarity
    from cariface.utils.testing import tiny_template

    src = tiny_template().landmark_vertices[17:]
    mirrored = src * np.array([-1.0, 1.0, 1.0])
    sim = fit_similarity(src, mirrored)
    assert np.linalg.det(sim.rotation) == pytest.approx(1.0)
    # a reflection would fit exactly; the proper rotation leaves the face's asymmetric depth (xy term) as error
    assert np.linalg.norm(sim.apply(src) - mirrored, axis=1).mean() > 0.01
    with pytest.raises(ValueError, match="one line"):
        fit_similarity(np.c_[np.arange(5.0), np.zeros(5), np.zeros(5)], np.random.default_rng(0).normal(size=(5, 3)))


def test_surface_distance_is_zero_on_itself_d_when_pushed_along_the_normals_and_exact():
    import trimesh

    from cariface.eval.mesh3d import point_to_surface_distance
    from cariface.utils.testing import tiny_template

    tpl = tiny_template(25)
    v, f = np.asarray(tpl.vertices), np.asarray(tpl.faces)
    assert np.abs(point_to_surface_distance(v, v, f)).max() < 1e-12
    normals = trimesh.Trimesh(v, f, process=False).vertex_normals
    rows, cols = np.divmod(np.arange(len(v)), 25)
    interior = (rows > 1) & (rows < 23) & (cols > 1) & (cols < 23)
    d = 0.01
    got = point_to_surface_distance(v[interior] + d * normals[interior], v, f)
    assert got.mean() == pytest.approx(d, rel=0.02) and np.abs(got - d).max() < 0.1 * d
    # exact against every triangle, for points near and far (the far ones need the bound's second look)
    pts = np.random.default_rng(0).normal(0, 0.4, (60, 3))
    tri = v[f]
    brute = [np.linalg.norm(trimesh.triangles.closest_point(tri, np.repeat(q[None], len(tri), 0)) - q, axis=1).min()
             for q in pts]
    np.testing.assert_allclose(point_to_surface_distance(pts, v, f, k=4), brute, rtol=1e-10, atol=1e-12)


def test_a_reference_folder_reads_with_the_landmark_map(tmp_path):
    from cariface.eval.mesh3d import read_references
    from cariface.utils.testing import tiny_template

    tpl = tiny_template()
    shapes = {"1": tpl.vertices * 2.0, "7": tpl.vertices + 1.0}
    folder, front = write_reference_folder(tmp_path / "alive", tpl, shapes)
    refs = read_references(folder)
    assert sorted(refs) == ["1", "7"]
    ref = refs["7"]
    assert ref.vertices.shape == (len(front), 3) and not ref.present[list(ABSENT)].any() and ref.present.sum() == 64
    ok = np.flatnonzero(ref.present)
    np.testing.assert_allclose(ref.vertices[ref.landmark_ids[ok]], shapes["7"][tpl.landmarks[ok]], atol=1e-5)
    assert ref.unit == pytest.approx(np.linalg.norm(shapes["7"][tpl.landmarks[36]] - shapes["7"][tpl.landmarks[45]]),
                                     rel=1e-5)
    # the face region: inside the jaw line and below the brows, seen from the front
    xy = ref.vertices[:, :2]
    assert 0 < ref.region.sum() < len(xy)
    assert ref.region[np.argmin(np.linalg.norm(xy - ref.vertices[ref.landmark_ids[30], :2], axis=1))]  # nose tip
    assert not ref.region[np.argmax(xy[:, 1])]  # the top of the forehead


@pytest.mark.parametrize("case, error, match", [
    ("no_landmark_file", FileNotFoundError, "landmark_index.txt"),
    ("short_landmark_file", ValueError, "expected 68 landmark vertex ids, got 67"),
    ("id_out_of_range", ValueError, "out of range"),
    ("not_a_number", ValueError, "front_part_v_new.txt:3: expected one integer"),
    ("front_part_count", ValueError, "front_part_v_new.txt: expected"),
    ("eye_corner_absent", ValueError, "outer eye corners"),
    ("no_mesh", FileNotFoundError, "no .obj mesh"),
])
def test_a_bad_reference_folder_says_which_file_and_what_was_expected(tmp_path, case, error, match):
    from cariface.eval.mesh3d import read_references
    from cariface.utils.testing import tiny_template

    tpl = tiny_template()
    folder, front = write_reference_folder(tmp_path / "alive", tpl, {"1": tpl.vertices},
                                           drop=(*ABSENT, 36) if case == "eye_corner_absent" else ABSENT)
    lm_file, fp_file = folder / "landmark_index.txt", folder / "front_part_v_new.txt"
    if case == "no_landmark_file":
        lm_file.unlink()
    elif case == "short_landmark_file":
        lm_file.write_text("".join(f"{i}\n" for i in tpl.landmarks[:67]))
    elif case == "id_out_of_range":
        lm_file.write_text("".join(f"{i}\n" for i in [*tpl.landmarks[:67], 99999]))
    elif case == "not_a_number":
        fp_file.write_text(fp_file.read_text().replace(f"\n{front[1]}\n", "\nx1\n", 1))
    elif case == "front_part_count":
        fp_file.write_text(fp_file.read_text() + "624\n")
    elif case == "no_mesh":
        (folder / "1.obj").unlink()
    with pytest.raises(error, match=match):
        read_references(folder)


def test_figures_and_table_of_hand_made_scores():
    from cariface.eval.mesh3d import MeshScore, format_mesh_table, mesh_figures

    ours = [MeshScore(0.1, 0.2, 0.05, 1.0, 48, 64, 100), MeshScore(0.3, 0.4, 0.02, 1.0, 48, 64, 100)]
    mean = [MeshScore(0.2, 0.2, 0.04, 1.0, 48, 64, 100), MeshScore(0.2, 0.3, 0.06, 1.0, 48, 64, 100)]
    figs = mesh_figures(ours, mean, "real/", num_skipped=3)
    assert figs["real/mesh_lm3d"] == pytest.approx(0.2) and figs["real/mesh_lm3d_mean_shape"] == pytest.approx(0.2)
    assert figs["real/mesh_lm3d_all"] == pytest.approx(0.3) and figs["real/mesh_surface"] == pytest.approx(0.035)
    assert figs["real/mesh_closer_than_mean"] == 1 and figs["real/mesh_surface_closer_than_mean"] == 1
    assert figs["real/mesh_lm3d_ratio"] == pytest.approx(1.0)
    assert (figs["real/mesh_num_images"], figs["real/mesh_num_skipped"]) == (2, 3)
    table = format_mesh_table(["a", "b"], ours, mean)
    assert "| a | 10.0 | 20.0 | 20.0 | 20.0 | 5.0 | 4.0 | yes |" in table
    assert "| **mean** | 20.0 | 20.0 | 30.0 | 25.0 | 3.5 | 5.0 | 1 / 2 |" in table


def test_the_dev_references_read_and_the_mean_shape_fits_them_unmirrored():
    """The 25 dev meshes (skipped without ../shared): 64 landmarks each, and the template's mean shape, y up and
    z to the viewer like them, fits far better as it is than mirrored (the axes agree; no reflection sneaks in)."""
    from tests.conftest import shared_dir

    folder = shared_dir() / "reference/caricature_data_dev/alive"
    if not folder.is_dir():
        pytest.skip(f"no dev reference meshes at {folder}")
    from cariface.assets import load_template
    from cariface.eval.mesh3d import INNER, fit_similarity, read_references, reference_names, score_mesh

    assert len(reference_names(folder)) == 25
    refs = read_references(folder, ["1", "30"])
    tpl = load_template("bfm")
    for ref in refs.values():
        assert ref.vertices.shape == (5334, 3) and set(np.flatnonzero(~ref.present)) == set(ABSENT)
        score = score_mesh(tpl.vertices, tpl.faces, tpl.landmarks, ref)
        assert 0.01 < score.lm3d < 0.3 and 0.005 < score.surface < 0.2 and score.num_region > 2000
        inner = INNER[ref.present[INNER]]
        ours = tpl.vertices[tpl.landmarks[inner]]
        theirs = ref.vertices[ref.landmark_ids[inner]]
        mirrored = ours * np.array([-1.0, 1.0, 1.0])
        err = np.linalg.norm(fit_similarity(mirrored, theirs).apply(mirrored) - theirs, axis=1).mean() / ref.unit
        assert err > 1.5 * score.lm3d
