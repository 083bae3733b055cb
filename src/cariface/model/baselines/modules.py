"""The Table 2 rows' LightningModules: the network's training and test code around another network.

Each class is a :class:`~cariface.model.module.CariFaceModule` whose ``network_class`` is
a row of :mod:`cariface.model.baselines.networks`; only what the representation changes
is here:

* the fixed bases, set before training from the data module's training split when
  ``model.pca_init`` is true: V-PCA and L-PCA by their ``fit_representation``, which
  replaces the network's DR PCA initialisation (``init_decoder_from_training_pca``,
  called when fitting starts from scratch); DR-PCA by that same DR PCA initialisation
  (the map's ``basis_size`` is ``shape_dim``). All three scale the basis columns by the
  square root of the explained variance, so a unit code moves one standard deviation;
* L-PCA has no mesh: the vertex loss is zero and no vertex error or wireframe is reported.
"""

from __future__ import annotations

import logging
from typing import Any

import numpy as np

from cariface.data.formats import read_vertices
from cariface.eval.baselines import normalize_to_box
from cariface.model.baselines.linear_basis import LinearBasis, pca_basis
from cariface.model.baselines.networks import FixedDRPCANet, LandmarkPCANet, VertexPCANet
from cariface.model.decoder import START_SCALE
from cariface.model.losses import landmark_loss
from cariface.model.module import CariFaceModule
from cariface.space.pca import training_items

log = logging.getLogger(__name__)

__all__ = ["FixedDRPCAModule", "LandmarkPCAModule", "VertexPCAModule", "training_landmarks"]


def _training_meshes(datamodule, max_meshes: int | None) -> np.ndarray:
    """(N, V, 3) training meshes: the ones the DR PCA would use (``cariface.space.pca.training_items``)."""
    items = training_items(datamodule, max_meshes)
    if isinstance(items, np.ndarray):
        return items
    return np.stack([read_vertices(x) for x in items])


def training_landmarks(datamodule, max_items: int | None = None) -> np.ndarray:
    """(N, 68, 2) landmarks of the data module's training split (pixels of their images).

    Uses ``datamodule.train_landmarks()`` when it has one (the toy data), else the
    records of its training set (``cariface.data.CariDataModule``).
    """
    if hasattr(datamodule, "train_landmarks"):
        lm = np.asarray(datamodule.train_landmarks(), dtype=np.float64)
    else:
        if getattr(datamodule, "train_set", None) is None:
            datamodule.setup("fit")
        lm = np.stack([np.asarray(r.landmarks, dtype=np.float64) for r in datamodule.train_set.records])
    if max_items is not None and len(lm) > int(max_items):
        lm = lm[np.linspace(0, len(lm) - 1, int(max_items)).round().astype(int)]
    return lm


def _check_settings(settings: dict, allowed: tuple[str, ...]) -> dict:
    settings = dict(settings or {})
    # DR-PCA settings that mean nothing for a vertex / landmark basis, and the trained decoder's
    # start, which a fixed basis has no layers for, are accepted and ignored
    unknown = sorted(set(settings) - set(allowed) - {"source", "cache_dir", "start"})
    if unknown:
        raise ValueError(f"unknown model.pca settings {unknown}")
    return settings


def _fit_basis(head: LinearBasis, flat: np.ndarray, method: str, what: str) -> bool:
    """PCA of ``flat`` (N, D) samples into ``head``; False (mean kept) with fewer than 2 samples."""
    if len(flat) < 2:
        log.warning("%s: fewer than 2 %s; the basis stays zero (the mean shape)", method, what)
        return False
    mean, comp, var = pca_basis(flat, head.basis_size)
    head.init_from_pca(mean, comp, var)
    log.info("%s basis from %d %s (%d components)", method, len(flat), what, len(var))
    return True


