"""The reference mesh (template) and its readers and writers.

    Template(
        vertices: (V, 3) float64 ndarray, template units, centroid at origin,
                  y up, +z towards the viewer, RMS radius about 0.5,
        faces: (F, 3) int64 ndarray, counter-clockwise seen from outside (+z),
        landmarks: (68,) int64 ndarray or None, iBUG-68 order, 0-based vertex ids,
        contour_candidates: (17, K) int64 ndarray or None, row j = candidates of
                  contour landmark j, ordered back of the face -> front,
        mirror: (V,) int64 ndarray or None, left/right mirror vertex of each vertex,
        name: str,
    )

    read_template(folder | mean_face.obj path) -> Template   ("bfm" and other specs: cariface.assets.load_template)
    read_obj(path) -> (vertices (V,3) float64, faces (F,3) int64)
    write_obj(path, vertices, faces)        # atomic; read_obj(write_obj(x)) == x
    validate_mesh(vertices, faces, name) -> MeshReport
    write_template_folder(tpl, folder)      # inverse of read_template(folder)
    template_to_tensors(tpl) / template_from_tensors(d)   # the checkpoint entry (dict of tensors)

A template folder uses the CaricatureFace layout (all ids 0-based vertex indices
into mean_face.obj, plain text, whitespace separated):

    mean_face.obj   the mesh (required)
    best_68.txt     68 landmark vertex ids in iBUG-68 order, one per line (optional)
    parallel.txt    17 rows of K silhouette candidate ids, row j for contour
                    landmark j, ordered back of the face -> front (optional)
    mirror.txt      V ids, the mirror vertex of each vertex (optional)

Orientation: validation checks that the faces are *consistently* oriented (every
interior edge traversed in opposite directions by its two triangles), not their
absolute direction. The CaricatureFace reference mesh and the built-in template
are both counter-clockwise seen from +z (outward).
"""

from __future__ import annotations

import hashlib
import math
import os
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import NamedTuple

import numpy as np
import scipy.sparse as sp
import torch
from scipy.sparse.csgraph import connected_components

from .landmarks import NUM_CONTOUR, NUM_LANDMARKS

MESH_FILE = "mean_face.obj"
LANDMARK_FILE = "best_68.txt"
CANDIDATE_FILE = "parallel.txt"
MIRROR_FILE = "mirror.txt"


def _check_ids(ids: np.ndarray, num_vertices: int, what: str) -> None:
    if ids.size and (ids.min() < 0 or ids.max() >= num_vertices):
        raise ValueError(f"{what}: vertex ids must lie in [0, {num_vertices}), got range [{ids.min()}, {ids.max()}]")


def _as_ids(x, what: str) -> np.ndarray:
    a = np.asarray(x)
    if a.dtype.kind not in "iu":
        if a.dtype.kind == "f" and a.size and np.all(np.isfinite(a)) and np.all(a == np.round(a)):
            a = a.astype(np.int64)
        elif a.size:
            raise ValueError(f"{what}: expected integer vertex ids, got dtype {a.dtype}")
    return np.ascontiguousarray(a, dtype=np.int64)


