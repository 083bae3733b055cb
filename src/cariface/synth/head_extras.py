"""Head extras of the synthetic pictures: hair, ears, a neck, shoulders and clothes behind the face.

They are ellipsoids and a cylinder placed around the canonical mesh and projected with
the sample's pose (:func:`head_extras`), so they turn with the head; the knobs are
``settings["head"]`` and ``settings["body"]`` of the world (:data:`HEAD_DEFAULT`,
:data:`BODY_PLAIN`, :data:`FOREHEAD_OFF`). The looks that paint the face itself are
:mod:`cariface.synth.looks`.
"""

from __future__ import annotations

import cv2
import numpy as np

from cariface.geometry.camera import project_points

from .looks import Look, _line, _poly

def _ellipsoid_points(centre, axes, n: int = 12) -> np.ndarray:
    """(n*n, 3) points on an axis-aligned ellipsoid surface, template frame."""
    th, ph = np.meshgrid(np.linspace(0, np.pi, n), np.linspace(0, 2 * np.pi, n, endpoint=False))
    unit = np.stack([np.sin(th) * np.cos(ph), np.cos(th), np.sin(th) * np.sin(ph)], -1).reshape(-1, 3)
    return np.asarray(centre) + unit * np.asarray(axes)


FOREHEAD_OFF = {"forehead": 0.0, "forehead_height": [0.1, 0.4], "forehead_width": [0.6, 0.85]}
"""The forehead knobs of ``settings["head"]``, off: ``forehead`` the probability of skin above the
mesh's top, ``forehead_height`` (lo, hi) its top above the mesh's top / the face height,
``forehead_width`` (lo, hi) its half-width / half the face width. Added after the other head
knobs: a set's cache key leaves them out at these values (docs/compatibility.md)."""

HEAD_DEFAULT = {"hair_volume": [1.1, 1.5], "hair_height": [1.0, 1.25], "ears": 0.7, "ear_size": [0.7, 1.1],
                **FOREHEAD_OFF}
"""The default world's head extras (the knobs of ``settings["head"]``): hair a little wider than the
face, ears on seven heads in ten, no forehead."""

BODY_PLAIN = {"neck_length": [0.45, 0.7], "shoulder_width": [1.0, 1.4], "collar": 0.0, "suit": 0.0}
"""The default neck and shoulders (the knobs of ``settings["body"]``): a long neck, shoulders in one
random colour, no collar and no suit. A set's cache key leaves ``body`` out at these values
(docs/compatibility.md)."""

_SUITS = ((28, 30, 38), (40, 42, 48), (52, 40, 32), (30, 36, 58), (70, 70, 74), (18, 18, 20))
_SHIRTS = ((238, 238, 236), (225, 232, 245), (245, 240, 225), (200, 215, 235))


