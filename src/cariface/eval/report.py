"""Evaluation reports: ``metrics.json``, per-image CSV, and Hydra sweep summaries.

Every file is written atomically (a temporary file in the same folder, then
``os.replace``), so an interrupted job never leaves a half-written report.

``write_metrics_json(path, metrics, merge=True) -> Path``
    Flat ``{key: float}`` (keys as :func:`cariface.eval.metrics.summarize` makes
    them); merged into the keys of an existing file; non-finite values -> ``null``.
``read_metrics_json(path) -> dict``
``write_per_image_csv(path, names, errors) -> Path``
    One row per image: ``name`` then one column per per-image metric.
``write_eval_report(out_dir, names, errors, prefix="test/", baselines=None) -> dict``
    The three files of one evaluated split: ``metrics.json`` (merged),
    ``<split>_per_image.csv`` and ``<split>_ced_nme_iod.png``.
``run_summary(metrics, output_dir) -> str``
    The lines train and evaluate print at the end of a run (test NMEs in percent
    beside the mean-shape baseline, vertex RMSE).
``summarize_sweep(sweep_dir, prefix="test/") -> (markdown, csv_path)``
    Collects every job of a Hydra multirun folder into ``summary.md`` and
    ``summary.csv`` (paper Table 1 layout, NMEs in percent).
"""

from __future__ import annotations

import csv
import io
import json
import math
import os
import re
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from cariface.eval.coverage import coverage_line
from cariface.eval.metrics import summarize, to_numpy
from cariface.eval.plots import plot_ced
from cariface.utils.files import atomic_write_bytes, atomic_write_text  # noqa: F401 - part of this module's API
from cariface.utils.job_state import read_job_record

TABLE_COLUMNS: tuple[tuple[str, str, float, int], ...] = (
    ("mean_px", "mean error (px)", 1.0, 2),
    ("nme_ipn", "inter-pupil NME (%)", 100.0, 2),
    ("nme_iod", "inter-ocular NME (%)", 100.0, 2),
    ("nme_diag", "diagonal NME (%)", 100.0, 2),
)
"""(metric key, column title, factor, decimals) of the paper's Table 1; NMEs shown x100."""

OPTIONAL_COLUMNS: tuple[tuple[str, str, float, int], ...] = (
    ("vertex_rmse", "vertex RMSE", 1.0, 4),
    ("ms_per_image", "ms / image", 1.0, 1),
    ("num_scored", "images scored", 1.0, 0),
    ("num_skipped", "images skipped", 1.0, 0),
)
"""Shown only when at least one job reports them."""


def _jsonable(value: Any, key: str) -> Any:
    if hasattr(value, "detach"):  # torch scalar
        value = value.detach().cpu().numpy()
    if isinstance(value, np.ndarray):
        if value.size != 1:
            raise ValueError(f"metrics[{key!r}] must be a scalar, got an array of shape {value.shape}")
        value = value.item()
    if isinstance(value, (np.generic,)):
        value = value.item()
    if isinstance(value, bool) or value is None or isinstance(value, str):
        return value
    if isinstance(value, int):
        return value
    if isinstance(value, float):
        return value if math.isfinite(value) else None  # strict JSON has no NaN
    if isinstance(value, (list, tuple)):
        return [_jsonable(v, key) for v in value]
    if isinstance(value, Mapping):
        return {str(k): _jsonable(v, key) for k, v in value.items()}
    raise ValueError(f"metrics[{key!r}] has a type JSON cannot hold: {type(value).__name__}")


