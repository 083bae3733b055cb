"""Finding the face in a whole picture: detectors behind one interface and the box-to-crop calibration.

    from cariface.detect import make_detector
    det = make_detector("accurate")  # or "auto", "blazeface", "dlib_hog", "dlib_mmod", "opencv_haar", an object
                                     # with .detect
    boxes = det.detect(rgb)                  # (N, 5) [x_min, y_min, x_max, y_max, score], best first
    crop_box = det.calibration.landmark_box(boxes[0, :4])   # where the 68 landmarks are expected

See :mod:`cariface.detect.interface`, :mod:`cariface.detect.detectors`, :mod:`cariface.detect.blazeface` and
:mod:`cariface.detect.box_calibration` (fitted by ``python -m cariface.detect.calibrate_on_synthetic``).
"""

from .blazeface import BlazeFace, find_blazeface_model
from .box_calibration import BoxCalibration, fit_calibration
from .detectors import (DETECTORS, DetectorChain, DlibHOG, DlibMMOD, OpenCVHaar, StagedDetection, accurate_chain,
                        auto_chain, find_mmod_model, make_detector)
from .interface import FaceDetector

__all__ = ["BlazeFace", "BoxCalibration", "DETECTORS", "DetectorChain", "DlibHOG", "DlibMMOD", "FaceDetector",
           "OpenCVHaar", "StagedDetection", "accurate_chain", "auto_chain", "find_blazeface_model", "find_mmod_model",
           "fit_calibration", "make_detector"]
