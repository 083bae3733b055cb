"""Tiny, self-contained fixtures for tests and benchmarks (no files, no network).

``tiny_template(n)``      a curved n x n grid "face" with 68 landmark ids and
                          (17, 4) contour candidates, wrapped in ``Template``.
``ToyFaceData``           a LightningDataModule whose batches follow the data
                          module's contract (image, landmarks, vertices,
                          has_vertices, name, domain, crop), made by projecting
                          randomly deformed template meshes under random poses.
"""

from __future__ import annotations

import lightning as L
import numpy as np
import torch
from torch.utils.data import DataLoader, Dataset

from cariface.geometry.camera import initial_pose, project
from cariface.geometry.template import Template


def _layout68() -> np.ndarray:
    """A rough frontal iBUG-68 layout in [-0.4, 0.4]^2 (y up), (68, 2)."""
    # jaw from the image-left temple over the chin to the image-right temple
    pts = [(-0.4 * np.cos(a - np.pi), 0.4 * np.sin(a) - 0.02) for a in np.linspace(np.pi, 2 * np.pi, 17)]
    pts += [(x, 0.22 + 0.03 * np.sin(np.pi * i / 4)) for i, x in enumerate(np.linspace(-0.33, -0.08, 5))]
    pts += [(x, 0.22 + 0.03 * np.sin(np.pi * i / 4)) for i, x in enumerate(np.linspace(0.08, 0.33, 5))]
    pts += [(0.0, y) for y in np.linspace(0.15, -0.02, 4)]
    pts += [(x, -0.06) for x in np.linspace(-0.08, 0.08, 5)]
    for cx in (-0.2, 0.2):
        ring = [(cx + 0.08 * np.cos(t), 0.12 + 0.035 * np.sin(t)) for t in np.linspace(np.pi, -np.pi, 7)[:6]]
        pts += ring
    pts += [(0.14 * np.cos(t), -0.2 + 0.06 * np.sin(t)) for t in np.linspace(np.pi, -np.pi, 13)[:12]]
    pts += [(0.09 * np.cos(t), -0.2 + 0.025 * np.sin(t)) for t in np.linspace(np.pi, -np.pi, 9)[:8]]
    return np.asarray(pts, dtype=np.float64)


def tiny_template(n: int = 25) -> Template:
    """A curved n x n grid mesh standing in for a face.

    Returns:
        Template with V = n*n vertices (template units, centred, y up, +z to
        the viewer), 2(n-1)^2 counter-clockwise triangles, 68 landmark ids
        (nearest grid vertices to a rough iBUG layout, distinct) and (17, 4)
        contour candidates (the landmark's grid row, from the outside in).
    """
    if n < 13 or n % 2 == 0:
        raise ValueError(f"tiny_template needs an odd n >= 13, got {n}")
    u = np.linspace(-0.5, 0.5, n)
    X, Y = np.meshgrid(u, u[::-1])  # row 0 at the top (y = +0.5)
    # the xy term keeps corner one-rings out of a plane (a separable z would not)
    Z = 0.35 * (1.0 - 1.6 * (X**2 + Y**2)) + 0.3 * X * Y
    verts = np.stack([X, Y, Z], -1).reshape(-1, 3)
    verts -= verts.mean(0)
    idx = np.arange(n * n).reshape(n, n)
    tris = []
    for i in range(n - 1):
        for j in range(n - 1):
            a, b, c, d = idx[i, j], idx[i, j + 1], idx[i + 1, j], idx[i + 1, j + 1]
            # alternating diagonals (n odd) give every corner vertex three
            # neighbours, so each one-ring spans 3D on the curved surface
            tris += [(a, c, d), (a, d, b)] if (i + j) % 2 == 0 else [(a, c, b), (b, c, d)]
    faces = np.asarray(tris, dtype=np.int64)
    lay = _layout68()
    used: set[int] = set()
    lm = []
    for p in lay:
        order = np.argsort(((verts[:, :2] - p) ** 2).sum(1))
        k = next(int(o) for o in order if int(o) not in used)
        used.add(k)
        lm.append(k)
    lm = np.asarray(lm, dtype=np.int64)
    cand = []
    for j in range(17):
        r, col = divmod(int(lm[j]), n)
        step = 1 if col < n // 2 else -1  # inwards
        cols = [min(max(col + step * (k - 1), 0), n - 1) for k in range(4)]  # one outside .. two inside
        cand.append([idx[r, cc] for cc in cols])
    cand = np.asarray(cand, dtype=np.int64)
    mirror = idx[:, ::-1].reshape(-1).astype(np.int64)
    return Template(verts, faces.astype(np.int64), lm, cand, mirror, name=f"tiny{n}")


