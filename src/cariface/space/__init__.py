"""The paper's nonlinear parametric model: reference set, Eq. 5 weight fitting, DR PCA.

One import point for the three parts, each in its own module:

* :mod:`cariface.space.reference_set`: the template plus n deformed meshes as DRs
  (``builtin_reference_set``, ``reference_set_from_meshes``), cached by content.
* :mod:`cariface.space.reference_weights`: Eq. 5, the reference set's combination weights fitted
  to target meshes by Levenberg-Marquardt (``fit_meshes``, ``fit_combination``), batched, float64,
  closed-form normal equations.
* :mod:`cariface.space.pca`: ``DRPCA`` and ``load_or_build_pca`` (decoder
  initialisation, 500 components) and ``drpca_representation`` (210 components).

See docs/parametric_model.md.
"""

from .reference_weights import CombinationBasis, FitResult, RingData, WeightFit, fit_combination, fit_meshes
from .pca import DRPCA, dataset_vertex_files, drpca_representation, load_or_build_pca
from .reference_set import (
    ReferenceSet,
    builtin_reference_meshes,
    builtin_reference_set,
    encode_meshes,
    load_vertices,
    reference_set_from_meshes,
)

__all__ = [
    "DRPCA",
    "CombinationBasis",
    "FitResult",
    "ReferenceSet",
    "RingData",
    "WeightFit",
    "builtin_reference_meshes",
    "builtin_reference_set",
    "dataset_vertex_files",
    "drpca_representation",
    "encode_meshes",
    "fit_combination",
    "fit_meshes",
    "load_or_build_pca",
    "load_vertices",
    "reference_set_from_meshes",
]
