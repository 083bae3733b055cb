"""Writes a run's test outputs when testing ends.

Into ``output_dir`` (the run directory):
``metrics.json``        every ``test/...`` figure (means, AUC, failure rates,
                        vertex RMSE) plus the same figures of the mean-shape
                        baseline under ``baseline/mean_shape/...``;
``test_per_image.csv``  one row per scored test image (model and baseline errors);
``test_skipped.csv``    the test samples left out (``data.on_bad_sample=skip``), by reason;
                        their counts are in metrics.json (``test/num_scored``,
                        ``test/num_skipped``, ``test/skipped/<reason>``);
``ced.png``             CED of the model vs the mean-shape baseline (inter-ocular NME),
                        and the real set's curve when a RealTransfer callback scored one;
``bias.png``            the shared per-landmark error (mean signed error, inter-ocular
                        units) of the synthetic test images, as arrows;
``test_grid.png``       test crops with GT (green) and predicted (red)
                        landmarks and the projected mesh;
``test_mesh_per_image.csv``  when the tested folder has reference meshes (``alive/``, or the
                        ``mesh_reference`` folder): per picture with a reference, the 3D scores
                        of our mesh and of the mean shape (:mod:`cariface.eval.mesh3d`), whose
                        means are ``test/mesh_*`` in metrics.json (docs/metrics.md).
Figures come from :mod:`cariface.eval`; the module collects predictions in
``pl_module.test_outputs`` (see ``CariFaceModule.on_test_epoch_end``).
"""

from __future__ import annotations

import logging
import math
from pathlib import Path
from typing import Any

import lightning as L
import numpy as np

from cariface.utils.run import to_plain

log = logging.getLogger(__name__)


def test_figures(outputs: dict[str, Any], auc_threshold=None, failure_threshold=None) -> tuple[dict, dict]:
    """Metrics and per-image columns of the model and the mean-shape baseline.

    Args:
        outputs: ``CariFaceModule.test_outputs``: pred, gt (N,68,2) crop pixels,
            vertex_rmse (N,) (NaN without mesh), names, template_landmarks_3d (68,3).
        auc_threshold, failure_threshold: passed to ``cariface.eval.metrics.summarize``.
    Returns:
        (metrics {key: float}, per-image columns {key: (N,)}).
    """
    from cariface.eval.baselines import mean_shape_baseline
    from cariface.eval.metrics import landmark_errors, summarize
    from cariface.eval.regions import region_errors, region_summary

    gt = outputs["gt"]
    errs = landmark_errors(outputs["pred"], gt)
    base = landmark_errors(mean_shape_baseline(outputs["template_landmarks_3d"], gt), gt)
    metrics = summarize(errs, "test/", auc_threshold, failure_threshold)
    metrics.update(region_summary(outputs["pred"], gt, "test/"))
    metrics.update(summarize(base, "baseline/mean_shape/", auc_threshold, failure_threshold))
    vr = np.asarray(outputs["vertex_rmse"], dtype=np.float64)
    if np.isfinite(vr).any():
        metrics["test/vertex_rmse"] = float(np.nanmean(vr))
        metrics["test/num_meshes"] = float(np.isfinite(vr).sum())
    ms = outputs.get("ms_per_image")
    if ms is not None and np.isfinite(ms):
        metrics["test/ms_per_image"] = float(ms)
    cols = dict(errs)
    cols.update({f"nme_{k}": v for k, v in region_errors(outputs["pred"], gt).items()})
    cols["vertex_rmse"] = vr
    cols.update({f"baseline_{k}": v for k, v in base.items()})
    return metrics, cols