@dataclass(frozen=True)
class Template:
    """A fixed-topology reference mesh with its semantic vertex ids (shapes in the module docstring).

    Arrays are converted to float64 / int64 on construction and checked for shape and index range
    (ValueError otherwise). Counts (68 landmarks, 17 candidate rows) are checked by the file readers.
    """

    vertices: np.ndarray
    faces: np.ndarray
    landmarks: np.ndarray | None = None
    contour_candidates: np.ndarray | None = None
    mirror: np.ndarray | None = None
    name: str = "template"
    extras: dict = field(default_factory=dict, compare=False, repr=False)

    def __post_init__(self) -> None:
        v = np.ascontiguousarray(self.vertices, dtype=np.float64)
        if v.ndim != 2 or v.shape[1] != 3:
            raise ValueError(f"Template {self.name!r}: vertices must have shape (V, 3), got {v.shape}")
        f = _as_ids(self.faces, f"Template {self.name!r} faces")
        if f.ndim != 2 or f.shape[1] != 3:
            raise ValueError(f"Template {self.name!r}: faces must have shape (F, 3), got {f.shape}")
        _check_ids(f, len(v), f"Template {self.name!r} faces")
        object.__setattr__(self, "vertices", v)
        object.__setattr__(self, "faces", f)
        if self.landmarks is not None:
            lm = _as_ids(self.landmarks, f"Template {self.name!r} landmarks")
            if lm.ndim != 1:
                raise ValueError(f"Template {self.name!r}: landmarks must have shape (68,), got {lm.shape}")
            _check_ids(lm, len(v), f"Template {self.name!r} landmarks")
            object.__setattr__(self, "landmarks", lm)
        if self.contour_candidates is not None:
            cc = _as_ids(self.contour_candidates, f"Template {self.name!r} contour_candidates")
            if cc.ndim != 2:
                raise ValueError(f"Template {self.name!r}: contour_candidates must have shape (17, K), got {cc.shape}")
            _check_ids(cc, len(v), f"Template {self.name!r} contour_candidates")
            object.__setattr__(self, "contour_candidates", cc)
        if self.mirror is not None:
            m = _as_ids(self.mirror, f"Template {self.name!r} mirror")
            if m.shape != (len(v),):
                raise ValueError(f"Template {self.name!r}: mirror must have shape ({len(v)},), got {m.shape}")
            _check_ids(m, len(v), f"Template {self.name!r} mirror")
            object.__setattr__(self, "mirror", m)

    @property
    def num_vertices(self) -> int:
        return int(self.vertices.shape[0])

    @property
    def num_faces(self) -> int:
        return int(self.faces.shape[0])

    @property
    def landmark_vertices(self) -> np.ndarray:
        """(68, 3) float64 positions of the landmark vertices (ValueError if the template has none)."""
        if self.landmarks is None:
            raise ValueError(f"Template {self.name!r} has no landmark ids")
        return self.vertices[self.landmarks]

    def validate(self) -> "MeshReport":
        """Check the mesh (see :func:`validate_mesh`) and return its report."""
        return validate_mesh(self.vertices, self.faces, self.name)

    def with_vertices(self, vertices: np.ndarray) -> "Template":
        """The same topology and ids with new (V, 3) vertex positions."""
        v = np.asarray(vertices, dtype=np.float64)
        if v.shape != self.vertices.shape:
            raise ValueError(f"vertices must have shape {self.vertices.shape}, got {v.shape}")
        return Template(v, self.faces, self.landmarks, self.contour_candidates, self.mirror, self.name,
                        dict(self.extras))

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Template):
            return NotImplemented

        def same(a, b) -> bool:
            if a is None or b is None:
                return a is None and b is None
            return a.shape == b.shape and bool(np.array_equal(a, b))

        return (self.name == other.name and same(self.vertices, other.vertices) and same(self.faces, other.faces)
                and same(self.landmarks, other.landmarks)
                and same(self.contour_candidates, other.contour_candidates) and same(self.mirror, other.mirror))

    __hash__ = None  # type: ignore[assignment]  # arrays are mutable


# --------------------------------------------------------------------------- OBJ


