"""The user facade: a checkpoint in, landmarks, meshes and files out.

    from cariface import Predictor
    pred = Predictor.from_checkpoint("best.ckpt", detector="accurate")   # optional (accurate: BlazeFace, CNN, HOG)
    out = pred.predict("face.jpg")                 # or an (H, W, 3) uint8 RGB array; box= / landmarks= optional
    out.landmarks, out.vertices_image              # (68, 2) image px, (V, 3) posed mesh in image px
    out.save("results", "face", image)             # NAME.txt / .obj / _canonical.obj / .json / _overlay.jpg
    outs = pred.predict_batch([img1, img2])        # one forward pass per refinement pass for all faces
    for name, res in pred.predict_folder("pics/", batch_size=8, num_workers=2): ...

Face finding, per image: given landmarks (crop around them, the training rule), else a
given box (same rule on the box), else the detector's best box mapped to the expected
landmark box by the detector's calibration, else the whole image (a pre-cropped face;
``box_source == "whole_image"``). Then ``refine_passes`` times: re-crop around the
predicted landmarks and predict again (not for given landmarks; with ``refine_tol``, until
the crop stops moving); with ``refine_context``
the refinement crops show only a square of that many times the predicted landmark box,
the rest painted flat (:mod:`cariface.data.context`), so hair, bodies and backgrounds
cannot pull the face off its place.

Everything about the input (crop size, crop scale, border, normalisation) comes from
the checkpoint (:class:`cariface.model.input_spec.InputSpec`). Loading uses
``weights_only=True`` and nothing is downloaded.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from pathlib import Path

import numpy as np
import torch

from cariface import __version__
from cariface.data.crop import make_crop, square_from_box, square_from_landmarks, uncrop_landmarks, warp_crop
from cariface.data.formats import IMAGE_SUFFIXES, read_image, to_rgb8
from cariface.data.inference import refine
from cariface.data.transforms import to_tensor
from cariface.detect import make_detector
from cariface.model.input_spec import InputSpec, check_refine, recommended_refine
from cariface.prediction import Prediction, posed_in_image

__all__ = ["Prediction", "Predictor", "list_images"]


def _as_rgb(image, name: str = "image") -> np.ndarray:
    """A path or array -> (H, W, 3) uint8 RGB (grey, RGBA and 16-bit converted)."""
    if isinstance(image, (str, Path)):
        return read_image(image)
    arr = np.asarray(image)
    if arr.ndim == 3 and arr.shape[2] == 3 and arr.dtype == np.uint8:
        return arr
    if arr.ndim == 2 or (arr.ndim == 3 and arr.shape[2] in (1, 2, 4)):
        if arr.ndim == 3 and arr.shape[2] == 4:  # RGBA array: to_rgb8 expects OpenCV's BGRA order
            arr = arr[..., [2, 1, 0, 3]]
        return to_rgb8(arr, name)
    raise ValueError(f"{name} must be a path or an (H, W[, 1|3|4]) image array, got {arr.shape} {arr.dtype}")


def _or_checkpoint(value, recommended, name: str, what: str):
    """``value``, or the checkpoint's ``recommended`` one where it is the string "checkpoint"."""
    if isinstance(value, str):
        if value != "checkpoint":
            raise ValueError(f"{name} must be None, {what} or 'checkpoint', got {value!r}")
        return recommended
    return value


def _check_box(box) -> np.ndarray:
    b = np.asarray(box, dtype=np.float64).reshape(-1)
    if b.shape != (4,) or not np.isfinite(b).all() or b[2] <= b[0] or b[3] <= b[1]:
        raise ValueError(f"box must be finite [x_min, y_min, x_max, y_max] with x_max > x_min, got {b}")
    return b


def list_images(folder: str | Path) -> list[Path]:
    """Image files (``IMAGE_SUFFIXES``) directly in ``folder``, or ``[folder]`` for a single file; sorted."""
    p = Path(folder).expanduser()
    if p.is_file():
        return [p]
    if not p.is_dir():
        raise FileNotFoundError(f"input {p} is neither an image file nor a folder")
    return sorted(f for f in p.iterdir() if f.is_file() and f.suffix.lower() in IMAGE_SUFFIXES)


