"""Template readers/writers and mesh validation (cariface.geometry.template)."""

from __future__ import annotations


import numpy as np
import pytest

from tests.conftest import reference_dir
from cariface.geometry.template import (
    Template,
    read_template,
    read_obj,
    validate_mesh,
    write_obj,
    write_template_folder,
)




REFERENCE = reference_dir()


def grid_mesh(n: int = 5, hole: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """An n x n vertex grid in the z = 0 plane, triangulated counter-clockwise seen from +z."""
    xs, ys = np.meshgrid(np.arange(n, dtype=float), np.arange(n, dtype=float))
    v = np.stack([xs.ravel(), ys.ravel(), np.zeros(n * n)], axis=1)
    faces = []
    for r in range(n - 1):
        for c in range(n - 1):
            if hole and r == n // 2 - 1 and c == n // 2 - 1:
                continue
            a, b, d, e = r * n + c, r * n + c + 1, (r + 1) * n + c, (r + 1) * n + c + 1
            faces += [(a, b, e), (a, e, d)]
    return v, np.array(faces, dtype=np.int64)


# --------------------------------------------------------------------------- OBJ


def test_obj_roundtrip_is_bit_exact(tmp_path):
    rng = np.random.default_rng(0)
    v = rng.standard_normal((50, 3)) * np.array([1e-7, 1.0, 1e6])
    v[0] = [0.1, 1 / 3, -2 / 7]
    f = rng.integers(0, 50, size=(30, 3))
    p = write_obj(tmp_path / "m.obj", v, f)
    v2, f2 = read_obj(p)
    assert v2.dtype == np.float64 and f2.dtype == np.int64
    assert np.array_equal(v2, v) and np.array_equal(f2, f)
    assert not list(tmp_path.glob("*.tmp"))  # the temp file was renamed away


def test_write_obj_keeps_each_meshs_triangles(tmp_path):
    """The triangle lines are cached by content: a second mesh with other triangles of the same shape gets its own."""
    rng = np.random.default_rng(1)
    v = rng.standard_normal((20, 3))
    f1 = rng.integers(0, 20, size=(15, 3))
    f2 = f1.copy()
    f2[3] = [19, 0, 7]
    for k, f in enumerate((f1, f2, f1, f2[::-1].copy())):
        _, back = read_obj(write_obj(tmp_path / f"m{k}.obj", v, f))
        assert np.array_equal(back, f)


def test_read_obj_forms_polygons_and_comments(tmp_path):
    text = """# a comment
mtllib x.mtl
o thing
v 0 0 0
v 1 0 0 1.0
v 1 1 0 0.5 0.5 0.5
v 0 1 0
vt 0 0
vn 0 0 1
g group
f 1/1/1 2/1/1 3/1/1   # trailing comment
f 1//1 3//1 4//1
f -4 -3 -2 -1
s off
"""
    p = tmp_path / "forms.obj"
    p.write_text(text)
    v, f = read_obj(p)
    assert v.shape == (4, 3)
    # the quad 'f -4 -3 -2 -1' is fan-triangulated into (0,1,2), (0,2,3)
    assert f.tolist() == [[0, 1, 2], [0, 2, 3], [0, 1, 2], [0, 2, 3]]


@pytest.mark.parametrize(
    "body, needle",
    [
        ("v 0 0\n", ":1: vertex needs 3"),
        ("v 0 0 zero\n", ":1: vertex coordinates are not numbers"),
        ("v 0 0 0\nv nan 0 0\n", ":2: vertex has a non-finite"),
        ("v 0 0 0\nv inf 0 0\n", ":2: vertex has a non-finite"),
        ("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2\n", ":4: face needs at least 3"),
        ("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 0 1 2\n", ":4: face index 0"),
        ("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 x\n", ":4: bad face index"),
        ("v 0 0 0\nv 1 0 0\nv 0 1 0\nf -5 1 2\n", ":4: face index -5"),
        ("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 4\n", "refers to vertex 4"),
        ("# nothing\n", "has no vertices"),
    ],
)
def test_read_obj_rejects_malformed(tmp_path, body, needle):
    p = tmp_path / "bad.obj"
    p.write_text(body)
    with pytest.raises(ValueError) as e:
        read_obj(p)
    assert str(p) in str(e.value) and needle in str(e.value)


def test_read_obj_missing_file(tmp_path):
    with pytest.raises(FileNotFoundError, match="nope.obj"):
        read_obj(tmp_path / "nope.obj")


def test_write_obj_rejects_bad_input(tmp_path):
    v, f = grid_mesh(3)
    with pytest.raises(ValueError, match=r"\(V, 3\)"):
        write_obj(tmp_path / "a.obj", v[:, :2], f)
    with pytest.raises(ValueError, match="NaN"):
        write_obj(tmp_path / "a.obj", np.full_like(v, np.nan), f)
    with pytest.raises(ValueError, match="vertex ids must lie"):
        write_obj(tmp_path / "a.obj", v, f + 100)
    assert not (tmp_path / "a.obj").exists()


# --------------------------------------------------------------------------- validation


def test_validate_reports_components_and_boundaries():
    v, f = grid_mesh(5)
    rep = validate_mesh(v, f, "grid")
    assert rep.num_vertices == 25 and rep.num_faces == 32
    assert rep.components == 1 and rep.boundary_loops == (16,) and rep.unreferenced_vertices == 0
    v2, f2 = grid_mesh(6, hole=True)
    assert validate_mesh(v2, f2, "holed").boundary_loops == (20, 4)
    # two disjoint copies + an unreferenced vertex
    both_v = np.concatenate([v, v + [10, 0, 0], [[0, 0, 5]]])
    rep = validate_mesh(both_v, np.concatenate([f, f + 25]), "two")
    assert rep.components == 2 and rep.boundary_loops == (16, 16) and rep.unreferenced_vertices == 1


def test_validate_accepts_clockwise_if_consistent():
    v, f = grid_mesh(4)
    assert validate_mesh(v, f[:, ::-1], "cw").components == 1


def test_validate_rejections():
    v, f = grid_mesh(4)
    cases = []
    cases.append(((v[:, :2], f), r"\(V, 3\)"))
    cases.append(((v, f[:, :2]), r"\(F, 3\)"))
    cases.append(((v, f.astype(float)), "integer"))
    vn = v.copy()
    vn[3, 1] = np.nan
    cases.append(((vn, f), "vertex 3 is not finite"))
    cases.append(((v, np.concatenate([f, [[0, 1, 99]]])), r"must lie in \[0, 16\)"))
    cases.append(((v, np.concatenate([f, [[0, 0, 5]]])), "repeats a vertex"))
    vz = np.concatenate([v, [[0.5, 0, 0]]])  # on the edge 0-1: a zero-area triangle
    cases.append(((vz, np.concatenate([f, [[0, 16, 1]]])), "zero area"))
    # a third triangle on the interior edge (0, 5): non-manifold
    vx = np.concatenate([v, [[0.5, 0.5, 1.0]]])
    cases.append(((vx, np.concatenate([f, [[0, 5, 16]]])), "non-manifold edge"))
    ff = f.copy()
    ff[0] = ff[0, ::-1]  # one flipped triangle
    cases.append(((v, ff), "inconsistent orientation"))
    for (vv, fv), msg in cases:
        with pytest.raises(ValueError, match=msg) as e:
            validate_mesh(vv, fv, "mymesh")
        assert "mymesh" in str(e.value)


def test_validate_rejects_bowtie_vertex():
    # two triangles sharing only vertex 0
    v = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [-1, 0, 0], [-1, -1, 0]], float)
    f = np.array([[0, 1, 2], [0, 3, 4]])
    with pytest.raises(ValueError, match="touch at vertex 0"):
        validate_mesh(v, f, "bowtie")


