"""Scores the model on a real, landmark-only caricature folder at every validation and after testing.

The real set (Caricature-Data layout, e.g. the development caricatures) is cropped
once, the way :class:`cariface.api.Predictor` crops a ground-truth
box, and scored with the label-free contour rule (:mod:`cariface.eval.transfer`).
The figures are *logged only* (``real/nme_iod``, ``real/nme_<region>``,
``real/bias_<region>_{x,y}``, ``real/fr_nme_iod@0.1`` ...): the checkpoint choice
keeps monitoring the synthetic ``val/nme_iod`` unless a config names a ``real/``
key on purpose. After testing, the tested weights are scored at each of
``test_scales`` (``real_test/s1.2/nme_iod`` ...); :class:`TestReport` adds those to
``metrics.json`` and overlays the real CED on the synthetic one. When the model
recommends refinement passes (``model.predict_refine``), the sweep is scored again
the way the Predictor runs it by default (``real_test/refined/s1.2/nme_iod`` ...).

When the real folder holds reference meshes (``alive/``, :mod:`cariface.eval.mesh3d`), the
predicted meshes are scored against them too, beside the 2D figures: ``real/mesh_lm3d``
(inner 3D landmark error after a similarity on the inner landmarks), ``real/mesh_lm3d_all``
(contour included), ``real/mesh_surface`` (reference face region to our surface), each also
``..._mean_shape`` for the template's mean shape, ``real/mesh_lm3d_ratio``,
``real/mesh_closer_than_mean`` (images where ours is closer), ``real/mesh_num_images`` and
``real/mesh_num_skipped`` (pictures without a reference); after testing the same under
``real_test/s<scale>/`` for the one-pass sweep (the refined sweep scores landmarks only).
Units: the reference's outer-eye-corner distance (docs/metrics.md).

Where the folder is: an absolute path as it is; a relative one (the default
``../shared/reference/caricature_data_dev``, or ``$CARIFACE_REAL_DEV``) in the current
directory, else relative to the repository's root (:func:`cariface.eval.real_mesh.resolve_folder`),
so a run started from any directory finds the shared folder beside the checkout.

A missing folder is logged once and the callback does nothing (the package never
needs the real set at run time).
"""

from __future__ import annotations

import logging

import lightning as L
import numpy as np

log = logging.getLogger(__name__)


