"""Readers for the on-disk dataset layouts and the per-sample file formats.

Three layouts are understood (docs/data.md has the full description):

* the CaricatureFace release layout: list files ``{train,test}_{images,landmarks,vertex}.txt``
  holding one path per line, relative to the list file's folder (or absolute);
  the reference test set layout (``test.txt`` + ``images/NAME`` +
  ``landmarks_gt/NAME.npy``) is accepted in place of the test lists;
* the Caricature-Data layout: ``N.jpg`` / ``N.png`` next to ``N.txt`` (68 lines ``x y``),
  possibly in sub-folders, no meshes;
* the synthetic world (``cariface.synth``) writes the release layout plus
  ``meta/STEM.json`` holding the sample's ``domain``.

Landmark files are small and validated when a split is read; images and vertex
payloads are read lazily by the dataset (vertex ``.npy`` headers are checked eagerly).
"""

from __future__ import annotations

import hashlib
import json
import os
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
from PIL import Image, UnidentifiedImageError

from cariface.geometry.landmarks import NUM_LANDMARKS
from cariface.geometry.template import read_obj
from cariface.utils.files import atomic_path

IMAGE_SUFFIXES = (".jpg", ".jpeg", ".png", ".bmp", ".tif", ".tiff", ".webp")


@dataclass(frozen=True)
class SampleRecord:
    """One sample of a split, before any pixels are read.

    Attributes:
        name: unique name within the dataset (the image path relative to the root, or its stem).
        image_path: the image file.
        landmarks: (68, 2) float64, pixel (x, y) in the image, pixel centres at integers.
        vertex_path: the (3, V) / (V, 3) ``.npy`` or ``.obj`` mesh file, or None.
        domain: where the sample comes from ("artist", "augmented", "release", ...).
    """

    name: str
    image_path: Path
    landmarks: np.ndarray
    vertex_path: Path | None = None
    domain: str = "unknown"


class BadSampleError(ValueError):
    """A sample file is missing, unreadable or has the wrong content (a ValueError)."""


class FaceOutsideImageError(BadSampleError):
    """A sample's landmarks (or a face box) lie wholly outside its image."""


def skip_reason(err: BaseException) -> str:
    """The short reason under which a skipped sample is counted in reports.

    ``missing_file`` (FileNotFoundError, dangling link), ``outside_image``
    (:class:`FaceOutsideImageError`), ``unreadable`` (any other bad file).
    """
    if isinstance(err, FileNotFoundError):
        return "missing_file"
    if isinstance(err, FaceOutsideImageError):
        return "outside_image"
    return "unreadable"


# ----------------------------------------------------------------------------- per-file readers


