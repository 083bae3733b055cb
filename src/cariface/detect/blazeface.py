"""MediaPipe's short-range BlazeFace detector, run in TensorFlow Lite (``ai-edge-litert``).

The model (shipped in ``cariface/detect/models``, Apache-2.0; its README says
where it comes from) sees the image padded to a square and resized to
128 x 128 px, values in [-1, 1]. It scores 896 fixed anchors, one per cell and
slot of a 16 x 16 grid (2 slots) and an 8 x 8 grid (6 slots), each with an
offset box and six keypoints in 128-px units. Boxes above a score threshold are
merged by weighted non-maximum suppression (overlapping boxes averaged, weighted
by their scores), as MediaPipe does.

On the development caricatures it finds every face, fast, where dlib's HOG and CNN
detectors miss some at far higher cost (docs/predict.md has the figures).
"""

from __future__ import annotations

import os
from pathlib import Path

import cv2
import numpy as np

from .box_calibration import BoxCalibration
from .interface import check_rgb

BLAZEFACE_FILE = "face_detection_short_range.tflite"
BLAZEFACE_ENV = "CARIFACE_BLAZEFACE_MODEL"
INPUT_SIDE = 128
# (grid side, anchors per cell): the short-range model's strides 8, 16, 16, 16 on a 128-px input,
# the three stride-16 layers sharing one grid.
ANCHOR_GRIDS = ((16, 2), (8, 6))

# Fitted with `python -m cariface.detect.calibrate_on_synthetic detector=blazeface` on 300 synthetic caricatures of the
# demo set (docs/predict.md has the command and the run), never on the real ones.
BLAZEFACE_CALIBRATION = BoxCalibration(dx=-0.009, dy=0.075, scale=1.093, fitted_on=278)


def find_blazeface_model(path: str | Path | None = None) -> Path:
    """The BlazeFace weights: ``path``, else ``$CARIFACE_BLAZEFACE_MODEL``, else the copy shipped with the package.

    Raises:
        FileNotFoundError: naming the file looked at.
    """
    if path:
        p = Path(path).expanduser()
    elif os.environ.get(BLAZEFACE_ENV):
        p = Path(os.environ[BLAZEFACE_ENV]).expanduser()
    else:
        p = Path(__file__).with_name("models") / BLAZEFACE_FILE
    if not p.is_file():
        raise FileNotFoundError(f"BlazeFace weights {p} not found (a {BLAZEFACE_FILE} file; "
                                f"pass model=PATH or set {BLAZEFACE_ENV}=PATH)")
    return p


def anchor_centres() -> np.ndarray:
    """(896, 2) anchor centres ``(x, y)`` in units of the input side, in the model's output order."""
    out = []
    for side, per_cell in ANCHOR_GRIDS:
        c = (np.arange(side) + 0.5) / side
        xy = np.stack(np.meshgrid(c, c), -1).reshape(-1, 2)  # row-major: y outer, x inner
        out.append(np.repeat(xy, per_cell, axis=0))
    return np.concatenate(out)


def decode_boxes(regressors: np.ndarray, anchors: np.ndarray) -> np.ndarray:
    """(A, 16) raw outputs (128-px units) and (A, 2) anchors -> (A, 4) ``[x0, y0, x1, y1]`` in input sides."""
    r = np.asarray(regressors, dtype=np.float64)
    cx = anchors[:, 0] + r[:, 0] / INPUT_SIDE
    cy = anchors[:, 1] + r[:, 1] / INPUT_SIDE
    hw, hh = r[:, 2] / (2 * INPUT_SIDE), r[:, 3] / (2 * INPUT_SIDE)
    return np.stack([cx - hw, cy - hh, cx + hw, cy + hh], axis=1)


def _iou(box: np.ndarray, boxes: np.ndarray) -> np.ndarray:
    lo = np.maximum(box[:2], boxes[:, :2])
    hi = np.minimum(box[2:4], boxes[:, 2:4])
    inter = np.prod(np.clip(hi - lo, 0, None), axis=1)
    area = np.prod(np.clip(box[2:4] - box[:2], 0, None))
    areas = np.prod(np.clip(boxes[:, 2:4] - boxes[:, :2], 0, None), axis=1)
    return inter / np.maximum(area + areas - inter, 1e-12)


def weighted_nms(boxes: np.ndarray, scores: np.ndarray, threshold: float, iou: float = 0.3) -> np.ndarray:
    """Merge overlapping boxes: (A, 4) boxes, (A,) scores -> (N, 5) ``[x0, y0, x1, y1, score]``, best first.

    The best remaining box takes every box overlapping it by more than ``iou`` (itself included);
    its output is their score-weighted mean box with its own score.
    """
    scores = np.asarray(scores, dtype=np.float64)
    order = np.argsort(-scores, kind="stable")
    order = order[scores[order] >= threshold]
    out = []
    while len(order):
        group = order[_iou(boxes[order[0]], boxes[order]) > iou]
        w = scores[group]
        out.append(np.r_[(boxes[group] * w[:, None]).sum(0) / w.sum(), scores[order[0]]])
        order = np.setdiff1d(order, group, assume_unique=True)
        order = order[np.argsort(-scores[order], kind="stable")]
    return np.asarray(out, dtype=np.float64).reshape(-1, 5)


