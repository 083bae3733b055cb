"""The template construction on a synthetic BFM-like point cloud (offline, no wheel needed)."""

from __future__ import annotations

import numpy as np
import pytest

from cariface.assets import build
from cariface.assets.build import build_face_model_arrays
from cariface.geometry.landmarks import IBUG68_FLIP
from cariface.geometry.template import Template, validate_mesh


def _ellipse(cx, cy, ax, ay, angles):
    return [(cx + ax * np.cos(a), cy + ay * np.sin(a)) for a in angles]


def synthetic_landmarks_uv() -> np.ndarray:
    """(68, 2) iBUG-68 layout in (R theta, y) BFM-like units (R = 1e5 per radian)."""
    R = 1e5
    pts = []
    for j in range(17):  # contour: ear height on image left, down to the chin, up to the right
        t = abs(j - 8) / 8
        pts.append((np.sign(j - 8) * np.deg2rad(76) * R * t**0.6, -86000 + 104000 * t**1.6))
    pts += [(R * x, 45000 + 4000 * np.cos(x * 5)) for x in np.linspace(-0.6, -0.12, 5)]  # left brow
    pts += [(R * x, 45000 + 4000 * np.cos(x * 5)) for x in np.linspace(0.12, 0.6, 5)]  # right brow
    pts += [(0.0, y) for y in np.linspace(26000, -8000, 4)]  # nose bridge
    pts += [(R * x, -20000 + 3000 * abs(x) * 10) for x in np.linspace(-0.13, 0.13, 5)]  # nose bottom
    a6 = np.deg2rad([180, 120, 60, 0, -60, -120])
    pts += _ellipse(-0.33 * R, 26000, 0.12 * R, 5000, a6)  # 36 outer corner, ..., 39 inner corner
    pts += _ellipse(0.33 * R, 26000, 0.12 * R, 5000, a6)  # 42 inner corner, ..., 45 outer corner
    outer = np.deg2rad([180, 150, 120, 90, 60, 30, 0, -30, -60, -90, -120, -150])
    pts += _ellipse(0.0, -41000, 0.26 * R, 9000, outer)  # 48..59
    pts += [(-0.2 * R, -39000), (-0.1 * R, -38500), (0.0, -38500), (0.1 * R, -38500),
            (0.2 * R, -39000), (0.1 * R, -39500), (0.0, -39500), (-0.1 * R, -39500)]  # 60..67
    return np.array(pts)


def synthetic_bfm(spacing: float = 2000.0, seed: int = 0) -> dict[str, np.ndarray]:
    """A smooth face-like cylindrical surface sampled like the BFM arrays (BFM units, x right, y up, +z out)."""
    rng = np.random.default_rng(seed)
    R = 1e5
    uu, vv = np.meshgrid(np.arange(-1.9 * R, 1.9 * R, spacing), np.arange(-122000, 89000, spacing))
    uv = np.stack([uu.ravel(), vv.ravel()], axis=1) + rng.uniform(-0.3, 0.3, (uu.size, 2)) * spacing
    th, y = uv[:, 0] / R, uv[:, 1]
    r = 95000 * (1 - 0.15 * (y / 1e5) ** 2) + 30000 * np.exp(-((th / 0.15) ** 2) - ((y + 5000) / 20000) ** 2)
    mean = np.stack([r * np.sin(th), y, r * np.cos(th)], axis=1)
    lm_uv = synthetic_landmarks_uv()
    ids = np.argmin(((uv[None, :, :] - lm_uv[:, None, :]) ** 2).sum(-1), axis=1)

    def smooth_fields(k: int) -> np.ndarray:
        out = np.zeros((k, len(uv), 3))
        for i in range(k):
            f = rng.uniform(0.5, 3.0, size=(3, 2))
            ph = rng.uniform(0, 2 * np.pi, size=3)
            for d in range(3):
                out[i, :, d] = np.sin(f[d, 0] * th + f[d, 1] * y / 1e5 + ph[d])
            out[i] /= np.linalg.norm(out[i])
        return out

    exp = smooth_fields(10)
    lower_lip = (np.abs(th) < 0.2) & (y < -39000) & (y > -90000)
    exp[0] = 0.0
    exp[0, lower_lip, 1] = -1.0 / np.sqrt(lower_lip.sum())  # the jaw opens: lower lip moves down
    return {
        "mean": mean,
        "id_basis": smooth_fields(40),
        "exp_basis": exp,
        "id_std": np.linspace(3e5, 1e4, 40),
        "exp_std": np.full(10, 2e5),
        "landmark_ids": ids.astype(np.int64),
    }