def read_image(path: str | Path) -> np.ndarray:
    """Read an image file as 8-bit RGB.

    Grey, grey+alpha, RGBA (alpha dropped, not composited), palette and 16-bit
    images are converted.

    Args:
        path: image file.
    Returns:
        (H, W, 3) uint8 RGB.
    Raises:
        FileNotFoundError: the file does not exist.
        BadSampleError: the file cannot be decoded as an image.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"image file not found: {path}")
    buf = np.fromfile(str(path), dtype=np.uint8)
    try:
        img = cv2.imdecode(buf, cv2.IMREAD_UNCHANGED) if buf.size else None
    except cv2.error:
        img = None
    if img is None:
        # cv2 cannot decode some palette / exotic files that PIL reads.
        img = _read_with_pil(path)
    return to_rgb8(img, source=str(path))


def _read_with_pil(path: Path) -> np.ndarray:
    try:
        with Image.open(path) as im:
            im.load()
            if im.mode in ("P", "PA", "CMYK", "YCbCr", "LAB", "HSV", "1"):
                im = im.convert("RGBA" if "transparency" in im.info or im.mode == "PA" else "RGB")
            arr = np.asarray(im)
    except (UnidentifiedImageError, OSError, ValueError) as err:
        raise BadSampleError(f"cannot decode image file {path}: expected a readable image ({err})") from None
    # PIL gives RGB(A); to_rgb8 expects OpenCV's BGR(A) order for colour images.
    if arr.ndim == 3 and arr.shape[2] >= 3:
        arr = arr[..., [2, 1, 0] + list(range(3, arr.shape[2]))]
    return arr


def to_rgb8(img: np.ndarray, source: str = "image") -> np.ndarray:
    """Convert a decoded OpenCV image (grey, BGR or BGRA, 8/16-bit or float) to RGB uint8.

    Args:
        img: (H, W), (H, W, 1), (H, W, 2), (H, W, 3) or (H, W, 4); channels in BGR order.
        source: name used in error messages.
    Returns:
        (H, W, 3) uint8 RGB.
    """
    img = np.asarray(img)
    if img.ndim not in (2, 3) or img.size == 0:
        raise BadSampleError(f"{source}: expected an (H, W[, C]) image, got shape {img.shape}")
    if img.dtype == np.uint16:
        img = (img.astype(np.float32) * (255.0 / 65535.0) + 0.5).astype(np.uint8)
    elif img.dtype in (np.float32, np.float64):
        scale = 255.0 if float(np.nanmax(img)) <= 1.0 else 1.0
        img = np.clip(np.nan_to_num(img) * scale + 0.5, 0, 255).astype(np.uint8)
    elif img.dtype != np.uint8:
        raise BadSampleError(f"{source}: unsupported pixel type {img.dtype}, expected 8/16-bit")
    if img.ndim == 2:
        return cv2.cvtColor(img, cv2.COLOR_GRAY2RGB)
    c = img.shape[2]
    if c == 1:
        return cv2.cvtColor(img[..., 0], cv2.COLOR_GRAY2RGB)
    if c == 2:  # grey + alpha
        return cv2.cvtColor(np.ascontiguousarray(img[..., 0]), cv2.COLOR_GRAY2RGB)
    if c == 3:
        return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)
    if c == 4:
        return cv2.cvtColor(img, cv2.COLOR_BGRA2RGB)
    raise BadSampleError(f"{source}: expected 1-4 channels, got {c}")


def read_landmarks(path: str | Path) -> np.ndarray:
    """Read a 68-point landmark file.

    Args:
        path: ``.npy`` holding (68, 2) (or (2, 68)) pixel (x, y), or a plain text file
            (e.g. ``.txt``) of 68 lines ``x y``.
    Returns:
        (68, 2) float64 pixel (x, y), finite.
    Raises:
        FileNotFoundError: missing file.
        BadSampleError: unreadable, wrong shape/count, or NaN/inf values.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"landmark file not found: {path}")
    try:
        if path.suffix.lower() == ".npy":
            arr = np.load(path, allow_pickle=False)
        else:
            arr = np.loadtxt(path, dtype=np.float64, ndmin=2)
    except (ValueError, OSError, EOFError) as err:
        raise BadSampleError(f"cannot read landmark file {path}: expected (68, 2) values ({err})") from None
    arr = np.asarray(arr, dtype=np.float64)
    if arr.shape == (2, NUM_LANDMARKS):
        arr = arr.T
    if arr.shape != (NUM_LANDMARKS, 2):
        raise BadSampleError(f"landmark file {path}: expected shape (68, 2) (68 points x, y), got {arr.shape}")
    if not np.isfinite(arr).all():
        raise BadSampleError(f"landmark file {path}: expected finite values, found NaN/inf")
    if np.ptp(arr, axis=0).max() <= 0:
        raise BadSampleError(f"landmark file {path}: all 68 points coincide, expected distinct points")
    return np.ascontiguousarray(arr)


