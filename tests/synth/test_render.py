"""The renderer draws meshes exactly where cariface.geometry.camera.project puts them."""

from __future__ import annotations

import math

import numpy as np
import torch

from cariface.geometry import camera
from cariface.geometry.camera import project_points
from cariface.synth.render import RenderMesh, Shading, boundary_loops, get_renderer

FLAT = Shading(mode=0, ambient=1.0, fill=0.0, spec=0.0)  # colour = albedo exactly


def _pose(yaw_deg, pitch_deg, roll_deg, s, tx, ty):
    R = camera.euler_to_matrix(*(torch.tensor(math.radians(a), dtype=torch.float64) for a in (yaw_deg, pitch_deg, roll_deg)))
    return camera.make_pose(s, R, torch.tensor([tx, ty], dtype=torch.float64)).numpy()


def _draw(mesh, verts, pose, size, colour=(200, 60, 30)):
    ext = mesh.extend(verts)
    pix, depth, R = project_points(ext, pose)
    normals = mesh.vertex_normals(ext) @ R.T
    paint = np.empty((8, 8, 3), np.uint8)
    paint[:] = colour
    uv = np.full((len(ext), 2), 0.5)
    return get_renderer().draw(mesh, pix, depth, normals, uv, paint, FLAT, (size, size)), pix


def test_project_points_matches_camera_project(toy_model):
    v = toy_model.template.vertices
    pose = _pose(35, -10, 12, 80.0, 40.3, 50.7)
    pix, depth, _ = project_points(v, pose)
    ref = camera.project(torch.as_tensor(v)[None], torch.as_tensor(pose)[None])[0].numpy()
    np.testing.assert_allclose(pix, ref, atol=1e-9)
    np.testing.assert_allclose(depth, camera.camera_depth(torch.as_tensor(v)[None], torch.as_tensor(pose)[None])[0].numpy(), atol=1e-12)


def test_triangle_covers_exactly_the_pixel_centres_inside():
    # one triangle, frontal; pixel (j, i) is covered iff its centre lies inside
    v = np.array([[-0.4, -0.3, 0.0], [0.45, -0.2, 0.0], [0.0, 0.42, 0.0]])
    mesh = RenderMesh(v, np.array([[0, 1, 2]]))
    pose = _pose(0, 0, 0, 70.0, 31.3, 33.6)
    (color, _), pix = _draw(mesh, v, pose, 64)
    covered = color[..., 3] > 0
    yy, xx = np.mgrid[0:64, 0:64].astype(np.float64)
    a, b, c = pix[0], pix[1], pix[2]

    def edge(p, q):  # signed distance (pixels) of each pixel centre from edge p->q
        d = q - p
        return ((xx - p[0]) * d[1] - (yy - p[1]) * d[0]) / np.hypot(*d)

    e = np.stack([edge(a, b), edge(b, c), edge(c, a)])
    area = (b - a)[0] * (c - a)[1] - (b - a)[1] * (c - a)[0]
    e = e * np.sign(area)  # inside: every edge distance negative, whatever the winding
    inside = (e < -0.05).all(0)
    outside = (e > 0.05).any(0)
    assert covered[inside].all()
    assert not covered[outside].any()
    assert np.array_equal(color[inside][:, :3].mean(0).round(), [200, 60, 30])


def test_mesh_lands_where_projected(toy_model):
    tpl = toy_model.template
    mesh = RenderMesh(tpl.vertices, tpl.faces)
    pose = _pose(20, 8, -10, 60.0, 47.2, 45.8)
    (color, aux), pix = _draw(mesh, tpl.vertices, pose, 96)
    mask = color[..., 3] > 0
    ys, xs = np.nonzero(mask)
    lo, hi = pix[: tpl.num_vertices].min(0), pix[: tpl.num_vertices].max(0)
    # covered pixels' centres span the projected vertices' box to within a pixel
    assert abs(xs.min() - lo[0]) <= 1.0 and abs(xs.max() - hi[0]) <= 1.0
    assert abs(ys.min() - lo[1]) <= 1.0 and abs(ys.max() - hi[1]) <= 1.0
    nose = pix[tpl.landmarks[30]]
    x, y = int(round(nose[0])), int(round(nose[1]))
    assert mask[y, x] and np.array_equal(color[y, x, :3], [200, 60, 30])
    assert not mask[2, 2] and not mask[93, 93]
    assert aux[y, x, 3] == 255