def read_obj(path: str | os.PathLike) -> tuple[np.ndarray, np.ndarray]:
    """Read the vertices and faces of a Wavefront OBJ file.

    Understands ``v x y z [w | r g b]`` and ``f`` records with ``i``, ``i/t``, ``i//n`` or ``i/t/n``
    entries (1-based, negative = relative to the end); polygons with more than three corners are
    fan-triangulated. Normals, texture coordinates, groups and materials are ignored.

    Returns:
        vertices: (V, 3) float64; faces: (F, 3) int64, 0-based.
    Raises:
        FileNotFoundError: no such file. ValueError: a malformed line, a non-finite coordinate or an
        out-of-range index (the message names the file and line), or no vertices.
    """
    p = Path(path)
    if not p.is_file():
        raise FileNotFoundError(f"OBJ file {p} does not exist")
    verts: list[tuple[float, float, float]] = []
    faces: list[tuple[int, int, int]] = []
    with open(p, encoding="utf-8", errors="replace") as fh:
        for lineno, line in enumerate(fh, 1):
            parts = line.split("#", 1)[0].split()
            if not parts:
                continue
            tag = parts[0]
            if tag == "v":
                if len(parts) < 4:
                    raise ValueError(f"{p}:{lineno}: vertex needs 3 coordinates, got {line.strip()!r}")
                try:
                    xyz = (float(parts[1]), float(parts[2]), float(parts[3]))
                except ValueError:
                    raise ValueError(f"{p}:{lineno}: vertex coordinates are not numbers: {line.strip()!r}") from None
                if not all(math.isfinite(c) for c in xyz):
                    raise ValueError(f"{p}:{lineno}: vertex has a non-finite coordinate: {line.strip()!r}")
                verts.append(xyz)
            elif tag == "f":
                if len(parts) < 4:
                    raise ValueError(f"{p}:{lineno}: face needs at least 3 vertices, got {line.strip()!r}")
                idx = []
                for tok in parts[1:]:
                    head = tok.split("/", 1)[0]
                    try:
                        i = int(head)
                    except ValueError:
                        raise ValueError(f"{p}:{lineno}: bad face index {tok!r}") from None
                    if i == 0:
                        raise ValueError(f"{p}:{lineno}: face index 0 (OBJ indices are 1-based)")
                    # Negative indices count back from the vertices read so far.
                    j = i - 1 if i > 0 else len(verts) + i
                    if j < 0:
                        raise ValueError(f"{p}:{lineno}: face index {i} refers before the first vertex")
                    idx.append(j)
                for k in range(1, len(idx) - 1):
                    faces.append((idx[0], idx[k], idx[k + 1]))
    if not verts:
        raise ValueError(f"OBJ file {p} has no vertices")
    v = np.asarray(verts, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
    if f.size and f.max() >= len(v):
        bad = int(np.argmax(f.max(axis=1) >= len(v)))
        raise ValueError(f"{p}: face {bad} refers to vertex {int(f[bad].max()) + 1} (1-based) but the file has "
                         f"{len(v)} vertices")
    return v, f


def _atomic_write_text(path: Path, text: str) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=path.name + ".", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "w", encoding="utf-8", newline="\n") as f:
            f.write(text)
        os.chmod(tmp, 0o644)  # mkstemp makes 0600 files
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def write_obj(path: str | os.PathLike, vertices: np.ndarray, faces: np.ndarray) -> Path:
    """Write an OBJ file atomically (temp file in the same folder, then rename).

    Args:
        vertices: (V, 3) float, written with 17 significant digits so that :func:`read_obj`
            gives back the identical float64 values.
        faces: (F, 3) int, 0-based (written 1-based).
    Returns:
        the path written.
    """
    p = Path(path)
    v = np.asarray(vertices, dtype=np.float64)
    f = _as_ids(faces, f"write_obj({p}) faces")
    if v.ndim != 2 or v.shape[1] != 3:
        raise ValueError(f"write_obj({p}): vertices must have shape (V, 3), got {v.shape}")
    if f.ndim != 2 or f.shape[1] != 3:
        raise ValueError(f"write_obj({p}): faces must have shape (F, 3), got {f.shape}")
    if not np.all(np.isfinite(v)):
        raise ValueError(f"write_obj({p}): vertices contain NaN or inf")
    _check_ids(f, len(v), f"write_obj({p}) faces")
    lines = [f"# {len(v)} vertices, {len(f)} faces\n"]
    lines += [f"v {x!r} {y!r} {z!r}\n" for x, y, z in v.tolist()]
    lines.append(_face_lines(f))
    _atomic_write_text(p, "".join(lines))
    return p