class TestReport(L.Callback):
    """Writes metrics.json, the per-image CSV, the CED plot and the image grid after testing.

    Args:
        output_dir: folder to write into (the Hydra run dir); None: ``trainer.default_root_dir``.
        auc_threshold, failure_threshold: thresholds for AUC / failure rate
            (None: cariface.eval defaults; a number, list or per-key dict).
        ced_threshold: x-axis end of the CED plot (inter-ocular NME); None: 0.1, or
            larger (in steps of 0.05) so that 90 % of the baseline's images fit.
        grid_images: at most this many images in ``test_grid.png`` (0 disables the grid).
        extra: additional flat metrics to store; ``ckpt_path`` (the tested checkpoint,
            ``trainer.ckpt_path``) and ``global_step`` (when the trainer has trained) are
            added unless given here.
        mesh_reference: reference meshes for ``test/mesh_*``: "auto" (``alive/`` in the data
            module's root, when there), a folder, or None (off). The meshes of the test pictures
            that have a reference are predicted again, batch by batch, and scored against it.

    The test metrics are computed here once, over the whole split (the module only
    collects predictions), stored in :attr:`metrics` and sent to the trainer's loggers.
    """

    __test__ = False  # not a pytest class

    def __init__(self, output_dir: str | None = None, auc_threshold=None, failure_threshold=None,
                 ced_threshold: float | None = None, grid_images: int = 16, extra: dict | None = None,
                 mesh_reference: str | None = "auto"):
        self.output_dir = output_dir
        self.auc_threshold = to_plain(auc_threshold)
        self.failure_threshold = to_plain(failure_threshold)
        self.ced_threshold = None if ced_threshold is None else float(ced_threshold)
        self.grid_images = int(grid_images)
        self.extra = dict(to_plain(extra) or {})
        self.mesh_reference = mesh_reference
        self.metrics: dict[str, float] = {}
        self._mesh_scorer = None
        self._mesh_rows: list = []
        self._mesh_skipped = 0
        self.mesh_rows: list = []  # the last test's MeshRow per scored picture, in name order

    def on_test_start(self, trainer, pl_module) -> None:
        from cariface.eval.real_mesh import MeshScorer, can_give_meshes, reference_folder

        self._mesh_scorer, self._mesh_rows, self._mesh_skipped, self.mesh_rows = None, [], 0, []
        if not can_give_meshes(pl_module):
            return
        dm = getattr(trainer, "datamodule", None)
        # the folder as given (a synthetic data module would build its dataset on asking for `root`)
        root = getattr(dm, "_root", None) if hasattr(dm, "_root") else getattr(dm, "root", None)
        where = reference_folder(root, self.mesh_reference)
        if where is not None:
            self._mesh_scorer = MeshScorer(where)
            log.info("TestReport: test meshes scored against the references in %s", where)

    def on_test_batch_end(self, trainer, pl_module, outputs, batch, batch_idx, dataloader_idx=0) -> None:
        if self._mesh_scorer is None or "image" not in batch:
            return
        from cariface.eval.real_mesh import predict_meshes

        names = [str(n) for n in batch.get("name", [])]
        sel = [i for i, n in enumerate(names) if self._mesh_scorer.has(n)]
        self._mesh_skipped += len(names) - len(sel)
        if not sel:
            return
        verts, ids = predict_meshes(pl_module, batch["image"][sel])
        tpl = pl_module.template
        rows, _ = self._mesh_scorer.score([names[i] for i in sel], verts, ids, np.asarray(tpl.faces), tpl)
        self._mesh_rows.extend(rows)

    def on_test_epoch_end(self, trainer, pl_module) -> None:
        if self._mesh_scorer is None:
            return
        from cariface.utils.distributed import gather_objects

        rows = [r for share in gather_objects(self._mesh_rows) for r in share]
        self._mesh_skipped = int(sum(gather_objects(self._mesh_skipped)))
        self.mesh_rows = sorted({r.name: r for r in rows}.values(), key=lambda r: r.name)  # once per picture
        self._mesh_rows = []

    def on_test_end(self, trainer, pl_module) -> None:
        if not trainer.is_global_zero:
            return
        outputs = getattr(pl_module, "test_outputs", None)
        if not outputs:
            log.warning("TestReport: the module collected no test outputs; nothing written")
            return
        from cariface.eval.coverage import coverage_line, coverage_metrics
        from cariface.eval.report import write_metrics_json, write_per_image_csv

        out = Path(self.output_dir or trainer.default_root_dir)
        out.mkdir(parents=True, exist_ok=True)
        skipped = outputs.get("skipped", [])
        setup_skipped = [s for s in getattr(getattr(trainer, "datamodule", None), "skipped", None) or []
                         if str(s).startswith("test/")]
        coverage = coverage_metrics(len(outputs.get("names", [])), skipped, setup_skipped)
        if skipped or setup_skipped:
            _write_skipped_csv(out / "test_skipped.csv", skipped, setup_skipped)
        if "pred" not in outputs:  # every test image was left out: counts only, no figures
            log.error("TestReport: no test image could be scored (%s)", coverage_line(coverage))
            self.metrics = {**coverage, **self.extra}
            write_metrics_json(out / "metrics.json", self.metrics)
            return
        metrics, cols = test_figures(outputs, self.auc_threshold, self.failure_threshold)
        if self._mesh_scorer is not None:
            from cariface.eval.real_mesh import rows_columns, rows_figures

            metrics.update(rows_figures(self.mesh_rows, "test/", self._mesh_skipped))
            if self.mesh_rows:
                write_per_image_csv(out / "test_mesh_per_image.csv", [r.name for r in self.mesh_rows],
                                    rows_columns(self.mesh_rows))
        real = next((cb for cb in trainer.callbacks if hasattr(cb, "test_errors")), None)
        if real is not None:  # the RealTransfer callback's crop-scale sweep of the tested weights
            metrics.update(real.test_metrics)
        for lg in trainer.loggers:
            lg.log_metrics({k: v for k, v in metrics.items() if math.isfinite(v)}, step=trainer.global_step)
        run = {"ckpt_path": str(trainer.ckpt_path or "")}
        if trainer.global_step:
            run["global_step"] = float(trainer.global_step)
        metrics.update({**coverage, **run, **self.extra})
        self.metrics = metrics
        write_metrics_json(out / "metrics.json", metrics)
        write_per_image_csv(out / "test_per_image.csv", outputs["names"], cols)
        try:  # figures are a bonus: a plotting failure must not lose the metrics
            from cariface.eval.plots import draw_landmarks_grid, plot_ced

            t = self.ced_threshold
            if t is None:
                q = float(np.nanpercentile(np.concatenate([cols["nme_iod"], cols["baseline_nme_iod"]]), 90))
                t = max(0.1, float(np.ceil(q / 0.05) * 0.05))
            curves = {"model, synthetic test": cols["nme_iod"], "mean shape (GT box)": cols["baseline_nme_iod"]}
            for s, e in (real.test_errors.items() if real is not None else ()):
                curves[f"model, real (crop {s:g})"] = e
            for s, e in (getattr(real, "test_errors_refined", {}).items() if real is not None else ()):
                curves[f"model, real (crop {s:g}, refined)"] = e
            if len(curves) > 2:
                t = max(t, 0.3)
            plot_ced(curves, out / "ced.png", t, key="nme_iod")
            from cariface.eval.plots import plot_bias
            from cariface.eval.regions import landmark_bias

            ref = outputs["template_landmarks_3d"][:, :2] * np.array([1.0, -1.0])
            ref = (ref - ref.mean(axis=0)) / np.linalg.norm(ref[36] - ref[45])
            plot_bias(landmark_bias(outputs["pred"], outputs["gt"]), ref, out / "bias.png",
                      title=f"mean signed error over {len(outputs['gt'])} synthetic test images")
            if self.grid_images > 0 and "images" in outputs:
                n = min(self.grid_images, len(outputs["images"]))
                labels = [f"{100 * e:.1f}%" for e in cols["nme_iod"][:n]]
                draw_landmarks_grid(outputs["images"][:n], outputs["gt"][:n], outputs["pred"][:n],
                                    out / "test_grid.png", mesh_points=outputs["mesh_2d"][:n],
                                    faces=outputs["faces"], max_images=n, labels=labels)
        except Exception as exc:  # noqa: BLE001
            log.warning("TestReport: figures not written (%s: %s)", type(exc).__name__, exc)
        log.info("test report written to %s", out)


def _write_skipped_csv(path: Path, skipped: list[dict], setup_skipped: list[str]) -> None:
    """``name,reason,detail`` rows of the test samples left out (loading and split reading)."""
    import csv
    import io

    from cariface.utils.files import atomic_write_text

    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["name", "reason", "detail"])
    for s in skipped:
        w.writerow([s["name"], s["reason"], s.get("detail", "")])
    for s in setup_skipped:
        name, _, why = str(s).removeprefix("test/").partition(": ")
        w.writerow([name, "bad_labels", why])
    atomic_write_text(path, buf.getvalue())
