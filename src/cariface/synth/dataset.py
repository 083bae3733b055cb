"""Writing the synthetic world to disk in the CaricatureFace release layout.

    DIR/dataset.json                      settings, counts, versions ("complete": true at the end)
    DIR/train_images.txt train_landmarks.txt train_vertex.txt   (paths relative to DIR)
    DIR/test_images.txt  test_landmarks.txt  test_vertex.txt
    DIR/images/NNNNNN.jpg                 RGB (JPEG quality 95 like the release; .png with image_format=png)
    DIR/landmarks/NNNNNN.npy              (68, 2) float64 crop pixels
    DIR/vertices/NNNNNN.npy               (3, V) float64 canonical frame, zero mean
    DIR/meta/NNNNNN.json                  pose, yaw/pitch/roll, domain, look, split, ...
    DIR/template/                         cariface.geometry.template.write_template_folder

Resumable: a sample's meta json is written last and atomically (temp file +
os.replace), as the sample's commit marker; a re-run skips samples whose meta
exists and rewrites the others whole. The list files are rewritten at the end (atomically)
from the committed samples only.
"""

from __future__ import annotations

import io
import json
import logging
import os
import time
from pathlib import Path

import multiprocessing as mp

import cv2
import numpy as np
import torch
from tqdm import tqdm

from cariface.assets.conventions import with_contour_top
from cariface.geometry.template import write_template_folder
from cariface.utils.cache import ContentHash
from cariface.utils.files import atomic_write_bytes, file_lock

from .head_extras import FOREHEAD_OFF
from .shapes import LATE_EXAGGERATION
from .world import (GENERATOR_VERSION, LATE_DEFAULTS, RUNTIME_KEYS, SynthWorld, assignment, default_cache_root,
                    merge_settings, resolve_face_model)

SUBDIRS = ("images", "landmarks", "vertices", "meta")
LIST_FILES = {
    "train": ("train_images.txt", "train_landmarks.txt", "train_vertex.txt"),
    "test": ("test_images.txt", "test_landmarks.txt", "test_vertex.txt"),
}


def sample_name(index: int) -> str:
    """File stem of sample ``index``: six digits (more when needed)."""
    return f"{index:06d}"


def _npy_bytes(a: np.ndarray) -> bytes:
    buf = io.BytesIO()
    np.save(buf, a, allow_pickle=False)
    return buf.getvalue()


def image_name(index: int, settings: dict) -> str:
    """Path of sample ``index``'s image relative to the dataset folder."""
    return f"images/{sample_name(index)}.{settings['image_format']}"


def write_sample(out: Path, sample, settings: dict) -> None:
    """Write one sample's four files, the meta json last.

    Args:
        out: dataset folder (its subfolders exist).
        sample: a :class:`cariface.synth.world.Sample`.
        settings: merged settings (``image_format``, ``jpeg_quality``, ``png_compression``).
    """
    name = sample_name(sample.index)
    if settings["image_format"] == "jpg":
        params = [cv2.IMWRITE_JPEG_QUALITY, int(settings["jpeg_quality"])]
    else:
        params = [cv2.IMWRITE_PNG_COMPRESSION, int(settings["png_compression"])]
    ok, data = cv2.imencode(f".{settings['image_format']}", cv2.cvtColor(sample.image, cv2.COLOR_RGB2BGR), params)
    if not ok:
        raise RuntimeError(f"{settings['image_format']} encoding failed for sample {name}")
    # The data files are written in place and the meta json atomically, last: a
    # sample without its meta is neither listed nor kept (a resume rewrites it),
    # so a half-written data file is never seen, and three temp-file renames are saved.
    (out / image_name(sample.index, settings)).write_bytes(data.tobytes())
    (out / "landmarks" / f"{name}.npy").write_bytes(_npy_bytes(np.ascontiguousarray(sample.landmarks, dtype=np.float64)))
    (out / "vertices" / f"{name}.npy").write_bytes(_npy_bytes(np.ascontiguousarray(sample.vertices.T, dtype=np.float64)))
    atomic_write_bytes(out / "meta" / f"{name}.json", json.dumps(sample.meta, indent=1).encode())