_FACE_LINES: dict[bytes, str] = {}


def _face_lines(f: np.ndarray) -> str:
    """The ``f a b c`` lines of (F, 3) int64 0-based triangles, cached by content.

    Every mesh a checkpoint writes has the template's triangles: formatting their
    11k lines took a third of writing an OBJ (12 of 36 ms), hashing them takes 0.3.
    """
    key = hashlib.blake2b(f.tobytes(), digest_size=16).digest() + repr(f.shape).encode()
    text = _FACE_LINES.get(key)
    if text is None:
        text = "".join(f"f {a} {b} {c}\n" for a, b, c in (f + 1).tolist())
        if len(_FACE_LINES) >= 8:  # a few templates per process at most
            _FACE_LINES.clear()
        _FACE_LINES[key] = text
    return text


# --------------------------------------------------------------------------- validation


class MeshReport(NamedTuple):
    """Summary of a valid mesh: counts, connected components (over faces), boundary loop lengths (edges)."""

    num_vertices: int
    num_faces: int
    components: int
    boundary_loops: tuple[int, ...]
    unreferenced_vertices: int


def validate_mesh(vertices: np.ndarray, faces: np.ndarray, name: str = "mesh") -> MeshReport:
    """Check that (vertices, faces) is a clean, consistently oriented triangle mesh (boundaries allowed).

    Args:
        vertices: (V, 3) float, finite. faces: (F, 3) int, 0-based.
        name: used in error messages (a file name or argument name).
    Returns:
        MeshReport(num_vertices, num_faces, components, boundary_loops, unreferenced_vertices).
    Raises:
        ValueError naming ``name`` for: wrong shapes or dtype, NaN/inf, indices out of range, degenerate
        triangles (a repeated index or zero area), non-manifold edges (in more than two triangles),
        inconsistent orientation (an edge traversed in the same direction by two triangles), boundary
        vertices where several boundary loops touch.
    """
    v = np.asarray(vertices)
    f = np.asarray(faces)
    if v.ndim != 2 or v.shape[1] != 3 or v.dtype.kind not in "fiu":
        raise ValueError(f"{name}: vertices must be a numeric (V, 3) array, got shape {v.shape} dtype {v.dtype}")
    if f.ndim != 2 or f.shape[1] != 3 or f.dtype.kind not in "iu":
        raise ValueError(f"{name}: faces must be an integer (F, 3) array, got shape {f.shape} dtype {f.dtype}")
    if len(f) == 0:
        raise ValueError(f"{name}: mesh has no faces")
    v = v.astype(np.float64)
    f = f.astype(np.int64)
    if not np.all(np.isfinite(v)):
        bad = int(np.argmax(~np.isfinite(v).all(axis=1)))
        raise ValueError(f"{name}: vertex {bad} is not finite ({v[bad].tolist()})")
    if f.min() < 0 or f.max() >= len(v):
        raise ValueError(f"{name}: face indices must lie in [0, {len(v)}), got [{f.min()}, {f.max()}]")
    rep = (f[:, 0] == f[:, 1]) | (f[:, 1] == f[:, 2]) | (f[:, 2] == f[:, 0])
    if rep.any():
        i = int(np.argmax(rep))
        raise ValueError(f"{name}: face {i} repeats a vertex {f[i].tolist()} ({int(rep.sum())} such faces)")
    area2 = np.linalg.norm(np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]]), axis=1)
    scale = float(np.ptp(v[np.unique(f)], axis=0).max()) or 1.0
    zero = area2 <= 1e-12 * scale**2
    if zero.any():
        i = int(np.argmax(zero))
        raise ValueError(f"{name}: face {i} {f[i].tolist()} has zero area ({int(zero.sum())} such faces)")

    directed = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
    key = np.sort(directed, axis=1)
    uniq, inv, cnt = np.unique(key, axis=0, return_inverse=True, return_counts=True)
    inv = inv.ravel()
    if (cnt > 2).any():
        e = uniq[int(np.argmax(cnt > 2))]
        raise ValueError(f"{name}: non-manifold edge {e.tolist()} is shared by {int(cnt.max())} triangles "
                         f"({int((cnt > 2).sum())} such edges)")
    _, dcnt = np.unique(directed, axis=0, return_counts=True)
    if (dcnt > 1).any():
        raise ValueError(f"{name}: inconsistent orientation: {int((dcnt > 1).sum())} edges are traversed in the "
                         f"same direction by both their triangles")

    # Components over faces sharing an edge.
    nf = len(f)
    fid = np.tile(np.arange(nf), 3)
    inc = sp.coo_matrix((np.ones(3 * nf), (fid, inv)), shape=(nf, len(uniq))).tocsr()
    ncomp, _ = connected_components(inc @ inc.T, directed=False)

    # Boundary loops: boundary edges keep their face's direction, so each boundary vertex has exactly
    # one outgoing boundary edge unless loops touch there.
    bmask = (cnt == 1)[inv]
    bedges = directed[bmask]
    loops: list[int] = []
    if len(bedges):
        starts, counts = np.unique(bedges[:, 0], return_counts=True)
        if (counts > 1).any():
            vtx = int(starts[int(np.argmax(counts > 1))])
            raise ValueError(f"{name}: boundary loops touch at vertex {vtx} (non-manifold vertex)")
        nxt = dict(zip(bedges[:, 0].tolist(), bedges[:, 1].tolist()))
        seen: set[int] = set()
        for s in nxt:
            if s in seen:
                continue
            length, cur = 0, s
            while cur not in seen:
                seen.add(cur)
                cur = nxt.get(cur, -1)
                length += 1
                if cur == -1:
                    raise ValueError(f"{name}: open boundary chain at vertex {s}")
            loops.append(length)
    unref = int(len(v) - len(np.unique(f)))
    return MeshReport(len(v), nf, int(ncomp), tuple(sorted(loops, reverse=True)), unref)