def read_vertices(path: str | Path, num_vertices: int | None = None) -> np.ndarray:
    """Read one mesh's vertices.

    Args:
        path: ``.npy`` of shape (3, V) (the release format) or (V, 3) with V != 3,
            or an ``.obj`` file (read with ``cariface.geometry.template.read_obj``).
        num_vertices: expected V, or None to accept any.
    Returns:
        (V, 3) float64, template units, canonical frame.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"vertex file not found: {path}")
    if path.suffix.lower() == ".obj":
        try:
            v = np.asarray(read_obj(path)[0], dtype=np.float64)
        except (ValueError, OSError) as err:
            raise BadSampleError(f"cannot read vertex file {path}: {err}") from None
    else:
        try:
            v = np.asarray(np.load(path, allow_pickle=False), dtype=np.float64)
        except (ValueError, OSError, EOFError) as err:
            raise BadSampleError(f"cannot read vertex file {path}: expected a (3, V) .npy ({err})") from None
    # The release stores (3, V); (V, 3) is accepted too. A (3, 3) array is read as (3, V).
    if path.suffix.lower() != ".obj" and v.ndim == 2 and v.shape[0] == 3:
        v = v.T
    if v.ndim != 2 or v.shape[1] != 3 or (num_vertices is not None and v.shape[0] != num_vertices):
        raise BadSampleError(
            f"vertex file {path}: expected (3, {num_vertices or 'V'}) or ({num_vertices or 'V'}, 3), got {v.shape}"
        )
    if not np.isfinite(v).all():
        raise BadSampleError(f"vertex file {path}: expected finite values, found NaN/inf")
    return np.ascontiguousarray(v)


def check_vertex_file(path: Path, num_vertices: int | None) -> int:
    """Check a vertex file's shape without reading its payload (``.npy`` header only).

    Args:
        path: vertex file.
        num_vertices: expected V or None.
    Returns:
        V of the file (-1 for ``.obj`` files, which are only checked when read).
    """
    if not path.is_file():
        raise FileNotFoundError(f"vertex file not found: {path}")
    if path.suffix.lower() != ".npy":
        return -1
    try:
        shape = np.load(path, mmap_mode="r", allow_pickle=False).shape
    except (ValueError, OSError, EOFError) as err:
        raise BadSampleError(f"cannot read vertex file {path}: expected a (3, V) .npy ({err})") from None
    if len(shape) == 2 and shape[0] == 3:
        v = shape[1]
    elif len(shape) == 2 and shape[1] == 3:
        v = shape[0]
    else:
        raise BadSampleError(f"vertex file {path}: expected (3, V) or (V, 3), got {shape}")
    if num_vertices is not None and v != num_vertices:
        raise BadSampleError(f"vertex file {path}: expected {num_vertices} vertices, got shape {shape}")
    return int(v)


# ----------------------------------------------------------------------------- split helpers


def stable_fraction(name: str, salt: str = "") -> float:
    """A number in [0, 1) fixed by ``name`` (a hash, independent of file order or platform)."""
    digest = hashlib.sha1(f"{salt}{name}".encode()).digest()
    return int.from_bytes(digest[:8], "big") / 2.0**64


def hash_split(names: list[str], fraction: float, salt: str = "") -> np.ndarray:
    """Deterministic subset of names by hash.

    Args:
        names: N sample names.
        fraction: share in [0, 1] that goes to the held-out part.
        salt: makes different splits (e.g. test vs validation) independent.
    Returns:
        (N,) bool, True for the held-out part.
    """
    if not 0.0 <= fraction <= 1.0:
        raise ValueError(f"split fraction must be in [0, 1], got {fraction}")
    return np.array([stable_fraction(n, salt) < fraction for n in names], dtype=bool)


class _Collector:
    """Gathers bad-sample errors when skipping, re-raises them otherwise."""

    def __init__(self, on_bad_sample: str):
        if on_bad_sample not in ("error", "skip"):
            raise ValueError(f"on_bad_sample must be 'error' or 'skip', got {on_bad_sample!r}")
        self.skip = on_bad_sample == "skip"
        self.skipped: list[str] = []

    def __call__(self, name: str, err: Exception) -> None:
        if not self.skip:
            raise err
        self.skipped.append(f"{name}: {err}")


def _read_list(path: Path) -> list[Path]:
    lines = [ln.strip() for ln in path.read_text().splitlines()]
    return [p if p.is_absolute() else path.parent / p for p in (Path(ln) for ln in lines if ln)]


def _domain_from_meta(root: Path, image_path: Path, default: str) -> str:
    meta = root / "meta" / f"{image_path.stem}.json"
    if not meta.is_file():
        return default
    try:
        data = json.loads(meta.read_text())
    except (ValueError, OSError) as err:
        raise BadSampleError(f"meta file {meta}: expected a JSON object with 'domain' ({err})") from None
    if not isinstance(data, dict):
        raise BadSampleError(f"meta file {meta}: expected a JSON object, got {type(data).__name__}")
    return str(data.get("domain", default))


# ----------------------------------------------------------------------------- layouts


def read_release(
    root: str | Path,
    split: str,
    on_bad_sample: str = "error",
    num_vertices: int | None = None,
    domain: str = "release",
) -> tuple[list[SampleRecord], list[str]]:
    """Read one split of the CaricatureFace release layout (also what ``cariface.synth`` writes).

    Args:
        root: folder holding ``{split}_images.txt`` and ``{split}_landmarks.txt`` (and
            optionally ``{split}_vertex.txt``). For ``split="test"`` the reference test set
            layout (``test.txt`` + ``images/`` + ``landmarks_gt/NAME.npy``) is accepted too.
        split: "train" or "test".
        on_bad_sample: "error" raises on the first bad sample, "skip" leaves it out.
        num_vertices: expected V of vertex files (None: take the first file's V).
        domain: domain of samples without ``meta/STEM.json``.
    Returns:
        (records, skipped) where skipped lists "name: reason" for left-out samples.
    """
    root = Path(root)
    if not root.is_dir():
        raise FileNotFoundError(f"dataset root not found: {root}")
    img_list = root / f"{split}_images.txt"
    if not img_list.is_file():
        if split == "test" and (root / "test.txt").is_file():
            return read_reference_testset(root, on_bad_sample)
        raise FileNotFoundError(f"{img_list} not found: expected the CaricatureFace release layout")
    lm_list = root / f"{split}_landmarks.txt"
    if not lm_list.is_file():
        raise FileNotFoundError(f"{lm_list} not found (needed next to {img_list.name})")
    images, lms = _read_list(img_list), _read_list(lm_list)
    if len(images) != len(lms):
        raise ValueError(f"{img_list} has {len(images)} lines but {lm_list} has {len(lms)}: expected equal counts")
    vtx_list = root / f"{split}_vertex.txt"
    verts: list[Path | None] = [None] * len(images)
    if vtx_list.is_file():
        verts = list(_read_list(vtx_list))
        if len(verts) != len(images):
            raise ValueError(f"{vtx_list} has {len(verts)} lines but {img_list} has {len(images)}: expected equal")
    bad = _Collector(on_bad_sample)
    out: list[SampleRecord] = []
    for img, lm, vp in zip(images, lms, verts):
        name = _relative_name(img, root)
        try:
            landmarks = read_landmarks(lm)
            if vp is not None:
                v = check_vertex_file(vp, num_vertices)
                if num_vertices is None and v > 0:
                    num_vertices = v
            out.append(SampleRecord(name, img, landmarks, vp, _domain_from_meta(root, img, domain)))
        except (ValueError, FileNotFoundError) as err:
            bad(name, err)
    return out, bad.skipped


def _relative_name(path: Path, root: Path) -> str:
    try:
        return path.resolve().relative_to(root.resolve()).as_posix()
    except ValueError:
        return path.name


def _find_image(folder: Path, name: str) -> Path:
    """``folder/name`` if it exists, else ``folder/name.<image suffix>``."""
    p = folder / name
    if p.is_file():
        return p
    for suf in IMAGE_SUFFIXES:
        q = folder / f"{name}{suf}"
        if q.is_file():
            return q
    raise FileNotFoundError(f"image for {name!r} not found in {folder} (tried {name} and {name}.jpg/.png/...)")


def read_reference_testset(root: str | Path, on_bad_sample: str = "error") -> tuple[list[SampleRecord], list[str]]:
    """Read the reference test set layout: ``test.txt`` names, ``images/NAME.jpg``, ``landmarks_gt/NAME.jpg.npy``.

    Names may carry the image suffix or not; ``landmarks_gt/NAME.npy`` is accepted too.

    Args:
        root: the test set folder.
        on_bad_sample: "error" or "skip".
    Returns:
        (records, skipped); records have no vertices and domain "release".
    """
    root = Path(root)
    names = [ln.strip() for ln in (root / "test.txt").read_text().splitlines() if ln.strip()]
    bad = _Collector(on_bad_sample)
    out = []
    for n in names:
        try:
            img = _find_image(root / "images", n)
            lm_path = root / "landmarks_gt" / f"{img.name}.npy"
            if not lm_path.is_file() and (root / "landmarks_gt" / f"{n}.npy").is_file():
                lm_path = root / "landmarks_gt" / f"{n}.npy"
            lm = read_landmarks(lm_path)
            out.append(SampleRecord(n, img, lm, None, "release"))
        except (ValueError, FileNotFoundError) as err:
            bad(n, err)
    return out, bad.skipped


def _list_images(root: Path) -> tuple[list[Path], list[tuple[str, Exception]]]:
    """Image entries under ``root`` (dangling links and unreadable files included, so they get counted)
    and the sub-folders that could not be listed, as ``(name, error)``."""
    images: list[Path] = []
    unlisted: list[tuple[str, Exception]] = []

    def on_error(err: OSError) -> None:
        where = Path(err.filename) if err.filename else root
        name = where.relative_to(root).as_posix() if where != root and root in where.parents else str(where)
        unlisted.append((f"{name}/", BadSampleError(f"folder {where} cannot be listed: {err.strerror or err}")))

    for folder, dirs, files in os.walk(root, onerror=on_error):  # like rglob: linked folders not followed
        dirs.sort()
        for f in files:  # os.walk lists dangling links among the files
            p = Path(folder) / f
            if p.suffix.lower() in IMAGE_SUFFIXES:
                images.append(p)
    return sorted(images), unlisted


def _check_entry(path: Path) -> None:
    """FileNotFoundError for a dangling link, BadSampleError for an entry that is not a readable file."""
    if path.is_symlink() and not path.exists():
        raise FileNotFoundError(f"image {path} is a dangling symbolic link (to {os.readlink(path)})")
    if not path.is_file():
        raise BadSampleError(f"image {path} is not a regular file")
    if not os.access(path, os.R_OK):
        raise BadSampleError(f"image {path} is not readable (permissions)")


def read_caricature_data(
    root: str | Path,
    split: str,
    test_fraction: float = 0.2,
    test_list: str | Path | None = None,
    on_bad_sample: str = "error",
) -> tuple[list[SampleRecord], list[str]]:
    """Read the Caricature-Data layout: images with a same-stem ``.txt`` of 68 lines ``x y``.

    Sub-folders are searched recursively. Without ``test_list`` the split is a hash of
    each sample's name (its path relative to ``root``), so it does not depend on file order.

    Args:
        root: the folder.
        split: "train", "test" or "all".
        test_fraction: share of samples in the test split when there is no test list.
        test_list: optional file of names (relative image paths or stems), one per line.
        on_bad_sample: "error" or "skip".
    Returns:
        (records, skipped); records have no vertices and domain "caricature_data".
    """
    root = Path(root)
    if not root.is_dir():
        raise FileNotFoundError(f"dataset root not found: {root}")
    images, unlisted = _list_images(root)
    if not images and not unlisted:
        raise FileNotFoundError(f"no images ({', '.join(IMAGE_SUFFIXES)}) found under {root}")
    names = [p.relative_to(root).as_posix() for p in images]
    if split == "all":
        is_test = np.zeros(len(names), dtype=bool)
        keep = np.ones(len(names), dtype=bool)
    else:
        if test_list is not None:
            listed = {ln.strip() for ln in Path(test_list).read_text().splitlines() if ln.strip()}
            is_test = np.array([n in listed or Path(n).stem in listed for n in names], dtype=bool)
        else:
            is_test = hash_split(names, test_fraction, salt="test:")
        if split == "test":
            keep = is_test
        elif split == "train":
            keep = ~is_test
        else:
            raise ValueError(f"split must be 'train', 'test' or 'all', got {split!r}")
    bad = _Collector(on_bad_sample)
    for name, err in unlisted:  # folders that could not be listed: their images are unknown
        bad(name, err)
    out = []
    for img, name, k in zip(images, names, keep):
        if not k:
            continue
        try:
            _check_entry(img)
            lm = read_landmarks(img.with_suffix(".txt"))
            out.append(SampleRecord(name, img, lm, None, "caricature_data"))
        except (ValueError, FileNotFoundError) as err:
            bad(name, err)
    return out, bad.skipped


# ----------------------------------------------------------------------------- writers


def _atomic_write(path: Path, write) -> Path:
    """Call ``write(tmp_path)`` on a temporary file next to ``path``, then move it into place."""
    with atomic_path(path) as tmp:
        write(tmp)
    return Path(path)


def write_landmarks(path: str | Path, landmarks: np.ndarray) -> Path:
    """Write a landmark file atomically (``.npy`` float64, or text ``x y`` lines for other suffixes).

    Args:
        path: destination.
        landmarks: (68, 2) pixel (x, y).
    Returns:
        the path; :func:`read_landmarks` reads it back.
    """
    lm = np.asarray(landmarks, dtype=np.float64)
    if lm.shape != (NUM_LANDMARKS, 2) or not np.isfinite(lm).all():
        raise ValueError(f"landmarks for {path} must be finite (68, 2), got {lm.shape}")
    path = Path(path)
    if path.suffix.lower() == ".npy":
        def write(tmp: Path) -> None:
            with open(tmp, "wb") as fh:
                np.save(fh, lm)
    else:
        def write(tmp: Path) -> None:
            np.savetxt(tmp, lm, fmt="%.6f")
    return _atomic_write(path, write)


def write_vertices(path: str | Path, vertices: np.ndarray) -> Path:
    """Write one mesh's vertices atomically in the release format, a (3, V) float64 ``.npy``.

    Args:
        path: destination ``.npy``.
        vertices: (V, 3) template units.
    Returns:
        the path; :func:`read_vertices` reads it back as (V, 3).
    """
    v = np.asarray(vertices, dtype=np.float64)
    if v.ndim != 2 or v.shape[1] != 3:
        raise ValueError(f"vertices for {path} must have shape (V, 3), got {v.shape}")

    def write(tmp: Path) -> None:
        with open(tmp, "wb") as fh:
            np.save(fh, np.ascontiguousarray(v.T))

    return _atomic_write(Path(path), write)


def write_release_lists(
    root: str | Path,
    split: str,
    images: list,
    landmarks: list,
    vertices: list | None = None,
) -> list[Path]:
    """Write the list files of one split of the release layout, each atomically.

    Args:
        root: dataset folder.
        split: "train" or "test".
        images, landmarks, vertices: equally long lists of paths (absolute, or relative to
            ``root``); paths inside ``root`` are written relative to it.
    Returns:
        the list files written.
    """
    root = Path(root)
    cols = {"images": images, "landmarks": landmarks}
    if vertices is not None:
        cols["vertex"] = vertices
    if len({len(c) for c in cols.values()}) != 1:
        raise ValueError(f"{split} lists must be equally long, got {[len(c) for c in cols.values()]}")
    out = []
    for key, paths in cols.items():
        lines = []
        for p in map(Path, paths):
            if p.is_absolute():
                try:
                    p = p.resolve().relative_to(root.resolve())
                except ValueError:
                    pass  # outside root: keep it absolute
            lines.append(p.as_posix())
        text = "".join(f"{ln}\n" for ln in lines)
        out.append(_atomic_write(root / f"{split}_{key}.txt", lambda tmp, t=text: tmp.write_text(t)))
    return out
