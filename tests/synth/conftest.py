"""A tiny procedural face model (about 1k vertices) so the synth tests run offline and fast."""

from __future__ import annotations

import numpy as np
import pytest

from cariface.assets import FaceModel
from cariface.geometry.template import Template

N_THETA, N_Y = 33, 31
THETA = np.deg2rad(np.linspace(-80.0, 80.0, N_THETA))
Y = np.linspace(-0.6, 0.6, N_Y)

# iBUG-68 positions on the toy surface: (angle in degrees, height)
_LM = [(-75 * np.cos(np.pi * k / 16), 0.2 - 0.7 * np.sin(np.pi * k / 16)) for k in range(17)]
_LM += [(t, 0.35 + 0.03 * np.sin(np.pi * i / 4)) for i, t in enumerate(np.linspace(-40, -8, 5))]
_LM += [(t, 0.35 + 0.03 * np.sin(np.pi * i / 4)) for i, t in enumerate(np.linspace(8, 40, 5))]
_LM += [(0, 0.25), (0, 0.15), (0, 0.05), (0, -0.05)]
_LM += [(t, -0.12) for t in (-10, -5, 0, 5, 10)]
_LM += [(-31, 0.22), (-25, 0.26), (-19, 0.26), (-13, 0.22), (-19, 0.18), (-25, 0.18)]
_LM += [(13, 0.22), (19, 0.26), (25, 0.26), (31, 0.22), (25, 0.18), (19, 0.18)]
_LM += [(-18, -0.28), (-11, -0.24), (-5, -0.22), (0, -0.23), (5, -0.22), (11, -0.24), (18, -0.28),
        (11, -0.33), (5, -0.35), (0, -0.36), (-5, -0.35), (-11, -0.33)]
_LM += [(-15, -0.28), (-5, -0.27), (0, -0.27), (5, -0.27), (15, -0.28), (5, -0.3), (0, -0.3), (-5, -0.3)]


def _node(theta_deg: float, y: float) -> int:
    j = int(np.argmin(np.abs(THETA - np.deg2rad(theta_deg))))
    i = int(np.argmin(np.abs(Y - y)))
    return i * N_THETA + j


def toy_face_model() -> FaceModel:
    """Cylinder-like face patch with a nose, iBUG landmarks, contour candidates, mirror and bases."""
    th, yy = np.meshgrid(THETA, Y)  # (N_Y, N_THETA)
    r = 0.5 * (1.0 - 0.3 * yy**2)
    nose = 0.12 * np.exp(-((th / 0.15) ** 2 + ((yy - 0.05) / 0.15) ** 2))
    x, z = (r + nose) * np.sin(th), (r + nose) * np.cos(th)
    v = np.stack([x, yy, z], -1).reshape(-1, 3)
    v = v - v.mean(0)
    faces = []
    for i in range(N_Y - 1):
        for j in range(N_THETA - 1):
            a, b, c, d = i * N_THETA + j, i * N_THETA + j + 1, (i + 1) * N_THETA + j + 1, (i + 1) * N_THETA + j
            faces += [[a, b, c], [a, c, d]]
    lm = np.array([_node(t, y) for t, y in _LM], dtype=np.int64)
    cand = []
    for k in range(17):
        t, y = _LM[k]
        side = np.sign(t) if abs(t) > 1e-6 else 1.0
        back = 80.0 * side
        front = 0.7 * t if abs(t) > 1e-6 else 0.0
        cand.append([_node(a, y) for a in np.linspace(back, front, 5)] if abs(t) > 1e-6 else [_node(0, y)] * 5)
    mirror = np.array([i * N_THETA + (N_THETA - 1 - j) for i in range(N_Y) for j in range(N_THETA)], dtype=np.int64)
    tpl = Template(v, np.array(faces, dtype=np.int64), lm, np.array(cand, dtype=np.int64), mirror, name="toy",
                   extras={"grid_columns": N_THETA})
    X, Yv, Z = v[:, 0], v[:, 1], v[:, 2]
    zero = np.zeros_like(X)
    fields = [
        np.stack([X * Yv, zero, zero], 1), np.stack([zero, Yv**2, zero], 1),
        np.stack([zero, zero, np.exp(-(X**2 + Yv**2) / 0.1)], 1), np.stack([X, zero, 0.3 * X**2], 1),
    ]
    id_basis = np.stack([f / np.linalg.norm(f) for f in fields])
    mouth = np.exp(-((X / 0.2) ** 2 + ((Yv + 0.3) / 0.15) ** 2))
    below = 1.0 / (1.0 + np.exp((Yv + 0.28) / 0.04))  # smooth: a step would tear triangles
    exp_fields = [np.stack([zero, -mouth * below, zero], 1), np.stack([0.5 * X * mouth, zero, zero], 1)]
    exp_basis = np.stack([0.1 * f / np.abs(f).max() for f in exp_fields])
    return FaceModel(tpl, id_basis, np.full(4, 0.3), exp_basis, np.full(2, 0.2))


@pytest.fixture(scope="session")
def toy_model() -> FaceModel:
    return toy_face_model()


@pytest.fixture(scope="session")
def toy_npz(tmp_path_factory, toy_model):
    p = tmp_path_factory.mktemp("toy") / "toy_face.npz"
    t = toy_model.template
    np.savez(p, vertices=t.vertices, faces=t.faces, landmarks=t.landmarks, contour_candidates=t.contour_candidates,
             mirror=t.mirror, id_basis=toy_model.id_basis, id_std=toy_model.id_std,
             exp_basis=toy_model.exp_basis, exp_std=toy_model.exp_std)
    return p