# --------------------------------------------------------------------------- template folders


def _read_id_file(path: Path) -> list[list[int]]:
    rows = []
    with open(path, encoding="utf-8") as fh:
        for lineno, line in enumerate(fh, 1):
            parts = line.split("#", 1)[0].split()
            if not parts:
                continue
            try:
                rows.append([int(t) for t in parts])
            except ValueError:
                raise ValueError(f"{path}:{lineno}: expected integer vertex ids, got {line.strip()!r}") from None
    return rows


def _read_landmarks(path: Path, nv: int) -> np.ndarray:
    ids = np.array([i for row in _read_id_file(path) for i in row], dtype=np.int64)
    if ids.shape != (NUM_LANDMARKS,):
        raise ValueError(f"{path}: expected {NUM_LANDMARKS} landmark vertex ids (0-based, one per line), "
                         f"got {ids.size}")
    _check_ids(ids, nv, str(path))
    return ids


def _read_candidates(path: Path, nv: int) -> np.ndarray:
    rows = _read_id_file(path)
    if len(rows) != NUM_CONTOUR:
        raise ValueError(f"{path}: expected {NUM_CONTOUR} rows of silhouette candidates, got {len(rows)}")
    lens = {len(r) for r in rows}
    if len(lens) != 1:
        raise ValueError(f"{path}: every row must hold the same number of ids, got lengths {sorted(lens)}")
    cc = np.array(rows, dtype=np.int64)
    _check_ids(cc, nv, str(path))
    return cc


def _read_mirror(path: Path, nv: int) -> np.ndarray:
    m = np.array([i for row in _read_id_file(path) for i in row], dtype=np.int64)
    if m.shape != (nv,):
        raise ValueError(f"{path}: expected {nv} mirror ids (one per vertex), got {m.size}")
    _check_ids(m, nv, str(path))
    if not np.array_equal(m[m], np.arange(nv)):
        raise ValueError(f"{path}: the mirror map must be an involution (mirror[mirror[i]] == i)")
    return m


