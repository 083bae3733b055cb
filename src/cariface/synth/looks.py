"""Looks of the synthetic world: painted facial features, shading styles, backgrounds.

Facial features are painted into a per-sample albedo map (the *paint map*)
laid out in a cylindrical (angle, height) parametrisation of the template, so
that they follow the mesh through any deformation: brows, eyes (white, iris,
pupil, lids), lips and mouth, nostrils, a hair region over the forehead and
temples, sometimes a beard or stubble, blush. The map is drawn with OpenCV
around the template's 68 landmark vertices.

Four looks, each a shader mode of :mod:`cariface.synth.render` plus an image
post-process:

* ``painted``: smooth painted shading, saturated colours, soft edges;
* ``cel``: flat colours (quantised shading) with dark outlines;
* ``ink``: line art on paper (contours, feature lines, hatching), no colour;
* ``photo``: photo-like skin with texture noise, blur and sensor noise.

Backgrounds: solid, gradients, noise, clutter shapes, text-like strokes, paper.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from cariface.geometry.template import Template

from .render import Shading

LOOKS = ("painted", "cel", "ink", "photo")
_MODE = {"painted": 0, "cel": 1, "ink": 2, "photo": 3}

# sRGB skin tones, light to dark (0-255)
_SKIN = np.array(
    [[255, 224, 196], [241, 194, 160], [224, 172, 130], [198, 140, 100], [160, 106, 72], [112, 72, 48], [78, 50, 36]],
    dtype=np.float64,
)
_HAIR = np.array(
    [[20, 16, 14], [50, 34, 22], [90, 60, 36], [140, 96, 54], [196, 160, 96], [150, 60, 30], [160, 160, 160], [235, 235, 230]],
    dtype=np.float64,
)
_HAIR_P = np.array([0.25, 0.22, 0.17, 0.1, 0.09, 0.06, 0.07, 0.04])
_IRIS = np.array([[70, 40, 20], [110, 70, 30], [60, 110, 160], [80, 120, 70], [100, 100, 110]], dtype=np.float64)


class PaintLayout:
    """Where each template vertex sits on the paint map.

    Args:
        template: the template (68 landmark ids needed).
        size: side of the square paint map, pixels.
    Attributes:
        uv: (V, 2) float32 in [0, 1], (angle around the vertical axis, height from the top).
        landmarks: (68, 2) float64 paint-map pixels of the landmark vertices.
    """

    def __init__(self, template: Template, size: int = 512):
        if template.landmarks is None:
            raise ValueError(f"template {template.name!r} needs 68 landmark ids to paint facial features")
        v = np.asarray(template.vertices, dtype=np.float64)
        self.size = int(size)
        # axis behind the face so that the angle spans the face's sides smoothly
        zc = v[:, 2].min()
        ang = np.arctan2(v[:, 0], v[:, 2] - zc)
        lo, hi = ang.min(), ang.max()
        y0, y1 = v[:, 1].min(), v[:, 1].max()
        pad = 0.02
        u = pad + (1 - 2 * pad) * (ang - lo) / (hi - lo)
        w = pad + (1 - 2 * pad) * (y1 - v[:, 1]) / (y1 - y0)
        self.uv = np.stack([u, w], axis=1).astype(np.float32)
        self.landmarks = self.uv[np.asarray(template.landmarks)].astype(np.float64) * self.size
        lm = self.landmarks
        self.iod = float(np.linalg.norm(lm[36] - lm[45]))
        self.centre_u = float(lm[27:31, 0].mean())


def _pts(p: np.ndarray) -> np.ndarray:
    return np.round(p * 16).astype(np.int32)  # cv2 shift=4 sub-pixel drawing


def _poly(img, pts, color, shift=4):
    cv2.fillPoly(img, [_pts(pts)], color, lineType=cv2.LINE_AA, shift=shift)


def _line(img, pts, color, thickness, closed=False):
    cv2.polylines(img, [_pts(pts)], closed, color, max(1, int(round(thickness))), lineType=cv2.LINE_AA, shift=4)


def _ellipse(img, centre, axes, angle, color, thickness=-1):
    c = tuple(int(round(x * 16)) for x in centre)
    a = tuple(max(1, int(round(x * 16))) for x in axes)
    cv2.ellipse(img, c, a, float(angle), 0, 360, color, thickness, lineType=cv2.LINE_AA, shift=4)


def _smooth_noise(rng: np.random.Generator, shape: tuple[int, int], cells: int, channels: int = 1) -> np.ndarray:
    """Low-frequency noise in [-1, 1], (H, W) or (H, W, C) float32."""
    small = rng.uniform(-1, 1, (cells, cells, channels)).astype(np.float32)
    out = cv2.resize(small, (shape[1], shape[0]), interpolation=cv2.INTER_CUBIC)
    return out if channels > 1 else out.reshape(shape)


def _strands(rng: np.random.Generator, size: int) -> np.ndarray:
    """Hair-strand noise (size, size) float32 in about [-1, 1]: stretched along the height."""
    small = rng.uniform(-1, 1, (size // 24, size // 2)).astype(np.float32)
    return cv2.resize(small, (size, size), interpolation=cv2.INTER_LINEAR)


def _box(points: np.ndarray, margin: float, size: int) -> tuple[slice, slice, np.ndarray]:
    """Rows, columns and origin (x, y) of the box around ``points`` (N, 2) grown by ``margin`` pixels.

    The paint map's soft layers (blush, beard, hair) are blurred and blended
    inside such boxes only: outside them the layers are exactly zero, so
    working on the box leaves the rest of the map as a whole-map pass would,
    at a fraction of the cost.
    """
    lo = np.floor(points.min(0) - margin).astype(int).clip(0, size)
    hi = np.ceil(points.max(0) + margin + 1).astype(int).clip(0, size)
    return slice(lo[1], hi[1]), slice(lo[0], hi[0]), lo.astype(np.float64)


def _blend(img: np.ndarray, rows: slice, cols: slice, alpha: np.ndarray, color) -> None:
    """img[rows, cols] <- img (1 - alpha) + color alpha, in place (truncated to uint8)."""
    sub = img[rows, cols]
    sub[:] = sub + (color - sub.astype(np.float32)) * alpha


@dataclass
class Look:
    """One sample's look: the style name plus the colours of its face and head."""

    name: str
    skin: np.ndarray
    hair: np.ndarray
    has_hair: bool
    beard: str  # "none" | "stubble" | "beard"

    def meta(self) -> dict:
        return {"look": self.name, "skin": [int(x) for x in self.skin], "hair": [int(x) for x in self.hair],
                "has_hair": bool(self.has_hair), "beard": self.beard}