def read_metrics_json(path: str | os.PathLike) -> dict[str, Any]:
    """Read a ``metrics.json`` written by :func:`write_metrics_json`.

    Raises:
        FileNotFoundError: no such file. ValueError: not a JSON object.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"metrics file not found: {path}")
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except json.JSONDecodeError as exc:
        raise ValueError(f"{path} is not valid JSON: {exc}") from exc
    if not isinstance(data, dict):
        raise ValueError(f"{path} must hold a JSON object (key -> value), got {type(data).__name__}")
    return data


def write_metrics_json(path: str | os.PathLike, metrics: Mapping[str, Any], merge: bool = True) -> Path:
    """Write a flat metrics dict to ``path`` atomically.

    Args:
        path: target file (usually ``<run_dir>/metrics.json``).
        metrics: ``{key: number}``; numpy / torch scalars are converted,
            NaN and inf become ``null``.
        merge: keep the keys of an existing file that ``metrics`` does not
            overwrite (e.g. ``val/...`` written earlier, ``test/...`` now).
    Returns:
        The path written. Keys are sorted in the file.
    """
    path = Path(path)
    out: dict[str, Any] = {}
    if merge and path.exists():
        out.update(read_metrics_json(path))
    for key, value in metrics.items():
        out[str(key)] = _jsonable(value, str(key))
    return atomic_write_text(path, json.dumps(out, indent=2, sort_keys=True) + "\n")


def write_per_image_csv(path: str | os.PathLike, names: Sequence[str], errors: Mapping[str, Any]) -> Path:
    """Write one CSV row per image: ``name`` and every per-image metric.

    Args:
        path: target CSV file.
        names: N image names (e.g. a batch's ``name`` entries).
        errors: mapping key -> (N,) per-image values (numpy or torch).
    Returns:
        The path written. Floats are written with full precision (``repr``).
    """
    names = [str(n) for n in names]
    cols: dict[str, np.ndarray] = {}
    for key, values in errors.items():
        arr = to_numpy(values, f"errors[{key!r}]")
        if arr.shape != (len(names),):
            raise ValueError(f"errors[{key!r}] must have shape ({len(names)},) to match names, got {arr.shape}")
        cols[str(key)] = arr
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(["name", *cols])
    for i, name in enumerate(names):
        writer.writerow([name, *(repr(float(cols[k][i])) for k in cols)])
    return atomic_write_text(path, buf.getvalue())


def _override_key(override: str) -> tuple[str, str]:
    # Hydra override grammar: [~|+|++]key[@pkg]=value; keep key and value only.
    key, sep, value = override.partition("=")
    key = key.lstrip("~+")
    return key, (value if sep else "")


def _job_dirs(sweep_dir: Path) -> list[Path]:
    jobs = [p for p in sweep_dir.iterdir()
            if p.is_dir() and not p.name.startswith(".")
            and ((p / ".hydra").is_dir() or (p / "metrics.json").is_file())]

    def order(p: Path) -> tuple[int, int | str]:
        return (0, int(p.name)) if p.name.isdigit() else (1, p.name)

    return sorted(jobs, key=order)


def _find_metrics(job_dir: Path) -> Path | None:
    direct = job_dir / "metrics.json"
    if direct.is_file():
        return direct
    found = sorted(job_dir.rglob("metrics.json"), key=lambda p: (len(p.parts), str(p)))
    return found[0] if found else None


def _read_overrides(job_dir: Path) -> list[str]:
    path = job_dir / ".hydra" / "overrides.yaml"
    if not path.is_file():
        return []
    try:
        data = yaml.safe_load(path.read_text(encoding="utf-8"))
    except yaml.YAMLError as exc:
        raise ValueError(f"{path} is not valid YAML: {exc}") from exc
    if data is None:
        return []
    if not isinstance(data, list):
        raise ValueError(f"{path} must hold a YAML list of 'key=value' strings, got {type(data).__name__}")
    return [str(o) for o in data]


def _fmt(value: Any, factor: float, decimals: int) -> str:
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return "nan"
    try:
        return f"{float(value) * factor:.{decimals}f}"
    except (TypeError, ValueError):
        return str(value)


def _md_escape(text: str) -> str:
    return text.replace("|", "\\|")


def run_summary(metrics: Mapping[str, float], output_dir: str | os.PathLike) -> str:
    """The end-of-run summary: the output folder, then one line per test metric present.

    Args:
        metrics: flat ``{key: float}`` of the run (``test/nme_iod`` etc., fractions; ``test/mean_px``
            pixels; ``baseline/mean_shape/<key>`` beside them when the test report wrote it).
        output_dir: the run directory.
    Returns:
        the text, lines joined with newlines (NMEs in percent, 2 decimals).
    """
    lines = [f"outputs: {output_dir}"]
    for key, label in (("nme_iod", "inter-ocular NME"), ("nme_ipn", "inter-pupil NME"),
                       ("nme_diag", "diagonal NME"), ("mean_px", "mean error px")):
        if f"test/{key}" in metrics:
            scale = 1.0 if key == "mean_px" else 100.0
            unit = "" if key == "mean_px" else " %"
            base = metrics.get(f"baseline/mean_shape/{key}")
            lines.append(
                f"  test {label}: {scale * metrics[f'test/{key}']:.2f}{unit}"
                + ("" if base is None else f"   (mean-shape baseline: {scale * base:.2f}{unit})")
            )
    if "test/vertex_rmse" in metrics:
        lines.append(f"  test vertex RMSE: {metrics['test/vertex_rmse']:.4f} template units")
    if (images := coverage_line(metrics)) is not None:
        lines.append(f"  test images: {images}")
    return "\n".join(lines)


def summarize_sweep(sweep_dir: str | os.PathLike, prefix: str = "test/") -> tuple[str, Path]:
    """Tabulate every job of a Hydra multirun folder.

    A job is a sub-folder (``0/``, ``1/``, ...) holding ``.hydra/`` or a
    ``metrics.json``; its overrides come from ``.hydra/overrides.yaml`` and its
    figures from ``metrics.json`` (in the job folder, else the shallowest one
    below it). Writes ``summary.md`` and ``summary.csv`` in ``sweep_dir``.

    Columns: ``job``, one column per override key seen in any job (e.g.
    ``data.use_augmented``; leading ``+``/``++``/``~`` dropped; empty where a
    job does not set it), ``status`` (``ok``; without ``metrics.json``, by the job's ``job.json``:
    ``unfinished`` (a rerun resumes it), ``interrupted``, ``untested`` (``test=false``), else ``failed``),
    then the paper's Table 1 figures from ``<prefix>mean_px``,
    ``<prefix>nme_ipn``, ``<prefix>nme_iod``, ``<prefix>nme_diag`` (NMEs x100,
    2 decimals, vertex RMSE 4; the status for jobs without figures, ``-`` for a missing key) and
    ``<prefix>vertex_rmse``, ``<prefix>num_scored`` / ``<prefix>num_skipped`` (images
    scored and left out) and one ``skipped: <reason>`` column per reason, when any job has them. ``summary.csv`` keeps the
    same columns with unrounded values (NMEs also in percent) and an empty
    cell for a missing figure.

    Args:
        sweep_dir: the multirun folder (the one holding ``multirun.yaml``).
        prefix: metric key prefix to read.
    Returns:
        (markdown table text, path of ``summary.csv``).
    Raises:
        FileNotFoundError: ``sweep_dir`` missing. ValueError: no job found, or a
            corrupt ``overrides.yaml`` / ``metrics.json`` (named).
    """
    sweep = Path(sweep_dir)
    if not sweep.is_dir():
        raise FileNotFoundError(f"sweep folder not found: {sweep}")
    jobs = _job_dirs(sweep)
    if not jobs:
        raise ValueError(f"no Hydra job folders (sub-folders with .hydra/ or metrics.json) in {sweep}")

    records = []
    override_keys: list[str] = []
    for job in jobs:
        overrides = dict(_override_key(o) for o in _read_overrides(job))
        for k in overrides:
            if k not in override_keys:
                override_keys.append(k)
        mpath = _find_metrics(job)
        metrics = read_metrics_json(mpath) if mpath is not None else None
        records.append((job.name, overrides, metrics, "ok" if metrics is not None else _unscored_status(job)))

    figure_cols = list(TABLE_COLUMNS)
    for col in OPTIONAL_COLUMNS:
        if any(m is not None and m.get(prefix + col[0]) is not None for _, _, m, _ in records):
            figure_cols.append(col)
    reasons = sorted({k[len(prefix):] for _, _, m, _ in records if m is not None for k in m
                      if k.startswith(prefix + "skipped/")})
    figure_cols += [(r, f"{r.replace('/', ': ')}", 1.0, 0) for r in reasons]  # skipped images by reason

    header = ["job", *override_keys, "status", *(col[1] for col in figure_cols)]
    md_rows, csv_rows = [], []
    for name, overrides, metrics, status in records:
        base = [name, *(overrides.get(k, "") for k in override_keys)]
        if metrics is None:
            md_rows.append([*base, status, *([status] * len(figure_cols))])
            csv_rows.append([*base, status, *([""] * len(figure_cols))])
            continue
        md_cells, csv_cells = [], []
        for key, _, factor, decimals in figure_cols:
            value = metrics.get(prefix + key)
            if prefix + key not in metrics:
                md_cells.append("-")
                csv_cells.append("")
            else:
                md_cells.append(_fmt(value, factor, decimals))
                csv_cells.append("" if value is None else repr(float(value) * factor))
        md_rows.append([*base, "ok", *md_cells])
        csv_rows.append([*base, "ok", *csv_cells])

    lines = ["| " + " | ".join(_md_escape(h) for h in header) + " |",
             "|" + "|".join(["---"] * (1 + len(override_keys) + 1) + ["---:"] * len(figure_cols)) + "|"]
    lines += ["| " + " | ".join(_md_escape(str(c)) for c in row) + " |" for row in md_rows]
    n_failed = sum(st == "failed" for *_, st in records)
    others = sorted({st for *_, st in records} - {"ok", "failed"})
    counts = "".join(f", {sum(st == o for *_, st in records)} {o}" for o in others)
    title = f"# Sweep summary: {sweep.name}\n\n{len(records)} job(s), {n_failed} failed{counts}. " \
            f"Figures from `{prefix}*` in each job's metrics.json; NMEs in percent.\n\n"
    markdown = title + "\n".join(lines) + "\n"

    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(header)
    writer.writerows(csv_rows)
    atomic_write_text(sweep / "summary.md", markdown)
    csv_path = atomic_write_text(sweep / "summary.csv", buf.getvalue())
    sweep_ced(sweep, [(name, overrides) for name, overrides, m, _ in records if m is not None])
    return markdown, csv_path


def _unscored_status(job_dir: Path) -> str:
    # a job without figures, by its job.json (cariface.utils.job_state): still to be resumed,
    # stopped, trained with test=false; "failed" without a record
    try:
        record = read_job_record(job_dir)
    except ValueError:
        return "failed"
    state = record["state"] if record else "failed"
    return {"started": "unfinished", "finished": "untested"}.get(state, state)


def _job_label(name: str, overrides: Mapping[str, str]) -> str:
    # the experiment name is the method (Table 2); otherwise every override, else the job number
    if overrides.get("experiment"):
        return str(overrides["experiment"])
    return ", ".join(f"{k}={v}" for k, v in overrides.items()) or f"job {name}"


def sweep_ced(sweep_dir: Path, jobs: Sequence[tuple[str, Mapping[str, str]]], key: str = "nme_iod",
              threshold: float | None = None) -> Path | None:
    """One CED plot with a curve per job (``summary_ced_<key>.png`` in ``sweep_dir``).

    Reads each job's ``test_per_image.csv`` column ``key``; jobs without one are left out.
    Returns the PNG path, or None when no job has per-image errors.
    """
    curves: dict[str, np.ndarray] = {}
    for name, overrides in jobs:
        path = Path(sweep_dir) / name / "test_per_image.csv"
        if not path.is_file():
            continue
        with path.open(newline="", encoding="utf-8") as fh:
            rows = list(csv.DictReader(fh))
        if rows and key in rows[0]:
            curves[_job_label(name, overrides)] = np.array([float(r[key]) for r in rows])
    if not curves:
        return None
    if threshold is None:  # 0.1, or wider (steps of 0.05) so 90 % of every method's images fit
        q = max(float(np.nanpercentile(c, 90)) for c in curves.values())
        threshold = max(0.1, float(np.ceil(q / 0.05) * 0.05))
    return plot_ced(curves, Path(sweep_dir) / f"summary_ced_{key}.png", threshold, key=key)


_SAFE = re.compile(r"[^A-Za-z0-9_.@-]+")


def safe_filename(text: str) -> str:
    """A file-name-safe version of a metric key: ``test/nme_iod -> test_nme_iod``."""
    return _SAFE.sub("_", text).strip("_") or "unnamed"


def write_eval_report(out_dir: str | os.PathLike, names: Sequence[str], errors: Mapping[str, Any],
                      prefix: str = "test/", baselines: Mapping[str, Mapping[str, Any]] | None = None,
                      auc_threshold: Any = None, failure_threshold: Any = None,
                      ced_key: str = "nme_iod", ced_threshold: float = 0.10) -> dict[str, float]:
    """Write ``metrics.json``, a per-image CSV and a CED plot for one evaluated split.

    Args:
        out_dir: the run folder; files go to ``out_dir/metrics.json`` (merged),
            ``out_dir/<split>_per_image.csv`` and ``out_dir/<split>_ced_<ced_key>.png``,
            with ``<split>`` the prefix without its slash (``test``).
        names: N image names.
        errors: key -> (N,) per-image errors (``landmark_errors`` output, optionally ``vertex_rmse``).
        prefix: key prefix in ``metrics.json``.
        baselines: optional method name -> its own errors dict (e.g. the mean-shape
            baseline's ``landmark_errors``); summarised under ``baseline/<name>/`` keys
            and drawn next to the model in the CED plot.
        auc_threshold, failure_threshold: as in :func:`cariface.eval.metrics.summarize`.
        ced_key, ced_threshold: which error and x range the CED plot shows.
    Returns:
        The summary dict written for the model (``<prefix>...`` keys).
    """
    out = Path(out_dir)
    split = safe_filename(prefix.rstrip("/")) or "eval"
    summary = summarize(errors, prefix=prefix, auc_threshold=auc_threshold, failure_threshold=failure_threshold)
    everything = dict(summary)
    curves = {}
    if ced_key in errors:
        curves["model"] = errors[ced_key]
    for name, errs in (baselines or {}).items():
        everything.update(summarize(errs, prefix=f"baseline/{safe_filename(name)}/{prefix}",
                                    auc_threshold=auc_threshold, failure_threshold=failure_threshold))
        if ced_key in errs:
            curves[name] = errs[ced_key]
    write_metrics_json(out / "metrics.json", everything)
    write_per_image_csv(out / f"{split}_per_image.csv", names, errors)
    if curves:
        plot_ced(curves, out / f"{split}_ced_{ced_key}.png", threshold=ced_threshold, key=ced_key)
    return summary
