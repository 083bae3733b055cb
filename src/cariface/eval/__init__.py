"""Evaluation: landmark/mesh metrics, baselines, reports and plots.

``cariface.eval.metrics``   landmark_errors, vertex_rmse, ced, auc, failure_rate, summarize
``cariface.eval.baselines`` mean_shape_baseline, mean_landmarks_baseline
``cariface.eval.report``    write_metrics_json, write_per_image_csv, write_eval_report, summarize_sweep
``cariface.eval.plots``     plot_ced, draw_landmarks_grid (imports matplotlib; not imported here)

Definitions and key names: docs/metrics.md.
"""

from cariface.eval.metrics import (
    LANDMARK_KEYS,
    auc,
    ced,
    failure_rate,
    landmark_errors,
    summarize,
    vertex_rmse,
)

__all__ = ["LANDMARK_KEYS", "auc", "ced", "failure_rate", "landmark_errors", "summarize", "vertex_rmse"]