class Predictor:
    """A trained CariFaceModule wrapped for prediction on whole pictures.

    Args:
        model: a CariFaceModule (eval mode is set here).
        spec: the input the model was trained on (None: defaults with the model's image size).
        detector: None (no detection: given box / landmarks or the whole image), a name
            ("accurate", "auto", "dlib_hog", "dlib_mmod", "opencv_haar") or an object with ``detect(rgb) -> (N, 5)``
            (a :class:`~cariface.detect.DetectorChain` also records which of its stages found the face).
        refine_passes: re-crops from the predicted landmarks after the first pass; None: the
            checkpoint's recommendation (``model.predict_refine``; 0 for checkpoints without one:
            a model trained without context masks gets worse with each pass, docs/predict.md).
        refine_context: None (refinement crops as they are) or the kept square / the predicted
            landmark box's larger side in refinement passes (e.g. 1.0; the model should have been
            trained with ``augment.context_p`` > 0); "checkpoint": the checkpoint's recommendation.
        refine_tol: None (all ``refine_passes`` run) or stop refining an image once its crop moves by
            less than this (:func:`cariface.data.crop.crop_change`, e.g. 0.01: 1 % of the crop side)
            from the second refinement on; "checkpoint": the checkpoint's recommendation.
            ``Prediction.passes`` says how many passes each image had.
        device: where the network runs.
        network_batch: at most this many faces per forward pass, larger batches go in chunks
            (:func:`cariface.model.module.eval_chunk`); "auto": 4 on the CPU (where a batch of 32
            ran 2.5 times slower per face than chunks of 4: its activations leave the caches;
            docs/benchmarks.md), no limit elsewhere; None: no limit.
        checkpoint: path recorded in the JSON output.
        crop_scale: override the checkpoint's crop side / landmark-box side (None: as trained).
    """

    def __init__(self, model, spec: InputSpec | None = None, detector=None, refine_passes: int | None = None,
                 device: str | torch.device = "cpu", checkpoint: str | None = None, crop_scale: float | None = None,
                 refine_context: float | str | None = "checkpoint", refine_tol: float | str | None = "checkpoint",
                 network_batch: int | str | None = "auto"):
        import dataclasses

        from cariface.model.module import eval_chunk

        self.device = torch.device(device)
        self.network_batch = eval_chunk(network_batch, self.device)
        self.model = model.to(self.device).eval()
        self.spec = spec or InputSpec(image_size=int(model.hparams.image_size))
        if crop_scale is not None:  # e.g. to measure other crops than the training rule
            self.spec = dataclasses.replace(self.spec, crop_scale=float(crop_scale))
        if int(self.spec.image_size) != int(model.hparams.image_size):
            raise ValueError(f"input image_size {self.spec.image_size} != the model's {model.hparams.image_size}")
        self.spec.check_normalisation()
        self.detector = make_detector(detector)
        rec = recommended_refine(model.hparams)
        if refine_passes is None:
            refine_passes = rec["passes"]
        refine_context = _or_checkpoint(refine_context, rec["context"], "refine_context", "a kept-square scale > 0")
        refine_tol = _or_checkpoint(refine_tol, rec["tol"], "refine_tol", "a crop change in (0, 1)")
        chosen = check_refine({"passes": refine_passes, "context": refine_context, "tol": refine_tol}, "refine_")
        self.refine_passes, self.refine_context = chosen["passes"], chosen["context"]
        self.refine_tol = chosen["tol"]
        self.checkpoint = None if checkpoint is None else str(checkpoint)
        self.image_size = int(self.spec.image_size)
        self.faces = self.model.faces.cpu().numpy()

    @classmethod
    def from_checkpoint(cls, path: str | Path, device: str | torch.device = "cpu", **kwargs) -> Predictor:
        """Load a training checkpoint (``weights_only=True``; no dataset, cache or network needed)."""
        from cariface.model.checkpoint import load_checkpoint, load_module

        spec = InputSpec.from_checkpoint(load_checkpoint(path))
        return cls(load_module(path, map_location=device), spec=spec, device=device, checkpoint=str(path), **kwargs)

    # ------------------------------------------------------------------ crops
    def first_crop(self, rgb: np.ndarray, box=None, landmarks=None) -> tuple[np.ndarray, np.ndarray | None, str, dict]:
        """Where the first pass looks.

        Args:
            rgb: (H, W, 3) uint8.
            box: optional (4,) face box px; landmarks: optional (N, 2) rough landmarks px.
        Returns:
            (crop (4,) ``[x0, y0, side, scale]``, face box (4,) or None, box source, extra info).
        """
        S, k = self.image_size, self.spec.crop_scale
        h, w = rgb.shape[:2]
        if landmarks is not None:
            lm = np.asarray(landmarks, dtype=np.float64)
            return make_crop(*square_from_landmarks(lm, k), S), np.r_[lm.min(0), lm.max(0)], "landmarks", {}
        if box is not None:
            b = _check_box(box)
            return make_crop(*square_from_box(b, k), S), b, "box", {}
        if self.detector is not None and self.spec.crop_mode == "landmarks":
            staged = getattr(self.detector, "detect_staged", None)
            if staged is not None:  # a chain: the stage that found the face and its own calibration
                res = staged(rgb)
                found, stage, calibration = res.boxes, res.stage, res.calibration
                info = {"detector": self.detector.name, "detections": int(len(found)), "detector_stage": stage,
                        "detector_stages": res.tried}
                if getattr(self.detector, "skipped", None):
                    info["detector_stages_skipped"] = dict(self.detector.skipped)
            else:
                found, stage, calibration = self.detector.detect(rgb), self.detector.name, self.detector.calibration
                info = {"detector": self.detector.name, "detections": int(len(found))}
            if len(found):
                det = found[0]
                lm_box = calibration.landmark_box(det[:4])
                info["detector_box"] = [float(v) for v in det[:4]]
                info["detector_score"] = float(det[4])
                return make_crop(*square_from_box(lm_box, k), S), lm_box, f"detector:{stage}", info
            return make_crop((w - 1) / 2, (h - 1) / 2, float(max(h, w)), S), None, "whole_image", info
        return make_crop((w - 1) / 2, (h - 1) / 2, float(max(h, w)), S), None, "whole_image", {}

    def _crop_tensor(self, rgb: np.ndarray, crop: np.ndarray) -> torch.Tensor:
        return to_tensor(warp_crop(rgb, crop, self.image_size, self.spec.border))

    # ---------------------------------------------------------------- network
    @torch.no_grad()
    def run_network(self, x: torch.Tensor, mesh: bool = True) -> dict[str, torch.Tensor]:
        """Crops (B, 3, S, S) normalised -> dict(vertices (B, V, 3), pose (B, 6), ids (B, 68), landmarks (B, 68, 2) crop px).

        In chunks of ``network_batch`` faces; every face's numbers are its own, whatever the chunk.
        ``mesh=False``: when the landmarks do not need the mesh (a landmark head that gives every
        point), dict(code (B, shape_dim + 6), landmarks) instead; :meth:`with_meshes` decodes it.
        """
        # the model's label-free rule (eval_contour, head, flip): the same path as validation, test and evaluate
        out, lm = self.model.eval_landmarks(x.to(self.device), chunk=self.network_batch, mesh=mesh)
        if "vertices" not in out:
            return {"code": out["code"], "landmarks": lm}
        return {"vertices": out["vertices"], "pose": out["pose"], "ids": out["landmark_ids"], "landmarks": lm}

    @torch.no_grad()
    def with_meshes(self, net: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        """:meth:`run_network`'s dict with the mesh, pose and ids decoded from ``code`` where ``mesh=False`` left them out."""
        if "vertices" in net:
            return net
        out = self.model.decode_mesh(net["code"].to(self.device), chunk=self.network_batch)
        return {"vertices": out["vertices"], "pose": out["pose"], "ids": out["landmark_ids"], "landmarks": net["landmarks"]}

    def _predict_crops(self, images: Sequence[np.ndarray], crops: list[np.ndarray], passes: Sequence[int]):
        """Run the first pass and the refinement passes for many images at once.

        Only each image's last pass needs a mesh. A pass does not know it is the last until the
        next crop has been compared with its own (``refine_tol``), so the passes keep their codes
        and the meshes of the last ones are decoded at the end (for a model whose landmarks need
        the mesh, every pass has one anyway).

        Returns (crops, network outputs, passes each image had)."""
        crops = [np.asarray(c, dtype=np.float64) for c in crops]
        x = torch.stack([self._crop_tensor(im, c) for im, c in zip(images, crops)])
        net = self.run_network(x, mesh=False)
        crops, net, used = refine(images, crops, net, passes, lambda c: self.run_network(c, mesh=False),
                                  self.image_size, self.spec.crop_scale, self.spec.border, self.refine_context,
                                  self.refine_tol)
        return crops, self.with_meshes(net), used

    def _assemble(self, rgb, crop, net, i, box, source, info, passes) -> Prediction:
        lm_crop = net["landmarks"][i].double().cpu().numpy()
        verts = net["vertices"][i].double().cpu().numpy()
        pose = net["pose"][i].double().cpu().numpy()
        ids = net["ids"][i].cpu().numpy().astype(np.int64)
        extra = dict(info)
        if self.checkpoint:
            extra["checkpoint"] = self.checkpoint
        extra["input"] = self.spec.to_dict()
        if passes > 1 and self.refine_context is not None:
            extra["refine_context"] = self.refine_context
        if self.refine_tol is not None and self.refine_passes > 0:
            extra["refine_tol"] = self.refine_tol
        extra["cariface_version"] = __version__
        return Prediction(
            landmarks=uncrop_landmarks(lm_crop, crop), vertices=verts, pose=pose, crop=np.asarray(crop, float),
            landmarks_crop=lm_crop, faces=self.faces, landmark_ids=ids,
            vertices_image=posed_in_image(verts, pose, crop), box=box, box_source=source,
            image_shape=tuple(int(s) for s in rgb.shape[:2]), passes=int(passes), info=extra,
        )

    def _passes(self, source: str, refine_passes: int | None) -> int:
        r = self.refine_passes if refine_passes is None else int(refine_passes)
        return 1 if source == "landmarks" else 1 + max(0, r)

    # ------------------------------------------------------------------ public
    def predict(self, image, box=None, landmarks: np.ndarray | None = None,
                refine_passes: int | None = None) -> Prediction:
        """Landmarks, mesh and pose for the face in one picture.

        Args:
            image: a file path or an (H, W, 3) uint8 RGB / (H, W) grey / (H, W, 4) RGBA array.
            box: optional (4,) face box ``[x_min, y_min, x_max, y_max]`` px (your own detector's).
            landmarks: optional rough (N, 2) landmarks px to crop around (no refinement).
            refine_passes: override the predictor's setting for this call.
        Returns:
            :class:`~cariface.prediction.Prediction`.
        """
        return self.predict_batch([image], None if box is None else [box],
                                  None if landmarks is None else [landmarks], refine_passes)[0]

    def predict_batch(self, images: Sequence, boxes: Sequence | None = None, landmarks: Sequence | None = None,
                      refine_passes: int | None = None) -> list[Prediction]:
        """:meth:`predict` for many pictures with one forward pass per refinement pass.

        Args:
            images: sequence of paths or arrays (any sizes).
            boxes: None or one box (or None) per image.
            landmarks: None or one (N, 2) array (or None) per image.
        Returns:
            list of :class:`Prediction`, in order.
        """
        rgbs = [_as_rgb(im, f"images[{i}]") for i, im in enumerate(images)]
        if not rgbs:
            return []
        n = len(rgbs)
        boxes = [None] * n if boxes is None else list(boxes)
        landmarks = [None] * n if landmarks is None else list(landmarks)
        if len(boxes) != n or len(landmarks) != n:
            raise ValueError(f"got {n} images, {len(boxes)} boxes and {len(landmarks)} landmark sets")
        firsts = [self.first_crop(im, b, lm) for im, b, lm in zip(rgbs, boxes, landmarks)]
        return self._finish(rgbs, firsts, refine_passes)

    def _finish(self, rgbs, firsts, refine_passes) -> list[Prediction]:
        passes = [self._passes(f[2], refine_passes) for f in firsts]
        crops, net, used = self._predict_crops(rgbs, [f[0] for f in firsts], passes)
        return [self._assemble(rgb, crops[i], net, i, f[1], f[2], f[3], used[i])
                for i, (rgb, f) in enumerate(zip(rgbs, firsts))]

    def predict_folder(self, folder: str | Path | Sequence[Path], batch_size: int = 8, num_workers: int = 0,
                       refine_passes: int | None = None, keep_images: bool = False
                       ) -> Iterator[tuple[Path, Prediction | None, np.ndarray | str | None]]:
        """Predict every image of a folder; decoding and detection run in DataLoader workers.

        Args:
            folder: a folder, an image file, or a list of image paths.
            batch_size: faces per forward pass.
            num_workers: loader worker processes (0: in this process).
            refine_passes: override the predictor's setting.
            keep_images: yield the decoded RGB image as the third item (for overlays).
        Yields:
            (path, prediction, image or None) per readable image, and (path, None, reason) for an
            image that could not be read.
        """
        from torch.utils.data import DataLoader

        paths = list(folder) if isinstance(folder, (list, tuple)) else list_images(folder)
        loader = DataLoader(_FolderSet(paths, self), batch_size=max(1, int(batch_size)), num_workers=int(num_workers),
                            collate_fn=list, worker_init_fn=_no_cv_threads if num_workers else None)
        for items in loader:
            good = [it for it in items if it["error"] is None]
            for it in items:
                if it["error"] is not None:
                    yield it["path"], None, it["error"]
            if not good:
                continue
            preds = self._finish([it["rgb"] for it in good], [it["first"] for it in good], refine_passes)
            for it, p in zip(good, preds):
                yield it["path"], p, (it["rgb"] if keep_images else None)

    def save_folder(self, source, out: str | Path, redo: bool = False, overlay: bool = True, batch_size: int = 8,
                    num_workers: int = 0, refine_passes: int | None = None, progress: bool = True) -> dict:
        """Predict a folder (or one image) and write each image's files into ``out``.

        An image whose ``NAME.json`` exists is skipped (finished by an earlier run) unless
        ``redo``; every file is written atomically and the JSON last, so an interrupted run
        leaves no half-written file and resumes where it stopped.

        Args:
            source: folder, image file, or list of image paths.
            out: output folder.
            redo: predict again images that are already done.
            overlay: write ``NAME_overlay.jpg``.
            batch_size, num_workers, refine_passes: as :meth:`predict_folder`.
            progress: show a progress bar.
        Returns:
            summary dict: ``images``, ``done``, ``already_done``, ``skipped`` ({name: reason}),
            ``face_not_found`` (names predicted on the whole image), ``found_by`` ({box source, e.g.
            ``detector:dlib_hog_retry`` or ``whole_image``: names} of this run's images), written to
            ``out/summary.json``.
        """
        import json

        from tqdm import tqdm

        from cariface.utils.files import atomic_write_text

        out = Path(out)
        paths = list(source) if isinstance(source, (list, tuple)) else list_images(source)
        names = [p.stem for p in paths]
        dup = sorted({n for n in names if names.count(n) > 1})
        if dup:
            raise ValueError(f"input images share file stems {dup[:5]}; outputs NAME.* would collide")
        todo = [p for p in paths if redo or not (out / f"{p.stem}.json").is_file()]
        summary = {"images": len(paths), "done": 0, "already_done": len(paths) - len(todo), "skipped": {},
                   "face_not_found": [], "found_by": {}}
        bar = tqdm(total=len(todo), unit="image", desc="predict", disable=not progress)
        for path, pred, extra in self.predict_folder(todo, batch_size, num_workers, refine_passes,
                                                     keep_images=overlay):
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


def _no_cv_threads(_: int) -> None:
    import cv2

    cv2.setNumThreads(0)  # workers already run in parallel; OpenCV's pool would oversubscribe


class _FolderSet(torch.utils.data.Dataset):
    """Decode + find the face for one file; errors are returned, not raised, so one bad file skips only itself."""

    def __init__(self, paths: list[Path], predictor: Predictor):
        self.paths = [Path(p) for p in paths]
        self.predictor = predictor

    def __len__(self) -> int:
        return len(self.paths)

    def __getitem__(self, i: int) -> dict:
        path = self.paths[i]
        try:
            rgb = read_image(path)
            first = self.predictor.first_crop(rgb)
        except (ValueError, OSError) as err:  # BadSampleError is a ValueError
            return {"path": path, "rgb": None, "first": None, "error": f"{type(err).__name__}: {err}"}
        return {"path": path, "rgb": rgb, "first": first, "error": None}
