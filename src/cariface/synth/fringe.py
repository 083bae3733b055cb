"""Fringes: hair that hangs from the hairline over the forehead, in front of the face.

On real caricatures the hair often comes down over the forehead (bangs, a quiff,
a side-swept lock) and hides the top of the face, sometimes the brows. In the
world without it the forehead is always bare, and the top of the face is always
where the paint's hairline is.

A fringe is a curved sheet laid over the canonical mesh's forehead: its top edge
above the mesh's top, its lower edge a row of strand tips between the mesh's top
and the brows (or a little below them). It is projected with the sample's pose, so
it turns with the head, and drawn after the look's finish, over the face, in the
hair's colour with darker strand lines (outlines on paper for ``ink``). No label
moves: annotators place hidden brows where they must be.

Knobs (``settings["fringe"]``, off by default, so older sets are reproduced sample
for sample):

* ``p``: probability of a fringe (on heads that have hair);
* ``length`` (lo, hi): how far down its tips reach, as a fraction of the way from the
  mesh's top to the brows' top (1: the brows' top; above 1: over the brows);
* ``swept``: the share of fringes swept to one side (shorter towards the other side).

A fringe draws its random numbers from its own stream (seed, index), so with the
knob on the rest of the picture is the picture without it.
"""

from __future__ import annotations

import numpy as np

from cariface.geometry.camera import project_points

from .looks import _line, _poly, paper_colour

FRINGE_OFF = {"p": 0.0, "length": [0.4, 1.1], "swept": 0.4}
"""The knobs' defaults: no fringes (older sets unchanged)."""

FRINGE_STREAM = 0xF41
"""Third entry of the fringe's seed, ``default_rng([seed, index, FRINGE_STREAM])``."""

_TOP_POINTS = 9  # points along the fringe's top edge, the outline's first entries


def _front_depth(vertices: np.ndarray, xs: np.ndarray, y_lo: float, y_hi: float) -> np.ndarray:
    """(K,) the mesh's front (largest z) near each x of ``xs`` in the band y_lo <= y <= y_hi.

    "Near" is within 0.75 x the spacing of ``xs``. Columns with no vertex in the band take
    the nearest filled column's depth.
    """
    y = vertices[:, 1]
    band = vertices[(y >= y_lo) & (y <= y_hi)]
    reach = 0.75 * (xs[1] - xs[0]) if len(xs) > 1 else 0.5
    order = np.argsort(band[:, 0], kind="stable")
    bx, bz = band[order, 0], band[order, 2]
    lo = np.searchsorted(bx, xs - reach, side="left")
    hi = np.searchsorted(bx, xs + reach, side="right")
    z = np.array([bz[a:b].max() if b > a else np.nan for a, b in zip(lo, hi)])
    if np.isnan(z).all():
        return np.full(len(xs), vertices[:, 2].max())
    ok = np.nonzero(~np.isnan(z))[0]
    return z[ok[np.abs(np.arange(len(xs))[:, None] - ok[None]).argmin(axis=1)]]