def _settings_record(settings: dict) -> dict:
    out = {k: v for k, v in settings.items()
           if k not in RUNTIME_KEYS and not (k in LATE_DEFAULTS and v == LATE_DEFAULTS[k])}
    if "exaggeration" in out:
        out["exaggeration"] = {dom: {k: v for k, v in fields.items()
                                     if not (k in LATE_EXAGGERATION and v == LATE_EXAGGERATION[k])}
                               for dom, fields in out["exaggeration"].items()}
    if "head" in out:
        out["head"] = {k: v for k, v in out["head"].items() if not (k in FOREHEAD_OFF and v == FOREHEAD_OFF[k])}
    return out


# ------------------------------------------------------------ workers
_WORLD: SynthWorld | None = None
_OUT: Path | None = None


def _init_worker(settings: dict, seed: int, out: str, face_model) -> None:
    global _WORLD, _OUT
    # One worker per core: intra-op thread pools in each worker (torch, OpenCV,
    # llvmpipe's rasteriser threads) would only contend with the other workers
    # for the same cores; with llvmpipe rendering in the calling thread two
    # workers make about 5% more samples per second. Set before the GL context
    # exists; a value the user exported wins.
    torch.set_num_threads(1)
    cv2.setNumThreads(1)
    os.environ.setdefault("LP_NUM_THREADS", "0")
    _WORLD = SynthWorld(settings, seed, face_model)
    _OUT = Path(out)


