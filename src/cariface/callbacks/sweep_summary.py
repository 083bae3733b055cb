"""Hydra callback: after a multirun, tabulate every job's test figures.

Configured in ``conf/hydra/default.yaml`` under ``hydra.callbacks``; calls
``cariface.eval.report.summarize_sweep`` on the sweep folder, which writes
``summary.md`` and ``summary.csv`` (the paper's Table 1 layout). Lives in the
package and names nothing relative to the repository, so it works from an
installed wheel.
"""

from __future__ import annotations

import logging
from typing import Any

from hydra.experimental.callback import Callback
from omegaconf import DictConfig

log = logging.getLogger(__name__)


class SweepSummary(Callback):
    """Writes ``summary.md`` / ``summary.csv`` in ``hydra.sweep.dir`` at the end of a multirun.

    Args:
        prefix: metric key prefix to tabulate ("test/").
    """

    def __init__(self, prefix: str = "test/") -> None:
        self.prefix = prefix

    def on_multirun_end(self, config: DictConfig, **kwargs: Any) -> None:
        from cariface.eval.report import summarize_sweep

        sweep_dir = config.hydra.sweep.dir
        try:
            table, csv_path = summarize_sweep(sweep_dir, prefix=self.prefix)
        except (ValueError, FileNotFoundError) as exc:
            log.warning("sweep summary not written for %s: %s", sweep_dir, exc)
            return
        log.info("sweep summary: %s\n%s", csv_path, table)
        print(f"\nSweep summary ({csv_path.parent / 'summary.md'}):\n{table}")