def sample_look(rng: np.random.Generator, name: str) -> Look:
    """Colours of one sample: skin tone, hair colour, hair / beard presence."""
    if name not in LOOKS:
        raise ValueError(f"look must be one of {LOOKS}, got {name!r}")
    k = rng.uniform(0, len(_SKIN) - 1)
    i = int(k)
    skin = _SKIN[i] + (k - i) * (_SKIN[min(i + 1, len(_SKIN) - 1)] - _SKIN[i])
    skin = skin * rng.uniform(0.92, 1.06, 3)
    if name in ("painted", "cel") and rng.uniform() < 0.12:
        # stylised tints (greenish ogres, pink cartoons) happen in artists' work
        skin = 0.5 * skin + 0.5 * rng.uniform(60, 255, 3)
    hair = _HAIR[rng.choice(len(_HAIR), p=_HAIR_P)] * rng.uniform(0.85, 1.15, 3)
    if name in ("painted", "cel") and rng.uniform() < 0.1:
        hair = rng.uniform(0, 255, 3)
    has_hair = rng.uniform() > 0.12
    u = rng.uniform()
    beard = "beard" if u < 0.1 else ("stubble" if u < 0.22 else "none")
    return Look(name, np.clip(skin, 0, 255), np.clip(hair, 0, 255), has_hair, beard)