class _ToySet(Dataset):
    def __init__(self, template: Template, num: int, image_size: int, seed: int, max_angle: float, deform: float):
        g = torch.Generator().manual_seed(seed)
        base = torch.as_tensor(template.vertices, dtype=torch.float64)
        # smooth global deformations: per-axis scale and a quadratic bend
        sc = 1.0 + deform * (torch.rand(num, 1, 3, generator=g, dtype=torch.float64) - 0.5)
        bend = deform * (torch.rand(num, 1, 1, generator=g, dtype=torch.float64) - 0.5)
        verts = base[None] * sc
        verts[..., 2] = verts[..., 2] + bend[..., 0] * verts[..., 0] ** 2
        verts = verts - verts.mean(1, keepdim=True)
        s0, tx, ty = initial_pose(template.vertices[template.landmarks], image_size)
        rot = (torch.rand(num, 3, generator=g, dtype=torch.float64) * 2 - 1) * max_angle
        s = s0 * (1 + 0.1 * (torch.rand(num, 1, generator=g, dtype=torch.float64) - 0.5))
        t = torch.tensor([tx, ty], dtype=torch.float64) + 0.05 * image_size * torch.randn(num, 2, generator=g, dtype=torch.float64)
        pose = torch.cat([s, rot, t], 1)
        lm = project(verts[:, torch.as_tensor(template.landmarks)], pose)
        H = image_size
        yy, xx = torch.meshgrid(torch.arange(H, dtype=torch.float64), torch.arange(H, dtype=torch.float64), indexing="ij")
        imgs = torch.zeros(num, 3, H, H)
        for i in range(num):  # a blob per landmark so the image carries the answer
            d2 = (xx[None] - lm[i, :, 0, None, None]) ** 2 + (yy[None] - lm[i, :, 1, None, None]) ** 2
            heat = torch.exp(-d2 / (2 * (0.03 * H) ** 2))
            imgs[i, 0] = heat[:17].sum(0).clamp(max=1).float()
            imgs[i, 1] = heat[17:48].sum(0).clamp(max=1).float()
            imgs[i, 2] = heat[48:].sum(0).clamp(max=1).float()
        self.images = (imgs - 0.45) / 0.25
        self.landmarks = lm.float()
        self.vertices = verts.float()
        self.pose = pose.float()
        self.H = H

    def __len__(self):
        return self.images.shape[0]

    def __getitem__(self, i):
        return {
            "image": self.images[i],
            "landmarks": self.landmarks[i],
            "vertices": self.vertices[i],
            "has_vertices": torch.tensor(True),
            "name": f"toy_{i:05d}",
            "domain": "artist",
            "crop": torch.tensor([0.0, 0.0, float(self.H), 1.0]),
        }


class ToyFaceData(L.LightningDataModule):
    """Toy data module following the batch contract of ``cariface.data``.

    Args:
        template: a Template; anything else (None, a spec string) means :func:`tiny_template`.
        num_train, num_val, num_test: split sizes.
        image_size: crop side in pixels.
        batch_size: loader batch size.
        max_angle: rotations drawn uniformly in [-max_angle, max_angle] per axis (radians).
        deform: strength of the random smooth deformations.
    """

    def __init__(self, template: Template | str | None = None, num_train: int = 8, num_val: int = 4, num_test: int = 4,
                 image_size: int = 64, batch_size: int = 4, max_angle: float = 0.3, deform: float = 0.3, seed: int = 0):
        super().__init__()
        # a string spec (from a shared `template:` config key) still means the tiny template
        self.template = template if isinstance(template, Template) else tiny_template()
        self.sizes = (num_train, num_val, num_test)
        self.image_size = image_size
        self.batch_size = batch_size
        self.max_angle = max_angle
        self.deform = deform
        self.seed = seed
        self.sets: dict = {}

    def setup(self, stage: str | None = None) -> None:
        if not self.sets:
            for k, (name, n) in enumerate(zip(("train", "val", "test"), self.sizes)):
                self.sets[name] = _ToySet(self.template, n, self.image_size, self.seed + k, self.max_angle, self.deform)

    def train_meshes(self) -> np.ndarray:
        """(N, V, 3) float64 training meshes (for the PCA)."""
        self.setup()
        return self.sets["train"].vertices.double().numpy()

    def train_landmarks(self) -> np.ndarray:
        """(N, 68, 2) float64 training landmarks, crop pixels (for the L-PCA basis)."""
        self.setup()
        return self.sets["train"].landmarks.double().numpy()

    def train_dataloader(self):
        return DataLoader(self.sets["train"], batch_size=self.batch_size, shuffle=True, num_workers=0)

    def val_dataloader(self):
        return DataLoader(self.sets["val"], batch_size=self.batch_size, num_workers=0)

    def test_dataloader(self):
        return DataLoader(self.sets["test"], batch_size=self.batch_size, num_workers=0)