class LandmarksOnly:
    """Mixin for the rows without a mesh (L-PCA, DAN, VCNN): their figures use only the landmark term.

    ``_losses`` gives a zero vertex term (it keeps the logs' keys) and the shared E_lan; ``test_step``
    hides the batch's meshes, so no vertex error is computed for points that are not a mesh.
    """

    def _losses(self, batch, out, lm2d):
        return lm2d.sum() * 0.0, landmark_loss(lm2d, batch["landmarks"].float(), self.hparams.loss_reduction)

    def test_step(self, batch, batch_idx):
        return super().test_step({k: v for k, v in batch.items() if k not in ("vertices", "has_vertices")},
                                 batch_idx)


class _StartScaled(CariFaceModule):
    """A row whose network takes ``start_scale`` (factor on the encoder head's shape rows at initialisation)."""

    def __init__(self, *args: Any, start_scale: float = START_SCALE, **kwargs: Any):
        self._start_scale = float(start_scale)  # read by build_network inside CariFaceModule.__init__
        super().__init__(*args, **kwargs)

    def build_network(self, template, **settings):
        return self.network_class(template, start_scale=self._start_scale, **settings)


class _FixedBasisModule(_StartScaled):
    """A module whose fixed basis ``fit_representation`` builds, in place of the decoder's DR PCA."""

    def fit_representation(self, datamodule, settings: dict) -> bool:  # pragma: no cover - overridden
        raise NotImplementedError

    def init_decoder_from_training_pca(self, datamodule) -> bool:
        return self.fit_representation(datamodule, dict(self.hparams.pca or {}))


class FixedDRPCAModule(_StartScaled):
    """DR-PCA detector (:class:`~cariface.model.baselines.networks.FixedDRPCANet`).

    Same arguments as :class:`CariFaceModule` plus ``start_scale``. ``decoder_hidden`` is ignored.
    No ``fit_representation``: the network's DR PCA initialisation (its cached PCA of the training
    meshes) fills the fixed map through ``init_decoder_from_pca``, with basis_size = shape_dim.
    """

    network_class = FixedDRPCANet


class VertexPCAModule(_FixedBasisModule):
    """V-PCA detector (:class:`~cariface.model.baselines.networks.VertexPCANet`).

    Same arguments as :class:`CariFaceModule` plus ``start_scale``. ``decoder_hidden`` is
    ignored; ``forward`` returns no ``dr``.
    """

    network_class = VertexPCANet

    def fit_representation(self, datamodule, settings: dict) -> bool:
        """The vertex PCA of the centred training meshes (``model.pca.max_meshes`` of them) into the map."""
        settings = _check_settings(settings, ("num_components", "max_meshes"))
        meshes = _training_meshes(datamodule, settings.get("max_meshes"))
        return _fit_basis(self.net.decoder, (meshes - meshes.mean(1, keepdims=True)).reshape(len(meshes), -1),
                          "V-PCA", "training meshes")


class LandmarkPCAModule(LandmarksOnly, _FixedBasisModule):
    """L-PCA detector (:class:`~cariface.model.baselines.networks.LandmarkPCANet`).

    Same arguments as :class:`CariFaceModule` plus ``start_scale``; the silhouette update
    is off (there is no contour to slide along); ``forward``'s ``vertices`` are the 68
    points (B, 68, 3), box units.
    """

    network_class = LandmarkPCANet

    def __init__(self, *args: Any, **kwargs: Any):
        kwargs["silhouette_update"] = False
        super().__init__(*args, **kwargs)

    def fit_representation(self, datamodule, settings: dict) -> bool:
        settings = _check_settings(settings, ("num_components", "max_meshes"))
        lm = training_landmarks(datamodule, settings.get("max_meshes"))
        return _fit_basis(self.net.decoder, normalize_to_box(lm).reshape(len(lm), -1), "L-PCA",
                          "training landmark sets")

    def on_test_epoch_end(self) -> None:
        super().on_test_epoch_end()
        if self.test_outputs:
            self.test_outputs["faces"] = np.zeros((0, 3), dtype=np.int64)  # points only: no wireframe
