"""Headless OpenGL rendering of a posed mesh (moderngl on EGL, Mesa llvmpipe on the CPU).

The renderer only rasterises: the caller projects the mesh with the weak
perspective camera (:func:`cariface.geometry.camera.project_points`, the numpy
twin of :func:`cariface.geometry.camera.project`) and hands over pixel positions,
camera-frame depth and normals. Pixel convention (docs/architecture.md): pixel
centres at integers, a point at pixel x maps to NDC ``(x + 0.5) / W * 2 - 1``;
GL's y axis points up, so y is mapped with the opposite sign.

One GL context per process (:func:`get_renderer`), reused for every draw;
framebuffers are cached per image size.
"""

from __future__ import annotations

from dataclasses import dataclass

import moderngl
import numpy as np
import scipy.sparse as sp
import torch

from cariface.geometry.normals import face_cross

_VERTEX_SHADER = """
#version 330
in vec3 in_pos;      // NDC
in vec3 in_normal;   // camera frame
in vec2 in_uv;       // paint-map coordinates
out vec3 v_normal;
out vec2 v_uv;
out float v_depth;
void main() {
    gl_Position = vec4(in_pos, 1.0);
    v_normal = in_normal;
    v_uv = in_uv;
    v_depth = in_pos.z;
}
"""

# Looks share one shader source; each (mode, aux) pair is compiled once per process
# with the mode as a constant: with `mode` a uniform, llvmpipe's draws were markedly slower,
# as if every look paid for all four shading models, the photo noise included. The pixels are the same either way (checked bit for bit).
_FRAGMENT_SHADER = """
#version 330
#define MODE @MODE@
#define AUX @AUX@
uniform sampler2D paint;
const int mode = MODE;       // 0 smooth painted, 1 cel, 2 ink, 3 photo
uniform vec3 light_dir;      // towards the light, camera frame
uniform vec3 light_col;
uniform vec3 fill_dir;
uniform float fill;
uniform float ambient;
uniform float spec;
uniform float shininess;
uniform float levels;
uniform float noise_amp;
uniform float noise_freq;
uniform float seed;
in vec3 v_normal;
in vec2 v_uv;
in float v_depth;
layout(location = 0) out vec4 f_color;
#if AUX
layout(location = 1) out vec4 f_aux;
#endif

float hash(vec2 p) {
    p = fract(p * vec2(123.34, 456.21) + seed);
    p += dot(p, p + 45.32);
    return fract(p.x * p.y);
}
float vnoise(vec2 p) {
    vec2 i = floor(p), f = fract(p);
    vec2 u = f * f * (3.0 - 2.0 * f);
    return mix(mix(hash(i), hash(i + vec2(1, 0)), u.x),
               mix(hash(i + vec2(0, 1)), hash(i + vec2(1, 1)), u.x), u.y);
}
void main() {
    vec3 n = normalize(v_normal);
    if (!gl_FrontFacing) n = -n;
    vec3 albedo = texture(paint, v_uv).rgb;
    float diff = max(dot(n, light_dir), 0.0);
    float diff2 = max(dot(n, fill_dir), 0.0) * fill;
    vec3 h = normalize(light_dir + vec3(0.0, 0.0, 1.0));
    float sp = pow(max(dot(n, h), 0.0), shininess) * spec;
    vec3 col;
    if (mode == 1) {
        float d = floor((diff + diff2) * levels + 0.5) / levels;
        col = albedo * (ambient + (1.0 - ambient) * d) * light_col + step(0.5, sp) * 0.35;
    } else if (mode == 2) {
        float lum = ambient + (1.0 - ambient) * (diff + diff2);
        col = vec3(clamp(lum, 0.0, 1.0));
    } else {
        vec3 a = albedo;
        if (mode == 3) {
            float nz = vnoise(v_uv * noise_freq) * 0.6 + vnoise(v_uv * noise_freq * 3.1) * 0.4;
            a *= 1.0 + noise_amp * (nz - 0.5) * 2.0;
        }
        col = a * (ambient + (1.0 - ambient) * (diff + diff2)) * light_col + sp * light_col;
    }
    f_color = vec4(clamp(col, 0.0, 1.0), 1.0);
#if AUX
    float luma = dot(albedo, vec3(0.299, 0.587, 0.114));
    f_aux = vec4(v_depth * 0.5 + 0.5, n.z * 0.5 + 0.5, luma, 1.0);
#endif
}
"""


@dataclass
class Shading:
    """Per-draw shading settings (all scalars unless noted).

    mode: 0 smooth painted, 1 flat cel, 2 ink (grey luminance only), 3 photo-like.
    light_dir, fill_dir: (3,) unit vectors towards the lights, camera frame (+z to viewer).
    light_col: (3,) RGB multiplier in [0, 1+].
    """

    mode: int = 0
    light_dir: tuple = (0.3, 0.4, 0.87)
    light_col: tuple = (1.0, 1.0, 1.0)
    fill_dir: tuple = (-0.5, 0.0, 0.87)
    fill: float = 0.2
    ambient: float = 0.35
    spec: float = 0.1
    shininess: float = 20.0
    levels: float = 3.0
    noise_amp: float = 0.0
    noise_freq: float = 60.0
    seed: float = 0.0


