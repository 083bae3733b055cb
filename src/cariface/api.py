"""The user facade: a checkpoint in, landmarks, meshes and files out.

    from cariface import Predictor
    pred = Predictor.from_checkpoint("best.ckpt", detector="accurate")   # optional (accurate: BlazeFace, CNN, HOG)
    out = pred.predict("face.jpg")                 # or an (H, W, 3) uint8 RGB array; box= / landmarks= optional
    out.landmarks, out.vertices_image              # (68, 2) image px, (V, 3) posed mesh in image px
    out.save("results", "face", image)             # NAME.txt / .obj / _canonical.obj / .json / _overlay.jpg
    outs = pred.predict_batch([img1, img2])        # one forward pass per refinement pass for all faces
    for name, res, _ in pred.predict_folder("pics/", batch_size=8, num_workers=2): ...

One picture goes down the pipeline of :mod:`cariface.inference` (docs/architecture.md):
face box (:func:`~cariface.inference.faces.find_face`: given landmarks, a given box, the
detector's calibrated box, or the whole picture) -> crop -> network
(:meth:`cariface.model.network.CariFaceNet.infer`) -> ``refine_passes`` re-crops around the
predicted landmarks (not for given landmarks; with ``refine_tol``, until the crop stops
moving; with ``refine_context``, the refinement crops show only a square of that many times
the predicted landmark box, the rest painted flat) -> the mesh consistency step
(``mesh_fit``: by default the network's mesh and pose are fitted to its landmarks and the
landmarks written are the fitted mesh's projections, :mod:`cariface.inference.consistency`)
-> :class:`~cariface.inference.prediction.Prediction` -> files.

Everything about the input (crop size, crop scale, border, normalisation) comes from
the checkpoint (:class:`cariface.model.input_spec.InputSpec`). Loading uses
``weights_only=True`` and nothing is downloaded.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterator, Sequence
from functools import partial
from pathlib import Path

import numpy as np
import torch
from torch.utils.data import DataLoader

from cariface.version import __version__
from cariface.detect import make_detector
from cariface.inference.consistency import resolve_mesh_fit
from cariface.inference.faces import FaceCrop, find_face
from cariface.inference.folder import FolderImages, image_paths, no_cv_threads, pending, write_folder
from cariface.inference.images import as_rgb, list_images
from cariface.inference.passes import MeshFit, run_passes
from cariface.inference.prediction import MESH_SOURCE_NETWORK, Prediction, prediction_from
from cariface.model.chunks import faces_per_pass
from cariface.model.input_spec import InputSpec, check_refine

__all__ = ["Prediction", "Predictor", "list_images"]


def _or_checkpoint(value, recommended, name: str, what: str):
    """``value``, or the checkpoint's ``recommended`` one where it is the string "checkpoint"."""
    if isinstance(value, str):
        if value != "checkpoint":
            raise ValueError(f"{name} must be None, {what} or 'checkpoint', got {value!r}")
        return recommended
    return value


