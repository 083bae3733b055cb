"""The eye-corner contour convention: which vertices points 0-2 / 14-16 move to, on a toy grid and the built-in template."""

import dataclasses

import numpy as np
import pytest

from cariface.assets.conventions import eye_corner_contour, with_contour_top
from tests.synth.conftest import N_THETA, toy_face_model

TOP = (0, 1, 2, 14, 15, 16)


def _toy_with_grid():
    """The toy face model with its grid rows, and its outer eye corners 4 rows above the contour top
    (on the toy they share a row, as nothing would move)."""
    fm = toy_face_model()
    t = fm.template
    n = t.num_vertices
    rc = np.stack([np.arange(n) // N_THETA, np.arange(n) % N_THETA - N_THETA // 2], axis=1)
    lm = t.landmarks.copy()
    lm[36] += 4 * N_THETA
    lm[45] = t.mirror[lm[36]]
    tpl = dataclasses.replace(t, landmarks=lm, extras={**t.extras, "grid_rc": rc})
    return dataclasses.replace(fm, template=tpl)


def _check_convention(old, new):
    rc = new.extras["grid_rc"]
    rows, cols = rc[:, 0], rc[:, 1]
    lm, cand = new.landmarks, new.contour_candidates
    r0, r3 = rows[old.landmarks[36]], rows[old.landmarks[3]]
    assert rows[lm[0]] == r0
    assert rows[lm[1]] == round(r0 + (r3 - r0) / 3) and rows[lm[2]] == round(r0 + 2 * (r3 - r0) / 3)
    for j in (0, 1, 2):
        assert lm[16 - j] == new.mirror[lm[j]]
        assert np.sign(cols[lm[j]]) == np.sign(cols[old.landmarks[j]])
    for j in TOP:
        row = cand[j]
        assert lm[j] in row and (rows[row] == rows[lm[j]]).all()
        assert (np.diff(np.abs(cols[row])) < 0).all()  # back (outermost) -> front
    keep = [k for k in range(68) if k not in TOP]
    np.testing.assert_array_equal(lm[keep], old.landmarks[keep])
    keep_rows = [k for k in range(17) if k not in TOP]
    np.testing.assert_array_equal(cand[keep_rows], old.contour_candidates[keep_rows])
    assert cand.shape == old.contour_candidates.shape


def test_toy_grid_rows_and_mirror():
    fm = _toy_with_grid()
    new = eye_corner_contour(fm.template)
    _check_convention(fm.template, new)
    assert new.name == "toy+eye_corner"
    assert eye_corner_contour(new) is new  # applied once
    np.testing.assert_array_equal(new.vertices, fm.template.vertices)


def test_modes_and_errors():
    fm = _toy_with_grid()
    assert with_contour_top(fm, "template") is fm
    moved = with_contour_top(fm, "eye_corner")
    assert moved.template.name.endswith("+eye_corner") and moved.id_basis is fm.id_basis
    with pytest.raises(ValueError, match="contour_top must be one of"):
        with_contour_top(fm, "chin")
    with pytest.raises(ValueError, match="grid rows"):
        eye_corner_contour(toy_face_model().template)  # no extras["grid_rc"]


def test_builtin_template_contour_starts_at_the_eye_corners(face_model):
    old = face_model.template
    new = eye_corner_contour(old)
    _check_convention(old, new)
    v, rows = new.vertices, new.extras["grid_rc"][:, 0]
    step = np.median(np.diff([v[rows == r, 1].mean() for r in np.unique(rows)]))  # grid row height
    # point 0 at the outer eye corner's height (it was about 3 grid rows lower) ...
    assert abs(v[new.landmarks[0], 1] - v[old.landmarks[36], 1]) < 0.51 * step
    assert v[old.landmarks[0], 1] < v[new.landmarks[0], 1] - 2 * step
    # ... and 0, 1, 2, 3 evenly spaced in height (within a row)
    assert np.ptp(np.diff(v[new.landmarks[:4], 1])) < 1.01 * step