def fringe_outline(rng: np.random.Generator, vertices: np.ndarray, landmark_ids: np.ndarray,
                   knobs: dict) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The fringe as 3D points in the canonical frame.

    Args:
        rng: the fringe's generator.
        vertices: (V, 3) canonical mesh, template units (y up, z towards the viewer).
        landmark_ids: (68,) vertex ids of the landmarks on ``vertices``.
        knobs: ``settings["fringe"]``.
    Returns:
        (outline (P, 3): the closed polygon, top edge left to right, then the tips right to left;
        tips (S, 3): the strand tips; roots (S, 3): where each strand's line starts), template units.
    """
    v = np.asarray(vertices, np.float64)
    cols = v.T  # per-column extremes: numpy's axis-0 min/max of an (N, 3) array is several times slower
    lo = np.array([c.min() for c in cols])
    hi = np.array([c.max() for c in cols])
    h = hi[1] - lo[1]
    brows = v[np.asarray(landmark_ids)[17:27], 1].max()
    top = hi[1]
    span = max(top - brows, 1e-3 * h)
    upper = v[v[:, 1] >= brows]
    half_w = np.abs(upper[:, 0]).max() if len(upper) else 0.5 * (hi[0] - lo[0])
    a = half_w * rng.uniform(0.8, 1.02)
    n = int(rng.integers(6, 13))                  # strands
    xs = np.linspace(-a, a, 2 * n + 1)            # tips at even entries, notches at odd ones
    reach = rng.uniform(*knobs["length"])
    side, slant = 1.0, 0.0
    if rng.uniform() < float(knobs["swept"]):
        side, slant = rng.choice([-1.0, 1.0]), rng.uniform(0.25, 0.6)
    t = xs / max(a, 1e-9)
    # tips lower in the middle than at the temples, where the fringe meets the hair's sides; a
    # swept fringe is shorter on one side, never longer than ``length`` on the other
    depth = reach * (1.0 - 0.35 * t ** 2) * (1.0 + 0.5 * slant * (side * t - 1.0))
    y_edge = top - np.clip(depth, 0.05, None) * span
    notch = rng.uniform(0.15, 0.45, len(xs)) * (top - y_edge)
    y_edge = np.where(np.arange(len(xs)) % 2 == 1, y_edge + notch, y_edge - rng.uniform(0.0, 0.08, len(xs)) * span)
    lift = 0.03 * h                               # in front of the skin, so the pose's turn keeps it on the face
    z_edge = _front_depth(v, xs, min(y_edge.min(), brows) - 0.05 * h, top) + lift
    xt = np.linspace(-1.04 * a, 1.04 * a, _TOP_POINTS)
    y_top = top + rng.uniform(0.05, 0.15) * h * (1.0 - 0.5 * (xt / a) ** 2)
    z_top = _front_depth(v, xt, top - 0.2 * span, top) + lift - 0.02 * h
    top_edge = np.stack([xt, y_top, z_top], axis=1)
    edge = np.stack([xs, y_edge, z_edge], axis=1)
    tips = edge[::2]
    # each strand's root above its tip, a little nearer the middle (hair falls from the crown)
    xr = tips[:, 0] * rng.uniform(0.6, 0.9)
    roots = np.stack([xr, np.interp(xr, xt, y_top), np.interp(xr, xt, z_top)], axis=1)
    return np.concatenate([top_edge, edge[::-1]]), tips, roots


def draw_fringe(img: np.ndarray, rng: np.random.Generator, vertices: np.ndarray, landmark_ids: np.ndarray,
                pose: np.ndarray, rotation: np.ndarray, hair: np.ndarray, ink: bool, knobs: dict) -> None:
    """A fringe over the forehead of a finished image, in place.

    Args:
        img: (H, W, 3) uint8 finished image.
        rng: the fringe's generator.
        vertices: (V, 3) canonical mesh; landmark_ids: (68,) its landmark vertex ids.
        pose: (6,) the sample's pose; rotation: its (3, 3) rotation.
        hair: (3,) the look's hair colour, RGB 0-255.
        ink: outlines only, on the paper's colour.
        knobs: ``settings["fringe"]``.
    """
    outline, tips, roots = fringe_outline(rng, vertices, landmark_ids, knobs)
    pix, tip_pix, root_pix = (project_points(p, pose, rotation)[0] for p in (outline, tips, roots))
    k_top = _TOP_POINTS
    px = img.shape[1] / 224.0
    colour = np.clip(np.asarray(hair, np.float64) * rng.uniform(0.9, 1.1, 3), 0, 255)
    line = np.array([20.0, 20.0, 25.0]) if ink else colour * 0.6
    if ink:
        _poly(img, pix, tuple(float(c) for c in paper_colour(img)))
        _line(img, pix, tuple(float(c) for c in line), 1.5 * px, closed=True)
    else:
        _poly(img, pix, tuple(float(c) for c in colour))
    # strand lines from the top edge down to the tips
    for r, tip in zip(root_pix, tip_pix):
        mid = 0.5 * (r + tip) + rng.normal(0.0, 1.5 * px, 2)
        _line(img, np.stack([r, mid, tip]), tuple(float(c) for c in line), max(1.0, 0.8 * px))
    if not ink and rng.uniform() < 0.6:  # a soft highlight along the fringe's upper part
        hl = np.clip(colour * 1.35 + 25.0, 0, 255)
        band = pix[:k_top] * 0.7 + pix[k_top:][::-1][np.linspace(0, len(pix) - k_top - 1, k_top).round().astype(int)] * 0.3
        _line(img, band, tuple(float(c) for c in hl), max(1.0, 1.2 * px))


__all__ = ["FRINGE_OFF", "FRINGE_STREAM", "draw_fringe", "fringe_outline"]