def paint_map(layout: PaintLayout, look: Look, rng: np.random.Generator) -> np.ndarray:
    """Draw the albedo map of one face.

    Args:
        layout: the template's :class:`PaintLayout`.
        look: colours and options.
        rng: the sample's look generator.
    Returns:
        (S, S, 3) uint8 RGB paint map (row 0 = top of the template).
    """
    S = layout.size
    lm = layout.landmarks
    iod = layout.iod
    skin = look.skin
    # skin with a low-frequency shade: interpolation is linear, so colouring the
    # 5 x 5 noise grid first and resizing it in uint8 gives the same field (to
    # rounding) as resizing the noise and colouring the whole map
    grid = rng.uniform(-1, 1, (5, 5, 1)).astype(np.float32)
    small = np.asarray(skin, np.float32)[None, None] * (1.0 + 0.06 * grid)
    img = cv2.resize(np.clip(small + 0.5, 0, 255).astype(np.uint8), (S, S), interpolation=cv2.INTER_CUBIC)

    # blush: soft reddish discs on the cheeks
    if rng.uniform() < 0.7:
        centres = np.stack([0.55 * lm[a] + 0.45 * lm[b] + np.array([0, -0.1 * iod]) for a, b in ((2, 31), (14, 35))])
        sigma = 0.12 * iod
        rows, cols, o = _box(centres, 0.3 * iod + 4 * sigma + 2, S)
        h, w = rows.stop - rows.start, cols.stop - cols.start
        # a wide blur of a smooth disc: done at a quarter of the resolution and scaled up
        f = 4.0
        layer = np.zeros((int(np.ceil(h / f)), int(np.ceil(w / f))), np.uint8)
        for c in centres:
            _ellipse(layer, (c - o) / f, (0.28 * iod / f, 0.2 * iod / f), 0, 255)
        layer = cv2.GaussianBlur(layer, (0, 0), sigma / f).astype(np.float32)
        layer = cv2.resize(layer, (w, h), interpolation=cv2.INTER_LINEAR)[..., None] / 255.0
        _blend(img, rows, cols, rng.uniform(0.1, 0.35) * layer, np.array([210, 90, 90], np.float32))

    hair = tuple(float(x) for x in look.hair)
    strands = _strands(rng, S)
    # beard / stubble under the mouth and along the jaw
    if look.beard != "none":
        jaw = lm[2:15].copy()
        jaw[:, 1] += 0.08 * iod
        mouth_low = lm[[54, 55, 56, 57, 58, 59, 48]]
        polys = [np.concatenate([jaw, mouth_low + np.array([0, 0.05 * iod])[None]])]
        if rng.uniform() < 0.6:  # moustache
            top = lm[[31, 32, 33, 34, 35]] + np.array([0, 0.05 * iod])
            lip = lm[[54, 53, 52, 51, 50, 49, 48]] - np.array([0, 0.02 * iod])
            polys.append(np.concatenate([top, lip]))
        sigma = 0.04 * iod
        rows, cols, o = _box(np.concatenate(polys), 4 * sigma + 2, S)
        mask = np.zeros((rows.stop - rows.start, cols.stop - cols.start), np.uint8)
        for poly in polys:
            _poly(mask, poly - o, 255)
        mask = cv2.GaussianBlur(mask, (0, 0), sigma).astype(np.float32) / 255.0
        if look.beard == "stubble":
            speck = (rng.uniform(0, 1, (S, S))[rows, cols] > 0.55).astype(np.float32)
            alpha = mask * speck * rng.uniform(0.25, 0.5)
        else:
            alpha = mask * np.clip(0.85 + 0.2 * strands[rows, cols], 0, 1)
        _blend(img, rows, cols, alpha[..., None], np.array(hair, np.float32))

    # lips and mouth
    lip = skin * np.array([0.85, 0.55, 0.55]) * rng.uniform(0.8, 1.05)
    if rng.uniform() < 0.2:
        lip = np.array([190, 30, 50]) * rng.uniform(0.7, 1.1)
    _poly(img, lm[48:60], tuple(float(x) for x in np.clip(lip, 0, 255)))
    inner = lm[60:68]
    centre = inner.mean(0)
    grown = centre + (inner - centre) * 1.25
    _poly(img, grown, (60, 20, 25))
    if rng.uniform() < 0.45:  # teeth along the upper inner lip, only inside the mouth opening
        rows, cols, o = _box(grown, 2, S)
        sub = img[rows, cols]
        mouth = np.zeros(sub.shape[:2], np.uint8)
        _poly(mouth, grown - o, 255)
        layer = sub.copy()
        _line(layer, lm[[60, 61, 62, 63, 64]] + np.array([0, 0.03 * iod]) - o, (235, 230, 215), 0.08 * iod)
        sub[mouth > 0] = layer[mouth > 0]
    _line(img, lm[[60, 61, 62, 63, 64]], (50, 20, 20), 0.025 * iod)
    _line(img, lm[[48, 49, 50, 51, 52, 53, 54]], tuple(float(x) * 0.7 for x in np.clip(lip, 0, 255)), 0.02 * iod)

    # nostrils on the underside of the nose
    for a, b in ((31, 32), (35, 34)):
        c = 0.5 * lm[a] + 0.5 * lm[b] + 0.35 * (lm[30] - lm[33])
        _ellipse(img, c, (0.07 * iod, 0.04 * iod), 0, (45, 25, 20))

    # eyes: white, iris clipped to the opening, pupil, highlight, lids
    white = tuple(float(x) for x in rng.uniform(225, 250, 3))
    iris_col = _IRIS[rng.integers(len(_IRIS))] * rng.uniform(0.8, 1.2)
    gaze = rng.uniform(-0.25, 0.25, 2) * np.array([1.0, 0.4])
    lid_w = rng.uniform(0.02, 0.05) * iod
    for ids in (list(range(36, 42)), list(range(42, 48))):
        eye = lm[ids]
        c = eye.mean(0)
        ew = np.linalg.norm(eye[3] - eye[0])
        eh = max(0.5 * (np.linalg.norm(eye[1] - eye[5]) + np.linalg.norm(eye[2] - eye[4])), 0.25 * ew)
        grown = c + (eye - c) * np.array([1.08, 1.35])
        ic = c + gaze * ew * np.array([0.5, 0.5])
        r_iris = max(0.55 * eh, 0.22 * ew) * rng.uniform(0.9, 1.15)
        # work on the eye's box only
        lo = np.floor(np.minimum(grown.min(0), ic - r_iris) - 2).astype(int).clip(0, S - 1)
        hi = np.ceil(np.maximum(grown.max(0), ic + r_iris) + 3).astype(int).clip(1, S)
        sub = img[lo[1]:hi[1], lo[0]:hi[0]]
        o = lo.astype(np.float64)
        ball = np.zeros(sub.shape[:2], np.uint8)
        _poly(ball, grown - o, 255)
        layer = sub.copy()
        _poly(layer, grown - o, white)
        _ellipse(layer, ic - o, (r_iris, r_iris), 0, tuple(float(x) for x in np.clip(iris_col, 0, 255)))
        _ellipse(layer, ic - o, (0.45 * r_iris, 0.45 * r_iris), 0, (10, 10, 12))
        _ellipse(layer, ic - o + np.array([-0.3, -0.3]) * r_iris, (0.18 * r_iris, 0.18 * r_iris), 0, (250, 250, 250))
        sub[ball > 0] = layer[ball > 0]
        _line(img, grown[[0, 1, 2, 3]], (30, 20, 18), lid_w)
        _line(img, grown[[3, 4, 5, 0]], tuple(float(x) * 0.6 for x in skin), 0.4 * lid_w)

    # brows
    brow_w = rng.uniform(0.05, 0.12) * iod
    brow_col = tuple(float(x) * 0.8 for x in hair) if look.has_hair else (60, 45, 35)
    for ids in (list(range(17, 22)), list(range(22, 27))):
        b = lm[ids] - np.array([0, 0.15 * brow_w])
        _line(img, b, brow_col, brow_w)

    # hair: above a hairline over the forehead, down the temples
    if look.has_hair:
        brow_top = lm[17:27, 1].min()
        frac = rng.uniform(0.3, 0.75)  # share of the forehead left bare
        y_front = brow_top * (1 - frac)
        eye_y = lm[36:48, 1].mean()
        y_side = eye_y + rng.uniform(-0.4, 1.2) * iod
        half = 0.5 * (lm[16, 0] - lm[0, 0])
        t0 = rng.uniform(0.55, 0.8)
        u = np.arange(0, S + 1, 4, dtype=np.float64)
        d = np.abs(u - layout.centre_u) / max(half, 1.0)
        s = np.clip((d - t0) / 0.25, 0, 1)
        s = s * s * (3 - 2 * s)
        y = y_front + (y_side - y_front) * s + rng.uniform(-0.05, 0.1) * iod * d**2
        if rng.uniform() < 0.3:  # parting / widow's peak
            y += rng.uniform(-0.15, 0.15) * iod * np.exp(-((u - layout.centre_u - rng.uniform(-0.3, 0.3) * half) ** 2) / (0.05 * half) ** 2)
        y = np.minimum(y, np.maximum(y_front, y))
        poly = np.concatenate([np.stack([u, y], 1), [[S, 0], [0, 0]]])
        sigma = 0.02 * iod
        rows, cols, o = _box(poly, 4 * sigma + 2, S)
        mask = np.zeros((rows.stop - rows.start, cols.stop - cols.start), np.uint8)
        _poly(mask, poly - o, 255)
        mask = cv2.GaussianBlur(mask, (0, 0), sigma).astype(np.float32)[..., None] / 255.0
        col = np.array(hair, np.float32)[None, None] * (1.0 + 0.25 * strands[rows, cols, None])
        _blend(img, rows, cols, mask, np.clip(col, 0, 255))
    return img