def boundary_loops(faces: np.ndarray, num_vertices: int) -> list[np.ndarray]:
    """Boundary loops of a triangle mesh, each an ordered (L,) array of vertex ids.

    Args:
        faces: (F, 3) int vertex ids.
        num_vertices: V.
    Returns:
        List of loops, longest first.
    """
    half = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    key = np.sort(half, axis=1)
    _, inv, cnt = np.unique(key, axis=0, return_inverse=True, return_counts=True)
    border = half[cnt[inv.ravel()] == 1]  # directed, as they appear in their one face
    nxt = dict(zip(border[:, 0].tolist(), border[:, 1].tolist()))
    loops, seen = [], set()
    for start in nxt:
        if start in seen:
            continue
        loop, cur = [], start
        while cur not in seen and cur in nxt:
            seen.add(cur)
            loop.append(cur)
            cur = nxt[cur]
        loops.append(np.asarray(loop, dtype=np.int64))
    loops.sort(key=len, reverse=True)
    return loops


class RenderMesh:
    """A template's triangles plus caps that close its inner holes (eyes, mouth).

    Holes would otherwise show the background through the eyes and mouth; each
    inner boundary loop gets a fan around one extra vertex at the loop's mean.
    The outer rim (the longest loop) stays open.

    Args:
        vertices: (V, 3) template vertices (for the caps' paint coordinates).
        faces: (F, 3) int64, counter-clockwise seen from +z.
    """

    def __init__(self, vertices: np.ndarray, faces: np.ndarray):
        faces = np.asarray(faces, dtype=np.int64)
        self.num_vertices = int(vertices.shape[0])
        loops = boundary_loops(faces, self.num_vertices)
        self.caps = loops[1:]
        extra = []
        for k, loop in enumerate(self.caps):
            c = self.num_vertices + k
            # the border edges run (a -> b) inside their face; the cap face uses (b, a) to keep orientation
            a, b = loop, np.roll(loop, -1)
            extra.append(np.stack([b, a, np.full_like(a, c)], axis=1))
        self.faces = np.concatenate([faces] + extra).astype(np.int32) if extra else faces.astype(np.int32)
        self._face_columns = tuple(np.ascontiguousarray(self.faces[:, k]) for k in range(3))
        n_all = self.num_vertices + len(self.caps)
        rows = np.repeat(np.arange(len(self.faces)), 3)
        # vertex-face incidence: vertex normals = incidence @ face normals (area weighted)
        self._incidence = sp.csr_matrix(
            (np.ones(rows.size, dtype=np.float32), (self.faces.ravel(), rows)), shape=(n_all, len(self.faces))
        )
        self._cap_mean = None
        if self.caps:
            r = np.concatenate([np.full(len(loop), k) for k, loop in enumerate(self.caps)])
            c = np.concatenate(self.caps)
            w = np.concatenate([np.full(len(loop), 1.0 / len(loop)) for loop in self.caps])
            self._cap_mean = sp.csr_matrix((w, (r, c)), shape=(len(self.caps), self.num_vertices))

    def extend(self, points: np.ndarray) -> np.ndarray:
        """(V, D) per-vertex values -> (V + caps, D), caps get their loop's mean."""
        if self._cap_mean is None:
            return points
        return np.concatenate([points, self._cap_mean @ points])

    def vertex_normals(self, points: np.ndarray) -> np.ndarray:
        """Unit area-weighted vertex normals, (V + caps, 3) points -> (V + caps, 3) float32."""
        # float32 is ample for shading and the contour test
        cols = np.ascontiguousarray(np.asarray(points, dtype=np.float32).T)
        vn = self._incidence @ np.stack(face_cross(cols, self._face_columns), axis=1)
        return vn / np.maximum(np.sqrt((vn * vn).sum(axis=1, keepdims=True)), 1e-12)


