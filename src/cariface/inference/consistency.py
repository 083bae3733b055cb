"""The mesh consistency step of the inference pipeline: one face, whose files agree.

:class:`MeshConsistency` is what ``Predictor(mesh_fit=...)`` calls on each picture's last
pass (:func:`cariface.inference.passes.run_passes`): it fits the network's mesh and pose to
the landmarks the network gives (:class:`cariface.fit.mesh_fit.MeshFit`) and, by default,
writes the fitted mesh's projections as the landmarks, so that ``NAME.txt`` is the
projection of ``NAME.obj``'s landmark vertices. Rows without a DR decoder (V-PCA, L-PCA)
pass through unchanged.
"""

from __future__ import annotations

import weakref
from typing import TYPE_CHECKING

import torch

from cariface.model.input_spec import check_fit_settings
from cariface.model.net_output import NetOutput

if TYPE_CHECKING:
    from cariface.fit.mesh_fit import MeshFit

__all__ = ["LANDMARK_CHOICES", "MESH_FIT_CHOICES", "MESH_SOURCE_FIT", "MeshConsistency", "fits_meshes",
           "resolve_mesh_fit"]

MESH_SOURCE_FIT = "fit"
"""``Prediction.mesh_source`` of a mesh fitted by this step."""
LANDMARK_CHOICES = ("mesh", "network")
"""Which landmarks are written after the fit: the fitted mesh's projections, or the network's own."""
MESH_FIT_CHOICES = ("fit", "network")
"""``Predictor(mesh_fit=...)`` by name: the consistency step (the default), or the raw network mesh."""


def fits_meshes(network) -> bool:
    """Whether ``network`` has a DR decoder the step can move along (not V-PCA, L-PCA, DR-PCA)."""
    return isinstance(getattr(getattr(network, "decoder", None), "last", None), torch.nn.Linear)


def resolve_mesh_fit(value, network, settings: dict | None = None):
    """``Predictor``'s ``mesh_fit`` argument -> None (the network's mesh) or a callable step.

    "fit" is :class:`MeshConsistency` where the network has a DR decoder (:func:`fits_meshes`),
    with ``settings`` (the checkpoint's recommendation,
    :func:`cariface.model.input_spec.recommended_fit`; None: the defaults), else None;
    "network" and None are None; a callable is itself.
    """
    if value is None or callable(value):
        return value
    if value not in MESH_FIT_CHOICES:
        raise ValueError(f"mesh_fit must be one of {MESH_FIT_CHOICES}, None or a callable "
                         f"(network, crops, output) -> output, got {value!r}")
    if value != "fit" or not fits_meshes(network):
        return None
    return MeshConsistency(**(settings or {}))


class MeshConsistency:
    """``mesh_fit(network, crops, output) -> output`` for the Predictor (module docstring).

    Args:
        landmarks: "mesh" (write the fitted mesh's projections: the files agree exactly) or
            "network" (keep the network's landmarks; the mesh is fitted to them).
        batch: faces per fit (the fit's cost grows with the batch only through its products).
        **settings: :data:`cariface.model.input_spec.MESH_FIT_DEFAULTS` overrides.
    """

    mesh_source = MESH_SOURCE_FIT

    def __init__(self, landmarks: str = "mesh", batch: int = 8, **settings):
        if landmarks not in LANDMARK_CHOICES:
            raise ValueError(f"mesh consistency landmarks must be one of {LANDMARK_CHOICES}, got {landmarks!r}")
        if int(batch) < 1:
            raise ValueError(f"mesh consistency batch must be >= 1, got {batch}")
        self.landmarks, self.batch = landmarks, int(batch)
        self.settings = check_fit_settings(settings, "mesh fit ")
        # one fit per network (its set-up solves for the landmark rows once)
        self._fits: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()

    def fit_for(self, network) -> MeshFit:
        """The (cached) :class:`MeshFit` of ``network``."""
        # the fit reaches the geometry (roma, torch's compiler): as much start-up as torch itself, so
        # it is imported when a step first runs (after a network is loaded), not with cariface.api
        from cariface.fit.mesh_fit import MeshFit

        fit = self._fits.get(network)
        if fit is None:
            fit = MeshFit.from_network(network, **self.settings)
            self._fits[network] = fit
        return fit

    @torch.no_grad()
    def __call__(self, network, crops: torch.Tensor, out: NetOutput) -> NetOutput:
        """Fit every row of ``out`` (its mesh included) to its landmarks; rows without a DR pass through."""
        if out.dr is None or out.pose is None or not fits_meshes(network):
            return out
        fit = self.fit_for(network)
        parts = [fit(out.dr[i:i + self.batch], out.pose[i:i + self.batch], out.landmarks[i:i + self.batch])
                 for i in range(0, out.dr.shape[0], self.batch)]
        cat = lambda key: torch.cat([getattr(p, key) for p in parts])  # noqa: E731
        lm = cat("landmarks") if self.landmarks == "mesh" else out.landmarks
        # the fitted DR is not kept: dr would no longer decode to these vertices
        return out._replace(vertices=cat("vertices"), pose=cat("pose"), landmark_ids=cat("landmark_ids"),
                            landmarks=lm.to(out.landmarks.dtype), dr=None)
