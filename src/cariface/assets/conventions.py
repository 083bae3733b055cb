"""Where a template's contour landmarks sit: the label convention of points 0-2 / 14-16.

The built-in template takes its 68 landmark vertices from the BFM's annotation. Its
contour starts (points 0 / 16) about 0.09 inter-ocular distances below the outer eye
corners, while the 300-W / iBUG annotators of real faces and caricatures start the jaw
line at the height of the eye corners, where the ear meets the head, and space the
points evenly along it (docs/sim2real.md, "Label convention or model?"). A model
trained on the built-in labels puts the top of the contour too low on real images,
whatever it reads from them.

``eye_corner`` re-chooses points 0-2 (and their mirrors 16-14) on the template's grid:
point 0 on the row of the outer eye corner (36), points 1 and 2 on the rows a third
and two thirds of the way from there to point 3's row, each the vertex of that row
nearest the old one's column, and rebuilds their silhouette candidate rows. Every
other landmark and candidate row is unchanged. The rule is the annotation
convention, not a fit to any labels.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from cariface.assets.build import row_candidates

CONTOUR_TOPS = ("template", "eye_corner")
_SUFFIX = "+eye_corner"
_TOP = (0, 1, 2)  # image-left side; their mirrors 16, 15, 14 follow


def eye_corner_contour(template):
    """A copy of ``template`` with contour points 0-2 / 14-16 in the eye-corner convention.

    Args:
        template: a Template with 68 ``landmarks``, ``contour_candidates`` (17, K),
            ``mirror`` (V,) and ``extras["grid_rc"]`` (V, 2) grid (row, signed column), as the
            built-in one has.
    Returns:
        the new Template (name ``NAME+eye_corner``); a template already in this convention
        is returned as it is.
    Raises:
        ValueError: the template lacks landmarks, mirror map or grid rows.
    """
    if template.name.endswith(_SUFFIX):
        return template
    rc = template.extras.get("grid_rc") if template.extras else None
    if template.landmarks is None or template.mirror is None or rc is None or template.contour_candidates is None:
        raise ValueError(f"contour_top='eye_corner' needs a template with landmarks, a mirror map, contour "
                         f"candidates and grid rows (extras['grid_rc'], as the built-in one has); "
                         f"template {template.name!r} lacks one of them")
    rows, cols = np.asarray(rc[:, 0], dtype=np.int64), np.asarray(rc[:, 1], dtype=np.int64)
    lm = np.asarray(template.landmarks, dtype=np.int64).copy()
    mirror = np.asarray(template.mirror, dtype=np.int64)
    r0, r3 = rows[lm[36]], rows[lm[3]]
    for k, j in enumerate(_TOP):
        want = int(round(r0 + (r3 - r0) * k / 3.0))
        side = np.sign(cols[lm[j]])
        pool = np.flatnonzero((rows == want) & (np.sign(cols) == side))
        if len(pool) == 0:
            raise ValueError(f"template {template.name!r} has no grid row {want} on the side of landmark {j}")
        lm[j] = pool[np.argmin(np.abs(cols[pool] - cols[lm[j]]))]
        lm[16 - j] = mirror[lm[j]]
    # the built-in template's candidate rule
    cand = np.asarray(template.contour_candidates, dtype=np.int64).copy()
    for j in (*_TOP, *(16 - j for j in _TOP)):
        v = int(lm[j])
        cand[j] = row_candidates(rows, cols, v, int(np.sign(cols[v])), cand.shape[1],
                                 f"grid row {rows[v]} on landmark vertex {v}'s side")
    return dataclasses.replace(template, landmarks=lm, contour_candidates=cand, name=template.name + _SUFFIX)


def with_contour_top(face_model, mode: str):
    """``face_model`` with its template in contour convention ``mode`` (one of :data:`CONTOUR_TOPS`).

    ``template`` keeps the face model as it is. The bases are shared (the vertices do not change).
    """
    if mode not in CONTOUR_TOPS:
        raise ValueError(f"contour_top must be one of {CONTOUR_TOPS}, got {mode!r}")
    if mode == "template":
        return face_model
    return dataclasses.replace(face_model, template=eye_corner_contour(face_model.template))