class Renderer:
    """A standalone GL context with one shader program per shading mode; see the module docstring."""

    def __init__(self):
        self._mgl = moderngl
        self.ctx = moderngl.create_standalone_context(backend="egl")
        self._progs: dict = {}
        self._fbos: dict = {}
        self._meshes: dict = {}
        self._tex = None

    def program(self, mode: int, aux: bool = True):
        """The compiled program of shading ``mode`` (0-3), writing the auxiliary buffer or not."""
        key = (int(mode), bool(aux))
        if key not in self._progs:
            if key[0] not in (0, 1, 2, 3):
                raise ValueError(f"shading mode must be 0, 1, 2 or 3, got {mode!r}")
            fs = _FRAGMENT_SHADER.replace("@MODE@", str(key[0])).replace("@AUX@", str(int(key[1])))
            self._progs[key] = self.ctx.program(vertex_shader=_VERTEX_SHADER, fragment_shader=fs)
        return self._progs[key]

    def _fbo(self, width: int, height: int):
        key = (width, height)
        if key not in self._fbos:
            color = self.ctx.texture((width, height), 4)
            aux = self.ctx.texture((width, height), 4)
            depth = self.ctx.depth_renderbuffer((width, height))
            self._fbos[key] = self.ctx.framebuffer(color_attachments=[color, aux], depth_attachment=depth)
        return self._fbos[key]

    def _mesh_buffers(self, mesh: RenderMesh, n: int, prog):
        """The mesh's vertex and index buffers (one pair per mesh) and its vertex array for ``prog``."""
        key = id(mesh)
        entry = self._meshes.get(key)
        if entry is None or entry[0] is not mesh:
            ibo = self.ctx.buffer(mesh.faces.astype("i4").tobytes())
            vbo = self.ctx.buffer(reserve=n * 8 * 4)
            entry = (mesh, vbo, ibo, {})
            self._meshes[key] = entry
        _, vbo, ibo, vaos = entry
        if id(prog) not in vaos:
            vaos[id(prog)] = self.ctx.vertex_array(
                prog, [(vbo, "3f 3f 2f", "in_pos", "in_normal", "in_uv")], index_buffer=ibo
            )
        return vbo, vaos[id(prog)]

    def _texture(self, paint: np.ndarray):
        h, w = paint.shape[:2]
        if self._tex is None or self._tex.size != (w, h):
            self._tex = self.ctx.texture((w, h), 3)
            self._tex.repeat_x = False
            self._tex.repeat_y = False
        self._tex.write(np.ascontiguousarray(paint, dtype=np.uint8).tobytes())
        return self._tex

    def draw(
        self,
        mesh: RenderMesh,
        pixels: np.ndarray,
        depth: np.ndarray,
        normals: np.ndarray,
        uv: np.ndarray,
        paint: np.ndarray,
        shading: Shading,
        size: tuple[int, int],
        aux: bool = True,
    ) -> tuple[np.ndarray, np.ndarray | None]:
        """Rasterise one mesh with depth test.

        Args:
            mesh: the RenderMesh (topology).
            pixels: (N, 2) crop pixels of the N = V + caps vertices.
            depth: (N,) camera-frame z, larger is nearer.
            normals: (N, 3) camera-frame unit normals.
            uv: (N, 2) paint-map coordinates in [0, 1] (row 0 of ``paint`` at v = 0).
            paint: (Ht, Wt, 3) uint8 albedo map.
            shading: :class:`Shading`.
            size: (width, height) of the image in pixels.
            aux: also read back the auxiliary buffer (else None is returned for it).
        Returns:
            color (H, W, 4) uint8 RGB + coverage alpha; aux (H, W, 4) uint8
            (depth, normal z, albedo luma, coverage), row 0 at the top.
        """
        width, height = int(size[0]), int(size[1])
        n = pixels.shape[0]
        if not (depth.shape == (n,) and normals.shape == (n, 3) and uv.shape == (n, 2)):
            raise ValueError(
                f"draw expects pixels (N,2), depth (N,), normals (N,3), uv (N,2); got "
                f"{pixels.shape}, {depth.shape}, {normals.shape}, {uv.shape}"
            )
        zmax = float(np.abs(depth).max()) * 1.01 + 1e-6
        data = np.empty((n, 8), dtype=np.float32)
        data[:, 0] = (pixels[:, 0] + 0.5) / width * 2.0 - 1.0
        data[:, 1] = 1.0 - (pixels[:, 1] + 0.5) / height * 2.0  # GL y is up
        data[:, 2] = -depth / zmax  # GL keeps the smaller NDC z; ours is nearer when larger
        data[:, 3:6] = normals
        data[:, 6:8] = uv
        p = self.program(shading.mode, aux)
        vbo, vao = self._mesh_buffers(mesh, n, p)
        vbo.write(data.tobytes())
        tex = self._texture(paint)
        fbo = self._fbo(width, height)
        fbo.use()
        fbo.clear(0.0, 0.0, 0.0, 0.0, depth=1.0)
        self.ctx.enable(self._mgl.DEPTH_TEST)
        self.ctx.disable(self._mgl.CULL_FACE)
        tex.use(0)
        p["paint"].value = 0
        for name in ("fill", "ambient", "spec", "shininess", "levels", "noise_amp", "noise_freq", "seed"):
            if name in p:
                p[name].value = float(getattr(shading, name))
        for name in ("light_dir", "light_col", "fill_dir"):
            if name in p:
                p[name].value = tuple(float(x) for x in getattr(shading, name))
        vao.render()
        color = np.frombuffer(fbo.read(components=4, attachment=0), np.uint8).reshape(height, width, 4)[::-1]
        if not aux:
            return np.ascontiguousarray(color), None
        extra = np.frombuffer(fbo.read(components=4, attachment=1), np.uint8).reshape(height, width, 4)[::-1]
        return np.ascontiguousarray(color), np.ascontiguousarray(extra)


_RENDERER: Renderer | None = None


def get_renderer() -> Renderer:
    """The process's renderer (created on first use, then reused)."""
    global _RENDERER
    if _RENDERER is None:
        _RENDERER = Renderer()
    return _RENDERER