def test_depth_test_keeps_the_nearer_surface():
    # two overlapping squares: the nearer (z = +0.2) one is red; drawn second and first
    sq = np.array([[-0.5, -0.5], [0.5, -0.5], [0.5, 0.5], [-0.5, 0.5]])
    for near_first in (True, False):
        zs = (0.2, -0.2) if near_first else (-0.2, 0.2)
        v = np.concatenate([np.c_[sq, np.full(4, zs[0])], np.c_[sq * 0.8, np.full(4, zs[1])]])
        f = np.array([[0, 1, 2], [0, 2, 3], [4, 5, 6], [4, 6, 7]])
        mesh = RenderMesh(v, f)
        pose = _pose(0, 0, 0, 40.0, 31.5, 31.5)
        pix, depth, R = project_points(v, pose)
        paint = np.zeros((2, 2, 3), np.uint8)
        paint[:, 0] = (255, 0, 0)  # u < 0.5 red
        paint[:, 1] = (0, 0, 255)  # u > 0.5 blue
        near = 0 if near_first else 4
        uv = np.full((8, 2), 0.75)
        uv[near:near + 4, 0] = 0.25
        color, _ = get_renderer().draw(mesh, pix, depth, np.tile([0, 0, 1.0], (8, 1)), uv, paint, FLAT, (64, 64))
        assert tuple(color[32, 32, :3]) == (255, 0, 0)


def test_holes_are_capped():
    # a square with a square hole: the cap closes the hole, the outer rim stays open
    outer = np.array([[-1, -1], [1, -1], [1, 1], [-1, 1]], float)
    inner = outer * 0.4
    v = np.c_[np.concatenate([outer, inner]), np.zeros(8)]
    f = []
    for k in range(4):
        a, b, c, d = k, (k + 1) % 4, 4 + (k + 1) % 4, 4 + k
        f += [[a, b, c], [a, c, d]]
    f = np.array(f)
    loops = boundary_loops(f, 8)
    assert sorted(len(x) for x in loops) == [4, 4]
    mesh = RenderMesh(v, f)
    assert len(mesh.caps) == 1
    (color, _), _ = _draw(mesh, v, _pose(0, 0, 0, 20.0, 31.5, 31.5), 64)
    assert color[32, 32, 3] == 255 and color[1, 1, 3] == 0


def test_each_shading_mode_has_its_own_program_and_ink_is_grey():
    # the mode is compiled into the program: a wrong mode must not silently fall back to another
    v = np.array([[-0.4, -0.3, 0.0], [0.45, -0.2, 0.0], [0.0, 0.42, 0.0]])
    mesh = RenderMesh(v, np.array([[0, 1, 2]]))
    pose = _pose(0, 0, 0, 70.0, 31.3, 33.6)
    ext = mesh.extend(v)
    pix, depth, R = project_points(ext, pose)
    normals = mesh.vertex_normals(ext) @ R.T
    paint = np.full((8, 8, 3), (200, 60, 30), np.uint8)
    uv = np.full((len(ext), 2), 0.5)
    r = get_renderer()
    inside = None
    colours = {}
    for mode in (0, 1, 2, 3):
        sh = Shading(mode=mode, ambient=1.0, fill=0.0, spec=0.0)
        color, aux = r.draw(mesh, pix, depth, normals, uv, paint, sh, (64, 64), aux=mode != 3)
        inside = color[..., 3] > 0 if inside is None else inside
        colours[mode] = color[inside][:, :3].astype(int)
        assert (aux is None) == (mode == 3)
    assert r.program(0) is not r.program(2) and r.program(0) is r.program(0)
    assert np.abs(colours[0] - [200, 60, 30]).max() <= 1  # full ambient: the albedo
    grey = colours[2]
    assert (grey[:, 0] == grey[:, 1]).all() and (grey[:, 1] == grey[:, 2]).all() and grey.min() >= 254
    assert np.abs(colours[3] - [200, 60, 30]).max() <= 1  # no noise asked for
    try:
        r.program(4)
    except ValueError as e:
        assert "mode" in str(e)
    else:
        raise AssertionError("mode 4 was accepted")