def _chunks(todo: list[int], batch: int) -> list[list[int]]:
    """Pending indices grouped by their fixed chunk (index // batch), so the batched
    shape decode sees the same batch whatever was already done."""
    groups: dict[int, list[int]] = {}
    for i in todo:
        groups.setdefault(i // batch, []).append(i)
    return [groups[k] for k in sorted(groups)]


def _full_chunk(indices: list[int], batch: int, n: int) -> list[int]:
    c = indices[0] // batch
    return list(range(c * batch, min((c + 1) * batch, n)))


def _run_chunk_in_process(world: SynthWorld, out: Path, indices: list[int], batch: int, n: int) -> int:
    full = _full_chunk(indices, batch, n)
    want = set(indices)
    # decode the whole fixed chunk (same numbers as a fresh run), write the missing ones
    samples = world.make(full) if len(full) != len(indices) else world.make(indices)
    for s in samples:
        if s.index in want:
            write_sample(out, s, world.settings)
    return len(indices)


def _work_chunk_full(args: tuple[list[int], int, int]) -> int:
    indices, batch, n = args
    assert _WORLD is not None and _OUT is not None
    return _run_chunk_in_process(_WORLD, _OUT, indices, batch, n)


def write_lists(out: Path, num_samples: int, seed: int, settings: dict) -> dict:
    """(Re)write the six list files from the committed samples; returns the counts."""
    lines: dict[str, list[list[str]]] = {k: [[], [], []] for k in LIST_FILES}
    counts = {f"{sp}_{dom}": 0 for sp in LIST_FILES for dom in ("artist", "augmented")}
    for i in range(num_samples):
        name = sample_name(i)
        if not (out / "meta" / f"{name}.json").is_file():
            continue
        split, domain = assignment(i, seed, settings)
        lines[split][0].append(image_name(i, settings))
        lines[split][1].append(f"landmarks/{name}.npy")
        lines[split][2].append(f"vertices/{name}.npy")
        counts[f"{split}_{domain}"] += 1
    for split, files in LIST_FILES.items():
        for fname, ls in zip(files, lines[split]):
            atomic_write_bytes(out / fname, "".join(x + "\n" for x in ls).encode())
    counts["train"] = len(lines["train"][0])
    counts["test"] = len(lines["test"][0])
    return counts


def _refuse_foreign_folder(out: Path, force: bool) -> None:
    """ValueError when ``out`` is a non-empty folder without ``dataset.json`` (someone else's files)."""
    if force or not out.exists():
        return
    if not out.is_dir():
        raise ValueError(f"out={out} exists and is not a folder")
    if (out / "dataset.json").is_file():
        return  # a synthetic set (perhaps half-written): resumed, or refused below if its settings differ
    # empty sub-folders are what a run killed before writing dataset.json leaves behind
    entries = sorted(p.name for p in out.iterdir()
                     if not (p.name in SUBDIRS and p.is_dir() and not any(p.iterdir())))
    if entries:
        shown = ", ".join(entries[:5]) + (", ..." if len(entries) > 5 else "")
        raise ValueError(
            f"out={out} is a non-empty folder that is not a cariface synthetic set (no dataset.json; it holds "
            f"{shown}): writing there would overwrite list files and images. Use an empty or new folder, "
            "or pass force=true to write into it anyway"
        )


def generate_dataset(out_dir: str | os.PathLike, num_samples: int, seed: int = 0, progress: bool = True,
                     face_model=None, force: bool = False, **settings) -> Path:
    """Generate (or finish generating) a synthetic dataset in the release layout.

    Args:
        out_dir: the dataset folder (created).
        num_samples: number of samples N (indices 0..N-1).
        seed: dataset seed; sample i depends only on (seed, i, settings).
        progress: show a tqdm progress bar.
        face_model: a FaceModel object, or the ``face_model`` setting: None for the
            built-in :func:`cariface.assets.load_face_model`, or an .npz path (see
            :func:`cariface.synth.world.load_face_model_file`).
        force: write into ``out_dir`` even when it is a non-empty folder that is not a
            synthetic set (no ``dataset.json``); its list files and same-named images are overwritten.
        **settings: overrides of :data:`cariface.synth.world.DEFAULT_SETTINGS`
            (image_size, test_fraction, artist_fraction, workers, batch_size, pose, looks, exaggeration, ...).
    Returns:
        The dataset folder.
    Raises:
        ValueError: bad settings, ``out_dir`` holds a dataset made with other settings or seed,
            or it is a non-empty folder that is not a synthetic set (and ``force`` is false).
    """
    if int(num_samples) < 1:
        raise ValueError(f"num_samples must be >= 1, got {num_samples!r}")
    num_samples = int(num_samples)
    if isinstance(face_model, (str, os.PathLike)):  # the setting, given by name (the CLI does this)
        settings["face_model"] = str(face_model)
        face_model = None
    settings = merge_settings(settings)
    out = Path(out_dir)
    _refuse_foreign_folder(out, force)
    for d in SUBDIRS:
        (out / d).mkdir(parents=True, exist_ok=True)
    record = {"generator": GENERATOR_VERSION, "seed": int(seed), "settings": _settings_record(settings)}
    info_path = out / "dataset.json"
    if info_path.is_file():
        try:
            old = json.loads(info_path.read_text())
        except (OSError, ValueError) as e:
            raise ValueError(f"{info_path} is unreadable ({e}); remove it or use another out dir") from e
        mine = json.loads(json.dumps(record))
        if any(old.get(k) != mine[k] for k in mine):
            raise ValueError(
                f"{out} holds a synthetic dataset made with other settings or seed "
                f"(see {info_path}); use another out dir or the same settings"
            )
    if face_model is None:
        face_model = resolve_face_model(settings["face_model"])
    atomic_write_bytes(info_path, json.dumps({**record, "num_samples": num_samples, "complete": False}, indent=1).encode())
    # the labels' template (cariface.assets.conventions) is the one the model trains on
    written = with_contour_top(face_model, settings["contour_top"]).template
    write_template_folder(written, out / "template")

    todo = [i for i in range(num_samples) if not (out / "meta" / f"{sample_name(i)}.json").is_file()]
    batch = int(settings["batch_size"])
    chunks = _chunks(todo, batch)
    workers = min(int(settings["workers"]), max(1, len(chunks)))
    t0 = time.perf_counter()
    bar = None
    if progress:
        bar = tqdm(total=num_samples, initial=num_samples - len(todo), desc="synth", unit="sample")
    try:
        if todo and workers == 1:
            world = SynthWorld(settings, seed, face_model)
            for c in chunks:
                done = _run_chunk_in_process(world, out, c, batch, num_samples)
                if bar is not None:
                    bar.update(done)
        elif todo:
            ctx = mp.get_context("spawn")  # a fresh process per worker: its own GL context and torch state
            with ctx.Pool(workers, initializer=_init_worker, initargs=(settings, seed, str(out), face_model)) as pool:
                for done in pool.imap_unordered(_work_chunk_full, [(c, batch, num_samples) for c in chunks]):
                    if bar is not None:
                        bar.update(done)
    finally:
        if bar is not None:
            bar.close()
        counts = write_lists(out, num_samples, seed, settings)
    complete = counts["train"] + counts["test"] == num_samples
    info = {**record, "num_samples": num_samples, "complete": complete, "counts": counts,
            "template": written.name, "num_vertices": int(written.num_vertices),
            "seconds": round(time.perf_counter() - t0, 2)}
    atomic_write_bytes(info_path, json.dumps(info, indent=1).encode())
    return out


# ------------------------------------------------------------- cache
def _template_hash(template) -> str:
    h = ContentHash("")
    for a in (template.vertices, template.faces, template.landmarks, template.contour_candidates):
        if a is not None:
            h.raw(a)
    return h.hexdigest()


def dataset_key(settings: dict, face_model) -> str:
    """Cache key of a settings dict (with num_samples and seed), the generator version and the template."""
    s = dict(settings)
    num = int(s.pop("num_samples", 2000))
    seed = int(s.pop("seed", 0))
    full = merge_settings(s)
    merged = _settings_record(full)
    face_model = with_contour_top(face_model, full["contour_top"])
    blob = json.dumps({"settings": merged, "num_samples": num, "seed": seed, "generator": GENERATOR_VERSION,
                       "template": _template_hash(face_model.template)}, sort_keys=True)
    return ContentHash("").raw(blob.encode()).hexdigest()


def ensure_dataset(settings: dict | None = None, cache_root: str | os.PathLike | None = None,
                   progress: bool = True, face_model=None) -> Path:
    """A generated dataset for ``settings``, made once per settings and reused.

    Args:
        settings: ``num_samples`` (default 2000), ``seed`` (default 0) and any generator
            settings (see :func:`generate_dataset`).
        cache_root: where datasets live (default :func:`default_cache_root`).
        progress: tqdm bar while generating.
        face_model: a FaceModel object or an .npz path (default: ``settings["face_model"]``,
            None meaning the built-in model).
    Returns:
        The dataset folder ``cache_root/synth-<key>``; the key hashes the settings, the
        generator version and the template. A file lock (fcntl) makes a second process
        wait for the first instead of writing the same samples.
    """
    s = dict(settings or {})
    if isinstance(face_model, (str, os.PathLike)):
        s["face_model"] = str(face_model)
        face_model = None
    if face_model is None:
        face_model = resolve_face_model(s.get("face_model"))
    key = dataset_key(s, face_model)
    root = Path(cache_root).expanduser() if cache_root is not None else default_cache_root()
    root.mkdir(parents=True, exist_ok=True)
    folder = root / f"synth-{key}"
    if _is_complete(folder):
        return folder
    with file_lock(root / f"synth-{key}.lock"):
        if not _is_complete(folder):
            num = int(s.pop("num_samples", 2000))
            seed = int(s.pop("seed", 0))
            spec = s.pop("face_model", None)
            logging.getLogger(__name__).info("generating %d synthetic samples into %s", num, folder)
            # a named model is recorded by its name (generate_dataset reloads it); else pass the object
            generate_dataset(folder, num, seed, progress=progress,
                             face_model=face_model if spec is None else spec, **s)
    return folder


def _is_complete(folder: Path) -> bool:
    try:
        return bool(json.loads((folder / "dataset.json").read_text()).get("complete"))
    except (OSError, ValueError):
        return False