class RealTransfer(L.Callback):
    """Real-transfer figures beside the synthetic validation.

    Args:
        folder: Caricature-Data folder; a relative path is looked up in the current directory,
            then in the repository's root (module docstring). None or absent: the callback is off.
        crop_scale: crop side / larger side of the landmark box during validation (Predictor's 1.2).
        test_scales: crop scales scored after testing (the crop-scale sweep).
        prefix: key prefix of the validation figures.
        max_images: score only the first this many images (sorted by name); None: all.
        batch_size: images per forward pass.
        mesh_reference: reference meshes for the ``mesh_*`` figures: "auto" (``folder/alive`` when
            it is there), a folder, or None (off).
    """

    def __init__(self, folder: str | None = None, crop_scale: float = 1.2,
                 test_scales=(1.0, 1.2, 1.4), prefix: str = "real/", max_images: int | None = None,
                 batch_size: int = 16, mesh_reference: str | None = "auto"):
        from cariface.eval.real_mesh import resolve_folder

        self.folder = resolve_folder(folder)
        self.mesh_reference = mesh_reference
        self._mesh_scorer = None  # MeshScorer, read on first use; False: no references
        self.crop_scale = float(crop_scale)
        self.test_scales = tuple(float(s) for s in (test_scales or ()))
        self.prefix = str(prefix)
        self.max_images = None if max_images is None else int(max_images)
        self.batch_size = int(batch_size)
        self._sets: dict[float, object] = {}
        self._warned = False
        self.metrics: dict[str, float] = {}
        self.test_metrics: dict[str, float] = {}
        self.test_errors: dict[float, np.ndarray] = {}
        self.test_errors_refined: dict[float, np.ndarray] = {}
        self.mesh_rows: list = []  # the last validation's MeshRow per scored picture
        self.last_mesh_rows: list = []  # those of the last _score call
        self.test_mesh_rows: dict[float, list] = {}

    @property
    def active(self) -> bool:
        if self.folder is not None and self.folder.is_dir():
            return True
        if not self._warned:
            log.warning("RealTransfer: no real folder at %s; real/* figures are off", self.folder)
            self._warned = True
        return False

    def mesh_scorer(self):
        """The :class:`~cariface.eval.real_mesh.MeshScorer` of the real folder's references, or None.

        A named reference folder that is missing or malformed is an error; an ``alive/`` found by
        "auto" that cannot be read is logged and the mesh figures are off."""
        if self._mesh_scorer is None:
            from cariface.eval.real_mesh import MeshScorer, reference_folder

            where = reference_folder(self.folder, self.mesh_reference)
            self._mesh_scorer = False
            if where is not None:
                try:
                    self._mesh_scorer = MeshScorer(where)
                except (OSError, ValueError) as exc:
                    if str(self.mesh_reference) != "auto":
                        raise
                    log.warning("RealTransfer: reference meshes in %s not read (%s); real/mesh_* are off", where, exc)
            log.info("RealTransfer: %s", f"mesh figures against {where}" if self._mesh_scorer else
                     "no reference meshes; real/mesh_* are off")
        return self._mesh_scorer or None

    def _set(self, pl_module, scale: float):
        from cariface.eval.transfer import load_real_set

        if scale not in self._sets:
            self._sets[scale] = load_real_set(self.folder, int(pl_module.hparams.image_size), scale,
                                              self.max_images)
        return self._sets[scale]

    def _score(self, pl_module, scale: float, prefix: str, refine: tuple | None = None
               ) -> tuple[dict[str, float], np.ndarray]:
        """Figures and per-image NME iod at one crop scale; ``refine``: None (one pass) or
        (input spec, original pictures, passes, context, tol) for the Predictor's refinement.
        One-pass figures include the ``mesh_*`` ones when there are references (:attr:`last_mesh_rows`)."""
        import torch

        from cariface.eval.metrics import landmark_errors
        from cariface.eval.real_mesh import can_give_meshes
        from cariface.eval.transfer import predict_real, real_figures, refined_predictions

        real = self._set(pl_module, scale)
        was_training = pl_module.training
        pl_module.eval()
        try:
            with torch.no_grad():
                if refine is None:
                    pred = predict_real(pl_module, real, self.batch_size)
                else:
                    spec, originals, passes, context, tol = refine
                    pred = refined_predictions(pl_module, spec, real, originals, passes, context, self.batch_size,
                                               refine_tol=tol)
            figs = real_figures(pred, real.gt, prefix)
            self.last_mesh_rows = []
            # the rows without a mesh (L-PCA, DAN, VCNN: their "vertices" are the 68 points) have none to score
            scorer = self.mesh_scorer() if refine is None and can_give_meshes(pl_module) else None
            if scorer is not None:
                from cariface.eval.real_mesh import predict_meshes, rows_figures

                with torch.no_grad():
                    verts, ids = predict_meshes(pl_module, real.images, self.batch_size)
                tpl = pl_module.template
                self.last_mesh_rows, skipped = scorer.score(real.names, verts, ids, np.asarray(tpl.faces), tpl)
                figs.update(rows_figures(self.last_mesh_rows, prefix, skipped))
        finally:
            pl_module.train(was_training)
        return figs, landmark_errors(pred, real.gt)["nme_iod"]

    def _sweep(self, pl_module, prefix: str, errors: dict, how: str, refine: tuple | None = None) -> None:
        """Score every test scale into ``test_metrics`` (``<prefix>s1.2/...``, ``<prefix>scale_spread``)
        and ``errors``, and log the NME iod by crop scale (``how``: how the model was run)."""
        vals = []
        for s in self.test_scales:
            figs, errors[s] = self._score(pl_module, s, f"{prefix}s{s:g}/", refine)
            self.test_metrics.update(figs)
            if self.last_mesh_rows:
                self.test_mesh_rows[s] = self.last_mesh_rows
            vals.append(figs[f"{prefix}s{s:g}/nme_iod"])
        self.test_metrics[f"{prefix}scale_spread"] = float(max(vals) - min(vals))
        log.info("real transfer after test, %s: %s (NME iod by first crop scale)", how,
                 ", ".join(f"{s:g}: {100 * v:.2f} %" for s, v in zip(self.test_scales, vals)))

    @staticmethod
    def _scores(pl_module) -> bool:
        # the mesh networks only: the ERT row of Table 2 has no forward pass to crop for
        return hasattr(pl_module, "net")

    def on_validation_epoch_end(self, trainer, pl_module) -> None:
        if trainer.sanity_checking or not self.active or not self._scores(pl_module):
            return
        figs, _ = self._score(pl_module, self.crop_scale, self.prefix)
        self.metrics, self.mesh_rows = figs, self.last_mesh_rows
        pl_module.log_dict(figs, batch_size=len(self._sets[self.crop_scale].names))

    def on_test_epoch_end(self, trainer, pl_module) -> None:
        if not self.active or not self._scores(pl_module):
            return
        self.test_metrics, self.test_errors, self.test_errors_refined, self.test_mesh_rows = {}, {}, {}, {}
        if not self.test_scales:
            return
        self._sweep(pl_module, "real_test/", self.test_errors, "one pass")
        # again the way the Predictor runs the checkpoint by default: its recommended refinement
        from cariface.model.input_spec import InputSpec, recommended_refine

        rec = recommended_refine(pl_module.hparams)
        if rec["passes"] == 0:
            return
        from cariface.eval.transfer import read_originals

        spec = InputSpec.from_datamodule(getattr(trainer, "datamodule", None), int(pl_module.hparams.image_size))
        # every scale's set holds the same images in the same order
        originals = read_originals(self.folder, self._set(pl_module, self.test_scales[0]).names)
        self._sweep(pl_module, "real_test/refined/", self.test_errors_refined,
                    f"{rec['passes']} refinement pass(es), context {rec['context']}"
                    + ("" if rec["tol"] is None else f", stop below a crop change of {rec['tol']:g}"),
                    (spec, originals, rec["passes"], rec["context"], rec["tol"]))