def head_extras(img: np.ndarray, rng: np.random.Generator, vertices: np.ndarray, pose: np.ndarray,
                look: Look, name: str, rotation: np.ndarray | None = None, head: dict | None = None,
                body: dict | None = None) -> None:
    """Paint, behind the face, a hair mass, shoulders, a neck and ears, in place.

    They are ellipsoids and a cylinder placed around the canonical mesh and
    projected with the sample's pose, so they turn with the head. Hair wider than
    the face and ears beside it make outlines outside the face mesh's edge, so the
    head's outline is not the face contour.

    ``head`` (knobs, default :data:`HEAD_DEFAULT`): ``hair_volume`` (lo, hi) half-width of
    the hair mass / half the face width; ``hair_height`` (lo, hi) its relative half
    height; ``ears`` probability of a pair of ears; ``ear_size`` (lo, hi) relative ear size.
    No random number is drawn for a knob that is off (``ears: 0``), so synth-2
    samples are reproduced with its head (hair 1.0-1.15 and 0.9-1.1, no ears). The forehead
    knobs (:data:`FOREHEAD_OFF`):
    ``forehead`` probability of a skin-coloured forehead drawn over the hair, from behind
    the brows to ``forehead_height`` (lo, hi) face heights above the mesh's top, with half-width
    ``forehead_width`` (lo, hi) x half the face width; the hair's top rises with it.

    ``body`` (knobs, default :data:`BODY_PLAIN`): ``neck_length`` (lo, hi) the shoulder line's
    drop below the mesh's lowest point / the face height (negative: above it, hidden behind
    the jaw, as on big caricature heads); ``shoulder_width`` (lo, hi) the
    shoulders' half-width / the face width; ``collar`` probability of an open shirt collar
    (a light V under the neck, a tie in half of them); ``suit`` probability that the clothes
    are a dark suit colour instead of a random one. Real caricatures are big heads on short
    necks and dressed shoulders, so the clothes' edge sits right under the chin. The collar
    and the suit draw random numbers only when they are on, so at :data:`BODY_PLAIN` the
    stream (and the sample) is synth-3's.

    Args:
        img: (H, W, 3) uint8 background, modified in place.
        vertices: (V, 3) canonical mesh, template units.
        pose: (6,) the sample's pose.
        look: the sample's look (colours).
        name: the look name (ink draws outlines only).
        rotation: (3, 3) the pose's rotation if already known.
    """
    W = img.shape[1]
    cols = vertices.T  # per-column extremes: numpy's axis-0 min/max of an (N, 3) array is ~8x slower
    lo = np.array([c.min() for c in cols])
    hi = np.array([c.max() for c in cols])
    w, h, d = hi - lo
    ink = name == "ink"
    dark = (40, 40, 40)
    lw = max(1.0, 1.5 * W / 224)

    def draw(points3, color):
        pix, _, _ = project_points(points3, pose, rotation)
        hull = cv2.convexHull(pix.astype(np.float32)).reshape(-1, 2).astype(np.float64)
        if ink:
            _line(img, hull, dark, lw, closed=True)
        else:
            _poly(img, hull, color)

    hd = {**HEAD_DEFAULT, **(head or {})}
    zc = lo[2] + 0.3 * d
    fore = None  # (height above the mesh top, half-width, shade); drawn first so the hair can make room
    if float(hd["forehead"]) > 0 and rng.uniform() < float(hd["forehead"]):
        fore = (rng.uniform(*hd["forehead_height"]) * h, rng.uniform(*hd["forehead_width"]) * 0.5 * w, rng.uniform(0.65, 0.95))
    if look.has_hair and rng.uniform() < 0.8:
        lift = 0.0 if fore is None else fore[0]  # the hair's top rises with the forehead, its sides stay
        c = (0.0, hi[1] - rng.uniform(0.3, 0.45) * h + 0.5 * lift, zc)
        draw(_ellipsoid_points(c, (0.5 * w * rng.uniform(*hd["hair_volume"]),
                                   0.45 * h * rng.uniform(*hd["hair_height"]) + 0.5 * lift, 0.6 * d)),
             tuple(float(x) for x in look.hair))
    if fore is not None:
        # skin from behind the brows up to a hairline above the mesh's top: the face mesh's top
        # edge is then no outline, and heads get the big foreheads real caricatures have
        top, bottom = hi[1] + fore[0], hi[1] - 0.35 * h
        c = (0.0, 0.5 * (top + bottom), lo[2] + 0.35 * d)
        draw(_ellipsoid_points(c, (fore[1], 0.5 * (top - bottom), 0.55 * d)), tuple(float(x) * fore[2] for x in look.skin))
    bd = {**BODY_PLAIN, **(body or {})}
    if rng.uniform() < 0.85:
        cloth = tuple(float(x) for x in rng.uniform(0, 255, 3))
        y_sh = lo[1] - rng.uniform(*bd["neck_length"]) * h
        shoulders = _ellipsoid_points((0.0, y_sh - 0.3 * h, zc), (w * rng.uniform(*bd["shoulder_width"]), 0.4 * h, 0.45 * d))
        r = 0.5 * w * rng.uniform(0.45, 0.65)
        collar = float(bd["collar"]) > 0 and rng.uniform() < float(bd["collar"])
        if float(bd["suit"]) > 0 and rng.uniform() < float(bd["suit"]):
            cloth = tuple(float(x) for x in _SUITS[int(rng.integers(len(_SUITS)))])
        draw(shoulders, cloth)
        zf = zc + 0.5 * d  # in front of the neck, so the V turns with the body
        if collar:
            shirt = tuple(float(x) for x in _SHIRTS[int(rng.integers(len(_SHIRTS)))])
            depth = rng.uniform(0.25, 0.5) * h
            v = np.array([[-1.3 * r, y_sh + 0.05 * h, zf], [1.3 * r, y_sh + 0.05 * h, zf], [0.0, y_sh - depth, zf]])
            draw(v, shirt)
        ang = np.linspace(0, 2 * np.pi, 16, endpoint=False)
        ring = np.stack([r * np.cos(ang), np.zeros_like(ang), 0.8 * r * np.sin(ang)], 1) + np.array([0.0, 0.0, zc])
        neck = np.concatenate([ring + np.array([0.0, lo[1] + 0.3 * h, 0.0]), ring + np.array([0.0, y_sh, 0.0])])
        draw(neck, tuple(float(x) * 0.72 for x in look.skin))
        if collar and rng.uniform() < 0.5:
            t = 0.22 * r
            tie = np.array([[-t, y_sh, zf], [t, y_sh, zf], [1.6 * t, y_sh - 0.9 * depth, zf], [0.0, y_sh - depth, zf],
                            [-1.6 * t, y_sh - 0.9 * depth, zf]])
            draw(tie, tuple(float(x) for x in rng.uniform(0, 200, 3)))
    if float(hd["ears"]) > 0 and rng.uniform() < float(hd["ears"]):
        k = rng.uniform(*hd["ear_size"])
        y_ear = lo[1] + rng.uniform(0.42, 0.52) * h  # between the eye line and the nose base
        ear = tuple(float(x) * 0.9 for x in look.skin)
        for side in (-1.0, 1.0):
            c = (side * 0.5 * w * rng.uniform(0.9, 1.0), y_ear, lo[2] + 0.45 * d)
            draw(_ellipsoid_points(c, (0.1 * w * k, 0.17 * h * k, 0.12 * d * k), n=8), ear)


# --------------------------------------------------------------- finishing