def sample_shading(rng: np.random.Generator, name: str) -> Shading:
    """Random lights and material for a look (camera frame, +z to the viewer)."""
    az = rng.uniform(-1.0, 1.0)
    el = rng.uniform(-0.3, 0.8)
    d = np.array([np.sin(az) * np.cos(el), np.sin(el), np.cos(az) * np.cos(el)])
    fd = np.array([-d[0], rng.uniform(-0.3, 0.3), 0.8])
    fd /= np.linalg.norm(fd)
    warm = rng.uniform(-0.08, 0.08)
    light_col = (1.0 + warm, 1.0, 1.0 - warm)
    sh = Shading(mode=_MODE[name], light_dir=tuple(d), fill_dir=tuple(fd), light_col=light_col, seed=rng.uniform(0, 100))
    if name == "painted":
        sh.ambient, sh.fill, sh.spec, sh.shininess = rng.uniform(0.35, 0.6), rng.uniform(0.1, 0.4), rng.uniform(0.0, 0.25), 12
    elif name == "cel":
        sh.ambient, sh.fill, sh.levels, sh.spec = rng.uniform(0.45, 0.65), 0.1, float(rng.integers(2, 4)), rng.uniform(0, 0.6)
    elif name == "ink":
        sh.ambient, sh.fill = rng.uniform(0.2, 0.4), 0.15
    else:
        sh.ambient, sh.fill, sh.spec, sh.shininess = rng.uniform(0.25, 0.45), rng.uniform(0.1, 0.3), rng.uniform(0.05, 0.3), 25
        sh.noise_amp, sh.noise_freq = rng.uniform(0.03, 0.1), rng.uniform(80, 200)
    return sh


