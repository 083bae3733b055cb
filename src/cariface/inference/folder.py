"""A folder of pictures through the Predictor: decoding and face finding in loader workers, files out.

:class:`FolderImages` reads and finds the face of one file per item (in DataLoader workers
when asked); :func:`write_folder` writes each prediction's files and ``summary.json``. An
image whose ``NAME.json`` exists is skipped unless asked again (:func:`pending`), so an
interrupted run resumes where it stopped.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Iterable, Sequence
from pathlib import Path

import cv2
import torch
from tqdm import tqdm

from cariface.data.formats import read_image
from cariface.inference.faces import FaceCrop
from cariface.inference.images import list_images
from cariface.utils.files import atomic_write_text


def no_cv_threads(_: int) -> None:
    """DataLoader worker init: the workers already run in parallel, OpenCV's own pool would oversubscribe."""
    cv2.setNumThreads(0)


class FolderImages(torch.utils.data.Dataset):
    """Decode + find the face for one file; errors are returned, not raised, so one bad file skips only itself.

    Args:
        paths: image files.
        find: ``find(rgb) -> FaceCrop`` (:func:`cariface.inference.faces.find_face` with the predictor's settings).
    Items: dict(path, rgb (H, W, 3) uint8 or None, face :class:`FaceCrop` or None, error str or None).
    """

    def __init__(self, paths: Sequence[Path], find: Callable[[object], FaceCrop]):
        self.paths = [Path(p) for p in paths]
        self.find = find

    def __len__(self) -> int:
        return len(self.paths)

    def __getitem__(self, i: int) -> dict:
        path = self.paths[i]
        try:
            rgb = read_image(path)
            face = self.find(rgb)
        except (ValueError, OSError) as err:  # BadSampleError is a ValueError
            return {"path": path, "rgb": None, "face": None, "error": f"{type(err).__name__}: {err}"}
        return {"path": path, "rgb": rgb, "face": face, "error": None}


def image_paths(source) -> list[Path]:
    """A folder, an image file or a list of paths -> the image paths."""
    return [Path(p) for p in source] if isinstance(source, (list, tuple)) else list_images(source)


def pending(paths: Sequence[Path], out: str | Path, redo: bool = False) -> list[Path]:
    """The paths whose ``out/NAME.json`` is missing (all with ``redo``).

    Raises:
        ValueError: two inputs share a file stem (their outputs would collide).
    """
    names = [p.stem for p in paths]
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise ValueError(f"input images share file stems {dup[:5]}; outputs NAME.* would collide")
    return [p for p in paths if redo or not (Path(out) / f"{p.stem}.json").is_file()]


def write_folder(results: Iterable, out: str | Path, images: int, todo: int, overlay: bool = True,
                 progress: bool = True) -> dict:
    """Write each prediction's files into ``out`` and the run's ``summary.json``.

    Args:
        results: ``(path, prediction, image)`` per picture, or ``(path, None, reason)`` for one that
            could not be read (:meth:`cariface.api.Predictor.predict_folder`'s items).
        out: output folder; images: pictures of the input; todo: how many of them ``results`` holds.
        overlay: write ``NAME_overlay.jpg`` (the image is the third item).
        progress: show a progress bar.
    Returns:
        summary dict: ``images``, ``done``, ``already_done``, ``skipped`` ({name: reason}),
        ``face_not_found`` (names predicted on the whole image), ``found_by`` ({box source, e.g.
        ``detector:dlib_hog_retry`` or ``whole_image``: names} of this run's images).
    """
    out = Path(out)
    summary = {"images": int(images), "done": 0, "already_done": int(images) - int(todo), "skipped": {},
               "face_not_found": [], "found_by": {}}
    bar = tqdm(total=int(todo), unit="image", desc="predict", disable=not progress)
    for path, pred, extra in results:
        bar.update(1)
        if pred is None:
            summary["skipped"][path.name] = str(extra)
            continue
        try:
            pred.save(out, path.stem, extra if overlay else None)
        except (ValueError, OSError) as err:
            summary["skipped"][path.name] = f"{type(err).__name__}: {err}"
            continue
        summary["done"] += 1
        if not pred.face_found:
            summary["face_not_found"].append(path.name)
        summary["found_by"].setdefault(pred.box_source, []).append(path.name)
    bar.close()
    atomic_write_text(out / "summary.json", json.dumps(summary, indent=1))
    return summary