# --------------------------------------------------------------------------- Template + folders


def _template(n: int = 9) -> Template:
    v, f = grid_mesh(n)
    nv = len(v)
    rng = np.random.default_rng(1)
    lm = rng.choice(nv, 68, replace=False)
    cc = rng.integers(0, nv, size=(17, 5))
    mirror = (np.arange(nv) // n) * n + (n - 1 - np.arange(nv) % n)  # x -> n-1-x
    return Template(v, f, lm, cc, mirror, name="tpl")


def test_template_post_init_checks():
    v, f = grid_mesh(3)
    with pytest.raises(ValueError, match="vertices"):
        Template(v[:, :2], f)
    with pytest.raises(ValueError, match="faces"):
        Template(v, f + 100)
    with pytest.raises(ValueError, match="mirror"):
        Template(v, f, mirror=np.arange(3))
    with pytest.raises(ValueError, match="landmarks"):
        Template(v, f, landmarks=np.array([0, 99]))
    t = Template(v.astype(np.float32), f.astype(np.int32))
    assert t.vertices.dtype == np.float64 and t.faces.dtype == np.int64


def test_template_folder_roundtrip(tmp_path):
    tpl = _template()
    out = write_template_folder(tpl, tmp_path / "tpl")
    assert sorted(p.name for p in out.iterdir()) == ["best_68.txt", "mean_face.obj", "mirror.txt", "parallel.txt"]
    back = read_template(out)
    assert back == tpl
    # the .obj path form finds the same id files
    assert read_template(out / "mean_face.obj") == tpl
    assert (out / "best_68.txt").read_text().splitlines()[:2] == [str(i) for i in tpl.landmarks[:2]]


def test_folder_with_only_mesh(tmp_path):
    v, f = grid_mesh(4)
    write_obj(tmp_path / "mean_face.obj", v, f)
    t = read_template(tmp_path)
    assert t.landmarks is None and t.contour_candidates is None and t.mirror is None
    assert np.array_equal(t.vertices, v)


@pytest.mark.parametrize(
    "fname, content, needle",
    [
        ("best_68.txt", "\n".join(map(str, range(67))), "expected 68 landmark"),
        ("best_68.txt", "\n".join(map(str, range(67))) + "\n5000", "must lie in"),
        ("best_68.txt", "\n".join(map(str, range(67))) + "\nfive", "expected integer"),
        ("parallel.txt", "0 1 2\n" * 16, "expected 17 rows"),
        ("parallel.txt", "0 1 2\n" * 16 + "0 1\n", "same number of ids"),
        ("parallel.txt", "0 1 2\n" * 16 + "0 1 500\n", "must lie in"),
        ("mirror.txt", "0\n1\n", "expected 81 mirror ids"),
        ("mirror.txt", "\n".join(["1"] * 81), "involution"),
    ],
)
def test_bad_id_files_name_the_file(tmp_path, fname, content, needle):
    write_template_folder(_template(), tmp_path)
    (tmp_path / fname).write_text(content)
    with pytest.raises(ValueError) as e:
        read_template(tmp_path)
    assert fname in str(e.value) and needle in str(e.value)


def test_load_template_bad_specs(tmp_path):
    with pytest.raises(FileNotFoundError, match="mean_face.obj"):
        read_template(tmp_path)
    with pytest.raises(FileNotFoundError, match="neither"):
        read_template(tmp_path / "missing")
    (tmp_path / "x.txt").write_text("hi")
    with pytest.raises(ValueError, match="expected a folder"):
        read_template(tmp_path / "x.txt")
    # a mesh with an inconsistent triangle is rejected with the file named
    v, f = grid_mesh(4)
    f[0] = f[0, ::-1]
    write_obj(tmp_path / "mean_face.obj", v, f)
    with pytest.raises(ValueError, match="mean_face.obj.*inconsistent"):
        read_template(tmp_path)


@pytest.mark.skipif(not (REFERENCE / "mean_face.obj").is_file(), reason="shared reference files absent")
def test_reference_caricatureface_template():
    t = read_template(REFERENCE)
    assert t.num_vertices == 6144 and t.num_faces == 12004
    assert t.contour_candidates.shape == (17, 4) and t.landmarks is None and t.mirror is None
    rep = t.validate()
    assert rep.components == 1 and rep.boundary_loops == (152, 68, 34, 34)
    # outward (counter-clockwise seen from +z): most normals point away from a point behind the face
    v, f = t.vertices, t.faces
    n = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    c = v[f].mean(axis=1) - np.array([0.0, 0.0, -0.5])
    assert ((n * c).sum(axis=1) > 0).mean() > 0.85 and n[:, 2].sum() > 0
    assert abs(np.sqrt((v**2).sum(1).mean()) - 0.52) < 0.01
    # rows of parallel.txt: left rows (0..7) lie at x < 0 and right rows (9..16) at x > 0
    cc = t.contour_candidates
    assert (v[cc[:8], 0] < 0).all() and (v[cc[9:], 0] > 0).all()
    # the sample reconstruction in the release's (3, V) format fits this template
    s = np.load(REFERENCE / "sample_vertices.npy")
    assert s.shape == (3, t.num_vertices)