# ---------------------------------------------------------------- backgrounds
def background(rng: np.random.Generator, size: tuple[int, int], look: str) -> np.ndarray:
    """A random background, (H, W, 3) uint8 RGB; ``size`` is (width, height)."""
    W, H = size
    if look == "ink":
        paper = rng.uniform(225, 252) * np.array([1.0, rng.uniform(0.96, 1.0), rng.uniform(0.88, 1.0)])
        img = paper.astype(np.float32) + 3.0 * rng.standard_normal((H, W, 1), dtype=np.float32)
        return np.clip(img, 0, 255).astype(np.uint8)
    kind = rng.choice(["solid", "white", "linear", "radial", "noise", "clutter", "text"],
                      p=[0.18, 0.12, 0.18, 0.14, 0.14, 0.14, 0.10])
    c1, c2 = rng.uniform(0, 255, 3).astype(np.float32), rng.uniform(0, 255, 3).astype(np.float32)
    yy = np.arange(H, dtype=np.float32)[:, None]
    xx = np.arange(W, dtype=np.float32)[None]
    if kind == "white":
        img = np.full((H, W, 3), rng.uniform(235, 255), np.float32)
    elif kind == "solid":
        img = np.broadcast_to(c1, (H, W, 3)).copy()
    elif kind == "linear":
        a = rng.uniform(0, 2 * np.pi)
        t = np.float32(np.cos(a) / W) * xx + np.float32(np.sin(a) / H) * yy
        t = (t - t.min()) / max(float(np.ptp(t)), 1e-6)
        img = c1 + (c2 - c1) * t[..., None]
    elif kind == "radial":
        cx, cy = rng.uniform(0.2, 0.8) * W, rng.uniform(0.2, 0.8) * H
        t = np.clip(np.hypot(xx - np.float32(cx), yy - np.float32(cy)) / np.float32(0.8 * max(W, H)), 0, 1)
        img = c1 + (c2 - c1) * t[..., None]
    else:
        img = np.broadcast_to(c1, (H, W, 3)).copy()
        if kind == "noise":
            n = _smooth_noise(rng, (H, W), int(rng.integers(3, 12)), 3)
            img = img + 80 * n
    img = np.clip(img, 0, 255).astype(np.uint8)
    if kind == "clutter":
        for _ in range(int(rng.integers(4, 14))):
            col = tuple(float(x) for x in rng.uniform(0, 255, 3))
            p = rng.uniform(0, 1, 2) * (W, H)
            r = rng.uniform(0.04, 0.3) * max(W, H)
            k = rng.integers(3)
            if k == 0:
                _ellipse(img, p, (r, r * rng.uniform(0.3, 1)), rng.uniform(0, 180), col)
            elif k == 1:
                q = p + rng.uniform(-r, r, 2)
                cv2.rectangle(img, tuple(int(x) for x in p), tuple(int(x) for x in q), col, -1)
            else:
                pts = p + rng.uniform(-r, r, (int(rng.integers(3, 6)), 2))
                _poly(img, pts, col)
    if kind == "text" or (kind != "white" and rng.uniform() < 0.15):
        letters = "ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz"
        for _ in range(int(rng.integers(1, 5))):
            word = "".join(rng.choice(list(letters), int(rng.integers(3, 9))))
            org = (int(rng.uniform(0, 0.7) * W), int(rng.uniform(0.1, 1.0) * H))
            col = tuple(float(x) for x in rng.uniform(0, 255, 3))
            cv2.putText(img, word, org, int(rng.choice([0, 2, 3, 4, 6, 7])), rng.uniform(0.3, 1.2) * W / 224,
                        col, int(rng.integers(1, 3)), cv2.LINE_AA)
    return img


