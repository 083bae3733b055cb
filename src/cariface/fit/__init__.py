"""Fitting a 3D face model to given 2D landmarks (the paper's dataset construction and Table 3).

* :mod:`cariface.fit.models`: the shape models (linear identity, identity + expression, the DR space).
* :mod:`cariface.fit.solver`: batched Levenberg-Marquardt over pose and shape with the silhouette update.
* :mod:`cariface.fit.dataset`: a landmark-only folder -> the release layout (``python -m cariface.fit``).
* :mod:`cariface.fit.table3`: Table 3 (landmark error, seconds per face, vertex error on synthetic data).

See docs/fitting.md.
"""

from .models import DRPCAShapeModel, DRShapeModel, LinearDRShapeModel, LinearShapeModel, face_model_linear, fit_vertex_ids
from .solver import DEFAULT_REGULARISER, LandmarkFit, fit_landmarks, initial_pose_2d

__all__ = [
    "DEFAULT_REGULARISER",
    "DRPCAShapeModel",
    "DRShapeModel",
    "LinearDRShapeModel",
    "LandmarkFit",
    "LinearShapeModel",
    "face_model_linear",
    "fit_landmarks",
    "fit_vertex_ids",
    "initial_pose_2d",
]