class BlazeFace:
    """MediaPipe's short-range face detector (BlazeFace) in TensorFlow Lite.

    Args:
        model: weights file (None: :func:`find_blazeface_model`).
        threshold: score (0-1) above which an anchor's box is a face; MediaPipe's default 0.5.
        iou: overlap above which boxes are merged.
        calibration: detector box -> landmark box mapping.
        threads: TensorFlow Lite interpreter threads.
        name: this instance's name.
    Raises:
        ImportError: ``ai-edge-litert`` is not installed (``pip install ai-edge-litert``).
        FileNotFoundError: the weights file is missing.
        ValueError: the file is not a loadable short-range BlazeFace model (naming it), or a
            threshold or overlap outside (0, 1).
    """

    name = "blazeface"

    def __init__(self, model: str | Path | None = None, threshold: float = 0.5, iou: float = 0.3,
                 calibration: BoxCalibration | None = None, threads: int = 1, name: str | None = None):
        try:  # optional: ai-edge-litert has wheels for Linux and Apple-silicon macOS only (the chains skip this stage)
            import ai_edge_litert.interpreter  # noqa: F401
        except ImportError as exc:
            raise ImportError("the blazeface face detector needs TensorFlow Lite: pip install ai-edge-litert") from exc
        self.model_path = find_blazeface_model(model)
        if not 0.0 < float(threshold) < 1.0 or not 0.0 < float(iou) < 1.0:
            raise ValueError(f"blazeface threshold and iou must lie in (0, 1), got {threshold}, {iou}")
        self.threshold, self.iou, self.threads = float(threshold), float(iou), int(threads)
        self.calibration = calibration or BLAZEFACE_CALIBRATION
        if name:
            self.name = str(name)
        self._anchors = anchor_centres()
        self._interp, self._pid = None, None
        self._runner()  # a corrupt weights file fails here, not at the first image

    def _runner(self):
        # one interpreter per process: predict_folder detects in forked DataLoader workers
        if self._interp is None or self._pid != os.getpid():
            from ai_edge_litert.interpreter import Interpreter  # optional dependency (see __init__)

            try:
                it = Interpreter(model_path=str(self.model_path), num_threads=self.threads)
                it.allocate_tensors()
            except (ValueError, RuntimeError) as exc:
                raise ValueError(f"BlazeFace weights {self.model_path} could not be loaded: {exc}") from exc
            ins, outs = it.get_input_details(), {d["name"]: d["index"] for d in it.get_output_details()}
            if (len(ins) != 1 or tuple(ins[0]["shape"]) != (1, INPUT_SIDE, INPUT_SIDE, 3)
                    or not {"regressors", "classificators"} <= set(outs)):
                raise ValueError(f"{self.model_path} is not the short-range BlazeFace model: input "
                                 f"{[tuple(d['shape']) for d in ins]}, outputs {sorted(outs)}")
            self._interp, self._pid = (it, ins[0]["index"], outs["regressors"], outs["classificators"]), os.getpid()
        return self._interp

    def raw(self, rgb: np.ndarray) -> tuple[np.ndarray, np.ndarray, float, tuple[float, float]]:
        """Run the network on (H, W, 3) uint8 RGB.

        Returns:
            (896, 16) raw regressors (128-px units), (896,) scores (0-1), the padded square's side px,
            and the image's (x, y) offset px in that square.
        """
        rgb = check_rgb(rgb)
        h, w = rgb.shape[:2]
        side = max(h, w)
        oy, ox = (side - h) // 2, (side - w) // 2
        square = np.zeros((side, side, 3), np.uint8)
        square[oy:oy + h, ox:ox + w] = rgb
        interp = cv2.INTER_AREA if side > INPUT_SIDE else cv2.INTER_LINEAR
        x = cv2.resize(square, (INPUT_SIDE, INPUT_SIDE), interpolation=interp).astype(np.float32) / 127.5 - 1.0
        it, i_in, i_reg, i_cls = self._runner()
        it.set_tensor(i_in, x[None])
        it.invoke()
        reg = it.get_tensor(i_reg)[0]
        logits = np.clip(it.get_tensor(i_cls)[0, :, 0].astype(np.float64), -100.0, 100.0)
        return reg, 1.0 / (1.0 + np.exp(-logits)), float(side), (float(ox), float(oy))

    def detect(self, rgb: np.ndarray) -> np.ndarray:
        """(H, W, 3) uint8 RGB -> (N, 5) ``[x_min, y_min, x_max, y_max, score]`` px, best first."""
        reg, scores, side, (ox, oy) = self.raw(rgb)
        boxes = weighted_nms(decode_boxes(reg, self._anchors), scores, self.threshold, self.iou)
        # unit-square boxes of the padded square -> pixel edges of the image (pixel centres at integers)
        boxes[:, :4] = boxes[:, :4] * side - 0.5 - np.array([ox, oy, ox, oy])
        return boxes