def paper_colour(img: np.ndarray) -> np.ndarray:
    """(3,) float32 colour of an ink picture's paper, (H, W, 3) -> the median of every third pixel."""
    return np.median(img[::3, ::3].reshape(-1, 3).astype(np.float32, copy=False), axis=0)


_K3 = np.ones((3, 3), np.uint8)


def _silhouette(mask: np.ndarray) -> np.ndarray:
    """Outline of the coverage mask (H, W) uint8 -> (H, W) float32 in [0, 1]."""
    return cv2.morphologyEx(mask, cv2.MORPH_GRADIENT, _K3).astype(np.float32) / 255.0


def _edges(aux: np.ndarray, mask: np.ndarray, luma_thr: float, nz_thr: float) -> np.ndarray:
    """Line mask (H, W) float32 in [0, 1]: silhouette, feature boundaries, creases."""
    luma = np.ascontiguousarray(aux[..., 2])  # uint8; Sobel writes float32 directly
    nz = np.ascontiguousarray(aux[..., 1])
    gl = np.abs(cv2.Sobel(luma, cv2.CV_32F, 1, 0, ksize=3)) + np.abs(cv2.Sobel(luma, cv2.CV_32F, 0, 1, ksize=3))
    gn = np.abs(cv2.Sobel(nz, cv2.CV_32F, 1, 0, ksize=3)) + np.abs(cv2.Sobel(nz, cv2.CV_32F, 0, 1, ksize=3))
    inside = cv2.erode(mask, _K3).astype(np.float32) / 255.0
    lines = np.maximum(np.clip((gl - luma_thr) / luma_thr, 0, 1), np.clip((gn - nz_thr) / nz_thr, 0, 1)) * inside
    return np.maximum(_silhouette(mask), lines)