def read_template(path: str | os.PathLike) -> Template:
    """Read a template from a folder in the CaricatureFace layout or a mesh file.

    Args:
        path: a folder (see the module docstring) or the path of an ``.obj`` file (its
            folder is searched for the optional id files). The built-in ``"bfm"`` and the
            other specs are resolved by :func:`cariface.assets.load_template`, above geometry.
    Returns:
        Template; landmarks / contour_candidates / mirror are None where their file is absent.
    Raises:
        FileNotFoundError: no such folder/file, or no mean_face.obj in the folder.
        ValueError: a malformed mesh or id file (the message names the file).
    """
    spec = path
    p = Path(spec).expanduser()
    if p.is_dir():
        folder, mesh = p, p / MESH_FILE
        if not mesh.is_file():
            raise FileNotFoundError(f"template folder {p} has no {MESH_FILE}")
        name = p.name
    elif p.is_file():
        if p.suffix.lower() != ".obj":
            raise ValueError(f"template {p}: expected a folder or an .obj file")
        folder, mesh, name = p.parent, p, p.stem if p.name != MESH_FILE else p.parent.name
    else:
        raise FileNotFoundError(f"template {spec!s} is neither an existing folder nor an .obj file")
    v, f = read_obj(mesh)
    validate_mesh(v, f, str(mesh))
    nv = len(v)
    lm = _read_landmarks(folder / LANDMARK_FILE, nv) if (folder / LANDMARK_FILE).is_file() else None
    cc = _read_candidates(folder / CANDIDATE_FILE, nv) if (folder / CANDIDATE_FILE).is_file() else None
    mi = _read_mirror(folder / MIRROR_FILE, nv) if (folder / MIRROR_FILE).is_file() else None
    return Template(v, f, lm, cc, mi, name=name or "template", extras={"source": str(mesh)})


def write_template_folder(tpl: Template, folder: str | os.PathLike) -> Path:
    """Write ``tpl`` in the CaricatureFace layout (mean_face.obj + the id files it has), each file atomically.

    ``read_template(folder)`` gives back an equal Template (name = the folder's name).
    Returns the folder.
    """
    out = Path(folder)
    out.mkdir(parents=True, exist_ok=True)
    write_obj(out / MESH_FILE, tpl.vertices, tpl.faces)
    if tpl.landmarks is not None:
        _atomic_write_text(out / LANDMARK_FILE, "".join(f"{i}\n" for i in tpl.landmarks.tolist()))
    if tpl.contour_candidates is not None:
        _atomic_write_text(out / CANDIDATE_FILE,
                           "".join(" ".join(map(str, r)) + "\n" for r in tpl.contour_candidates.tolist()))
    if tpl.mirror is not None:
        _atomic_write_text(out / MIRROR_FILE, "".join(f"{i}\n" for i in tpl.mirror.tolist()))
    return out


_TENSOR_KEYS = ("vertices", "faces", "landmarks", "contour_candidates", "mirror")


def template_to_tensors(template: Template) -> dict:
    """Template -> ``{"name": str, key: tensor}`` (the checkpoint entry; loads with ``weights_only=True``)."""
    out: dict = {"name": str(template.name)}
    for key in _TENSOR_KEYS:
        val = getattr(template, key)
        if val is not None:
            out[key] = torch.as_tensor(np.asarray(val))
    return out


def template_from_tensors(entry) -> Template:
    """Inverse of :func:`template_to_tensors` (ValueError when vertices or faces are missing)."""
    if "vertices" not in entry or "faces" not in entry:
        raise ValueError("checkpoint template entry lacks vertices/faces")

    def get(key, dtype):
        return None if key not in entry else np.asarray(entry[key].cpu().numpy(), dtype=dtype)

    return Template(
        vertices=get("vertices", np.float64), faces=get("faces", np.int64), landmarks=get("landmarks", np.int64),
        contour_candidates=get("contour_candidates", np.int64), mirror=get("mirror", np.int64),
        name=str(entry.get("name", "template")),
    )