@pytest.fixture(scope="module")
def built():
    return build_face_model_arrays(synthetic_bfm())


def test_build_on_synthetic_cloud_gives_a_clean_symmetric_template(built):
    a = built
    v, f = a["vertices"], a["faces"]
    rep = validate_mesh(v, f, "synthetic")
    assert rep.components == 1 and len(rep.boundary_loops) == 2 and rep.unreferenced_vertices == 0
    assert 3000 < len(v) < 9000
    assert np.sqrt((v**2).sum(1).mean()) == pytest.approx(0.5)
    m = a["mirror"]
    assert np.array_equal(m[m], np.arange(len(v)))
    assert np.abs(v[m] * [-1, 1, 1] - v).max() < 1e-12
    c = v[f].mean(1)
    n = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    radial = c - np.stack([0 * c[:, 0], c[:, 1], np.full(len(c), a["axis_z"])], axis=1)
    assert ((n * radial).sum(1) > 0).all()
    # the arrays make a valid Template
    Template(v, f, a["landmarks"], a["contour_candidates"], m)


def test_synthetic_landmarks_and_candidates(built):
    a = built
    v, lm, cc = a["vertices"], a["landmarks"], a["contour_candidates"]
    assert len(np.unique(lm)) == 68 and np.array_equal(m := a["mirror"][lm], lm[IBUG68_FLIP]), m
    p = v[lm]
    assert (p[:8, 0] < 0).all() and (p[9:17, 0] > 0).all() and p[36, 0] < p[39, 0] < 0
    assert p[62, 1] > p[66, 1]  # inner lips on their own side of the mouth slit
    assert cc.shape == (17, build.NUM_CANDIDATES) and build.NUM_CANDIDATES >= 8
    for j in range(17):
        if j != 8:
            assert np.ptp(v[cc[j], 1]) < 1e-12 and abs(v[cc[j][0], 1] - v[lm[j], 1]) < 1e-12
            assert lm[j] in cc[j]
            assert np.all(np.diff(np.abs(v[cc[j], 0])) < 0) or np.all(np.diff(v[cc[j], 2]) > 0)


def test_bases_are_resampled_with_the_vertices(built):
    a = built
    nv = len(a["vertices"])
    lm = a["landmarks"]
    assert a["id_basis"].shape == (40, nv, 3) and a["exp_basis"].shape == (10, nv, 3)
    jaw = a["exp_basis"][0]
    # the synthetic "jaw" component moves only the lower lip (and below) down; the slit keeps the
    # upper lip, including the upper inner-lip landmarks right at the slit, still
    assert (jaw[lm[[57, 65, 66, 67]], 1] < 0).all()
    assert np.abs(jaw[lm[[51, 61, 62, 63]]]).max() == 0
    assert np.abs(jaw[lm[36:48]]).max() == 0
    # units: template units per coefficient unit, i.e. BFM basis values times the build's scale
    bfm = synthetic_bfm()
    # (nearly convex weights: Taubin smoothing around the nose may overshoot by a hair)
    assert np.abs(a["id_basis"]).max() <= np.abs(bfm["id_basis"]).max() * a["scale"] * 1.05