def finish(color: np.ndarray, aux: np.ndarray, bg: np.ndarray, look: Look, rng: np.random.Generator) -> np.ndarray:
    """Composite a render over its background and apply the look's post-process.

    Args:
        color: (H, W, 4) uint8 render (RGB + coverage).
        aux: (H, W, 4) uint8 (depth, normal z, albedo luma, coverage); may be None for "photo".
        bg: (H, W, 3) uint8 background (with head extras).
        look: the sample's look.
        rng: the sample's look generator.
    Returns:
        (H, W, 3) uint8 RGB image.
    """
    H, W = bg.shape[:2]
    px = W / 224.0
    mask = np.ascontiguousarray(color[..., 3])
    cover = cv2.GaussianBlur(mask, (3, 3), 0.6).astype(np.float32) * np.float32(1.0 / 255.0)  # (H, W)
    alpha = cover[..., None]
    rgb = cv2.cvtColor(color, cv2.COLOR_RGBA2RGB).astype(np.float32)
    name = look.name
    if name == "ink":
        lum = rgb[..., 0] / 255.0
        lines = _edges(aux, mask, 60.0, 120.0)
        lines = cv2.dilate(lines, np.ones((2, 2), np.uint8)) if px > 1.5 else lines
        # paint much darker than the skin (hair, brows, pupils, lip line) is inked; skin itself never is
        skin_luma = float(np.dot(look.skin, [0.299, 0.587, 0.114]))
        dark_paint = np.clip((0.6 * skin_luma - aux[..., 2].astype(np.float32)) / (0.3 * skin_luma + 1.0), 0, 1)
        xx = np.arange(W, dtype=np.float32)[None]
        yy = np.arange(H, dtype=np.float32)[:, None]
        period = max(3.0, rng.uniform(3, 6) * px)
        a = rng.uniform(0.5, 1.1)
        hatch1 = ((xx * np.cos(a) + yy * np.sin(a)) % period) < 0.45 * period
        hatch2 = ((xx * np.cos(a + 1.4) + yy * np.sin(a + 1.4)) % period) < 0.45 * period
        tone = np.zeros((H, W), np.float32)
        tone += hatch1 & (lum < rng.uniform(0.45, 0.6))
        tone += hatch2 & (lum < rng.uniform(0.25, 0.35))
        ink = np.clip(np.maximum(lines, np.maximum(0.8 * dark_paint, 0.55 * np.clip(tone, 0, 1))), 0, 1)
        ink *= mask.astype(np.float32) / 255.0
        ink = np.maximum(ink, _silhouette(mask))
        ink_col = np.array([rng.uniform(0, 40), rng.uniform(0, 35), rng.uniform(0, 50)], np.float32)
        # the face hides what the background has behind it (neck lines): clean paper under it;
        # the paper colour is the median of every third pixel (paper_colour; the same to a grey level)
        paper = bg.astype(np.float32)
        clean = paper_colour(paper)
        paper += (clean - paper) * alpha
        out = paper + (ink_col - paper) * ink[..., None]
        if rng.uniform() < 0.5:
            out = cv2.GaussianBlur(out, (0, 0), 0.5)
        return np.clip(out, 0, 255).astype(np.uint8)
    out = cv2.blendLinear(rgb, bg.astype(np.float32), cover, 1.0 - cover)
    if name == "cel":
        lines = _edges(aux, mask, 80.0, 100.0)
        if px > 1.5:
            lines = cv2.dilate(lines, np.ones((2, 2), np.uint8))
        line_col = np.array(rng.uniform(0, 50, 3), np.float32)
        out += (line_col - out) * lines[..., None]
    elif name == "painted":
        if rng.uniform() < 0.3:
            lines = _silhouette(mask) * rng.uniform(0.4, 0.9)
            out += (30.0 - out) * lines[..., None]
        out = cv2.GaussianBlur(out, (0, 0), rng.uniform(0.3, 0.9) * px)
        # painterly saturation boost
        grey = cv2.transform(out, np.full((1, 3), 1.0 / 3.0, np.float32))[..., None]  # channel mean
        out = grey + (out - grey) * np.float32(rng.uniform(1.0, 1.35))
    else:  # photo
        out = cv2.GaussianBlur(out, (0, 0), rng.uniform(0.4, 1.1) * px)
        out = out * rng.uniform(0.9, 1.1, 3)[None, None].astype(np.float32) + np.float32(rng.uniform(-15, 15))
        # sensor noise from OpenCV's generator (several times faster than numpy's),
        # seeded from the sample's own stream so the image stays a function of the seed
        noise = np.empty_like(out)
        cv2.setRNGSeed(int(rng.integers(2**31)))
        sd = float(rng.uniform(1, 5))
        cv2.randn(noise, (0.0, 0.0, 0.0), (sd, sd, sd))  # per-channel scalars: one value would only reach red
        out += noise
    return np.clip(out, 0, 255).astype(np.uint8)