class Predictor:
    """A trained network wrapped for prediction on whole pictures.

    Args:
        model: a :class:`~cariface.model.network.CariFaceNet` (what :meth:`from_checkpoint` loads) or a
            module that wraps one as ``net`` (a ``CariFaceModule``); eval mode is set here.
        spec: the input the model was trained on (None: defaults with the model's image size).
        detector: None (no detection: given box / landmarks or the whole image), a name
            ("accurate", "auto", "dlib_hog", "dlib_mmod", "opencv_haar") or an object with ``detect(rgb) -> (N, 5)``
            (a :class:`~cariface.detect.DetectorChain` also records which of its stages found the face).
        refine_passes: re-crops from the predicted landmarks after the first pass; None: the
            checkpoint's recommendation (``model.predict_refine``; 0 for checkpoints without one:
            a model trained without context masks gets worse with each pass, docs/predict.md).
        device: where the network runs.
        checkpoint: path recorded in the JSON output.
        crop_scale: override the checkpoint's crop side / landmark-box side (None: as trained).
        refine_context: None (refinement crops as they are) or the kept square / the predicted
            landmark box's larger side in refinement passes (e.g. 1.0; the model should have been
            trained with ``augment.context_p`` > 0); "checkpoint": the checkpoint's recommendation.
        refine_tol: None (all ``refine_passes`` run) or stop refining an image once its crop moves by
            less than this (:func:`cariface.data.crop.crop_change`, e.g. 0.01: 1 % of the crop side)
            from the second refinement on; "checkpoint": the checkpoint's recommendation.
            ``Prediction.passes`` says how many passes each image had.
        network_batch: at most this many faces per forward pass, larger batches go in chunks
            (:func:`cariface.model.chunks.faces_per_pass`); "auto": a few on the CPU, where a large
            batch runs slower per face (docs/benchmarks.md), no limit elsewhere; None: no limit.
        mesh_fit: the mesh consistency step: "fit" (the default:
            :class:`~cariface.inference.consistency.MeshConsistency`, where the network has a DR
            decoder), "network" or None (write the network's own mesh, whose projected landmarks
            differ from the written ones), or a callable ``mesh_fit(network, crops (B, 3, S, S),
            output) -> output`` run once on every picture's last pass (its crops and
            :class:`~cariface.model.net_output.NetOutput`, mesh included); the mesh, pose, ids and
            landmarks it returns are written, and ``Prediction.mesh_source`` (``NAME.json``) names it
            by its ``mesh_source`` attribute ("fit" for the default step).
        recommended: the checkpoint's ``model.predict_refine`` (None: a wrapping module's own
            hyper-parameters', or no refinement).
        fit_settings: the settings of ``mesh_fit="fit"``: the checkpoint's ``model.predict_mesh_fit``
            (None: a wrapping module's own hyper-parameters', or the step's defaults).
    """

    def __init__(self, model, spec: InputSpec | None = None, detector=None, refine_passes: int | None = None,
                 device: str | torch.device = "cpu", checkpoint: str | None = None, crop_scale: float | None = None,
                 refine_context: float | str | None = "checkpoint", refine_tol: float | str | None = "checkpoint",
                 network_batch: int | str | None = "auto", mesh_fit: MeshFit | str | None = "fit",
                 recommended: dict | None = None, fit_settings: dict | None = None):
        net = getattr(model, "net", model)  # a CariFaceModule holds its network as .net
        if recommended is None and hasattr(model, "hparams"):
            recommended = dict(model.hparams).get("predict_refine")
        if fit_settings is None and hasattr(model, "hparams"):
            fit_settings = dict(model.hparams).get("predict_mesh_fit")
        self.device = torch.device(device)
        self.network_batch = faces_per_pass(network_batch, self.device)
        self.model = net.to(self.device).eval()
        self.spec = spec or InputSpec(image_size=int(net.image_size))
        if crop_scale is not None:  # e.g. to measure other crops than the training rule
            self.spec = dataclasses.replace(self.spec, crop_scale=float(crop_scale))
        if int(self.spec.image_size) != int(net.image_size):
            raise ValueError(f"input image_size {self.spec.image_size} != the model's {net.image_size}")
        self.spec.check_normalisation()
        self.detector = make_detector(detector)
        rec = self.recommended = check_refine(recommended)  # the checkpoint's own refinement, checked
        if refine_passes is None:
            refine_passes = rec["passes"]
        refine_context = _or_checkpoint(refine_context, rec["context"], "refine_context", "a kept-square scale > 0")
        refine_tol = _or_checkpoint(refine_tol, rec["tol"], "refine_tol", "a crop change in (0, 1)")
        chosen = check_refine({"passes": refine_passes, "context": refine_context, "tol": refine_tol}, "refine_")
        self.refine_passes, self.refine_context = chosen["passes"], chosen["context"]
        self.refine_tol = chosen["tol"]
        mesh_fit = resolve_mesh_fit(mesh_fit, self.model, fit_settings)
        self.mesh_fit = mesh_fit
        self.mesh_source = (MESH_SOURCE_NETWORK if mesh_fit is None
                            else str(getattr(mesh_fit, "mesh_source", "mesh_fit")))
        self.checkpoint = None if checkpoint is None else str(checkpoint)
        self.image_size = int(self.spec.image_size)
        self.faces = self.model.faces.cpu().numpy()

    @classmethod
    def from_checkpoint(cls, path: str | Path, device: str | torch.device = "cpu", **kwargs) -> Predictor:
        """Load a training checkpoint (``weights_only=True``; no dataset, cache or network connection needed)."""
        # the network's modules (torchvision, and roma with torch's compiler) cost about as much start-up
        # as torch itself (docs/benchmarks.md): imported when a checkpoint is loaded, so that
        # `import cariface.api` stays light
        from cariface.model.checkpoint import load_checkpoint, network_from_checkpoint

        ckpt = load_checkpoint(path)
        net = network_from_checkpoint(ckpt, f"checkpoint {path}", device)
        kwargs.setdefault("recommended", dict(ckpt["hyper_parameters"]).get("predict_refine"))
        kwargs.setdefault("fit_settings", dict(ckpt["hyper_parameters"]).get("predict_mesh_fit"))
        return cls(net, spec=InputSpec.from_checkpoint(ckpt), device=device, checkpoint=str(path), **kwargs)

    # ------------------------------------------------------------------ steps
    def find_face(self, rgb: np.ndarray, box=None, landmarks=None) -> FaceCrop:
        """Where the first pass looks in ``rgb`` (H, W, 3) uint8 (:func:`cariface.inference.faces.find_face`)."""
        return find_face(rgb, self.image_size, self.spec.crop_scale, self.detector, box, landmarks,
                         self.spec.crop_mode)

    def _finish(self, rgbs: list[np.ndarray], faces: list[FaceCrop], refine_passes: int | None) -> list[Prediction]:
        r = self.refine_passes if refine_passes is None else int(refine_passes)
        passes = [1 if f.source == "landmarks" else 1 + max(0, r) for f in faces]
        res = run_passes(self.model, rgbs, [f.crop for f in faces], passes, self.image_size, self.spec.crop_scale,
                         self.spec.border, self.refine_context, self.refine_tol, self.network_batch, self.device,
                         self.mesh_fit)
        return [prediction_from(res.output, i, res.crops[i], rgb.shape, self.faces, f.box, f.source, res.used[i],
                                self._info(f, res.used[i]), self.mesh_source)
                for i, (rgb, f) in enumerate(zip(rgbs, faces))]

    def _info(self, face: FaceCrop, passes: int) -> dict:
        """The plain facts a prediction's JSON carries beside its geometry."""
        extra = dict(face.info)
        if self.checkpoint:
            extra["checkpoint"] = self.checkpoint
        extra["input"] = self.spec.to_dict()
        if passes > 1 and self.refine_context is not None:
            extra["refine_context"] = self.refine_context
        if self.refine_tol is not None and self.refine_passes > 0:
            extra["refine_tol"] = self.refine_tol
        extra["cariface_version"] = __version__
        return extra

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
            :class:`~cariface.inference.prediction.Prediction`.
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
        rgbs = [as_rgb(im, f"images[{i}]") for i, im in enumerate(images)]
        if not rgbs:
            return []
        n = len(rgbs)
        boxes = [None] * n if boxes is None else list(boxes)
        landmarks = [None] * n if landmarks is None else list(landmarks)
        if len(boxes) != n or len(landmarks) != n:
            raise ValueError(f"got {n} images, {len(boxes)} boxes and {len(landmarks)} landmark sets")
        return self._finish(rgbs, [self.find_face(im, b, lm) for im, b, lm in zip(rgbs, boxes, landmarks)],
                            refine_passes)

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
        find = partial(find_face, image_size=self.image_size, crop_scale=self.spec.crop_scale, detector=self.detector,
                       crop_mode=self.spec.crop_mode)
        loader = DataLoader(FolderImages(image_paths(folder), find), batch_size=max(1, int(batch_size)),
                            num_workers=int(num_workers), collate_fn=list,
                            worker_init_fn=no_cv_threads if num_workers else None)
        for items in loader:
            good = [it for it in items if it["error"] is None]
            for it in items:
                if it["error"] is not None:
                    yield it["path"], None, it["error"]
            if not good:
                continue
            preds = self._finish([it["rgb"] for it in good], [it["face"] for it in good], refine_passes)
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
            summary dict (:func:`cariface.inference.folder.write_folder`), also written to
            ``out/summary.json``.
        """
        paths = image_paths(source)
        todo = pending(paths, out, redo)
        results = self.predict_folder(todo, batch_size, num_workers, refine_passes, keep_images=overlay)
        return write_folder(results, out, len(paths), len(todo), overlay, progress)
