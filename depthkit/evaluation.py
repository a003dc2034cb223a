"""Run a pipeline over a dataset and measure it against ground truth (Ma et al. protocol).

The headline figures are per-image means (as Ma et al. and the paper report);
the pooled figures over all pixels sit beside them under `pooled`.
"""
from __future__ import annotations

import csv
import io
import json
import time
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from depthkit.errors import DataError
from depthkit.io.atomic import write_atomic, write_text_atomic
from depthkit.metrics import METRIC_NAMES, PooledMetrics, absolute_errors, compute_metrics, mean_metrics
from depthkit.pipeline import Pipeline
from depthkit.progress import Progress


def evaluate(
    pipeline: Pipeline,
    dataset: Sequence[Any],
    samples: int | None = 200,
    seed: int = 0,
    out_dir: str | Path | None = None,
    progress: bool = True,
    keep_errors: bool = True,
) -> dict[str, Any]:
    """Run `pipeline` on every sample of `dataset`; returns the summary (see module docstring).

    `samples=None` uses each sample's own sparse input (e.g. KITTI velodyne_raw).
    With `out_dir`, writes `per_frame.csv`, `summary.md`, `cdf.png` and `summary.json`.
    """
    if len(dataset) == 0:
        raise DataError("evaluate: the dataset holds no frames")
    plugins = None
    pooled = PooledMetrics()
    rows: list[dict[str, Any]] = []
    errors: list[np.ndarray] = []
    bar = Progress(len(dataset), "evaluate", enabled=progress)
    total_seconds = 0.0
    for item in dataset:
        frame = item.to_frame(samples=samples, seed=seed)
        if frame.gt is None:
            raise DataError(f"evaluate: frame {frame.name} has no ground truth")
        if plugins is None:
            plugins = pipeline.build(frame.available())
        t0 = time.perf_counter()
        pipeline.run(frame, plugins)
        seconds = time.perf_counter() - t0
        total_seconds += seconds
        pred = frame.result_depth()
        if pred is None:
            raise DataError("evaluate: the pipeline produced no depth map (add a predict or rasterize stage)")
        m = compute_metrics(pred, frame.gt)
        pooled.add(pred, frame.gt)
        if keep_errors:
            errors.append(absolute_errors(pred, frame.gt).astype(np.float32))
        row = {"frame": frame.name, **m, "seconds": seconds, "samples": int(np.count_nonzero(frame.sparse > 0))}
        rows.append(row)
        bar.step(frame.name, f"mae {m['mae']:.3f}")
    summary: dict[str, Any] = {
        "pipeline": pipeline.to_data(),
        "frames": len(rows),
        "samples": samples,
        "seed": seed,
        "seconds_per_frame": total_seconds / len(rows),
        **mean_metrics(rows),
        "pooled": pooled.result(),
        "per_frame": rows,
    }
    if out_dir is not None:
        write_report(summary, errors, Path(out_dir))
    return summary


def markdown_table(summary: dict[str, Any]) -> str:
    """Two-row Markdown table: per-image mean and pooled metrics."""
    cols = ["mae", "rmse", "rel", "delta1", "delta2", "delta3", "irmse", "imae"]
    head = "| figure | " + " | ".join(cols) + " | s/frame |"
    sep = "|" + "---|" * (len(cols) + 2)
    mean = "| per-image mean | " + " | ".join(f"{summary[c]:.4f}" for c in cols) + f" | {summary['seconds_per_frame']:.3f} |"
    pool = "| pooled | " + " | ".join(f"{summary['pooled'][c]:.4f}" for c in cols) + " | |"
    return "\n".join([head, sep, mean, pool])


def write_report(summary: dict[str, Any], errors: list[np.ndarray], out: Path) -> list[Path]:
    """per_frame.csv, summary.md, cdf.png (CDF of absolute errors) and summary.json under `out`."""
    out.mkdir(parents=True, exist_ok=True)
    buf = io.StringIO()
    fields = ["frame", *METRIC_NAMES, "seconds", "samples"]
    writer = csv.DictWriter(buf, fieldnames=fields, extrasaction="ignore")
    writer.writeheader()
    for row in summary["per_frame"]:
        writer.writerow({k: (f"{v:.6f}" if isinstance(v, float) else v) for k, v in row.items()})
    paths = [write_text_atomic(out / "per_frame.csv", buf.getvalue())]
    stages = " → ".join(f"{s['stage']}.{s['plugin']}" for s in summary["pipeline"])
    md = (f"# depthkit evaluation\n\n{summary['frames']} frames, {summary['samples']} samples, seed {summary['seed']}\n\n"
          f"Pipeline: {stages}\n\n{markdown_table(summary)}\n\nDepths in metres; irmse/imae in 1/km.\n")
    paths.append(write_text_atomic(out / "summary.md", md))
    if errors:
        paths.append(write_cdf_png(out / "cdf.png", np.concatenate(errors), summary))
    paths.append(write_text_atomic(out / "summary.json", json.dumps(summary, indent=2) + "\n"))
    return paths


def write_cdf_png(path: Path, abs_errors: np.ndarray, summary: dict[str, Any]) -> Path:
    """PNG of the cumulative distribution of absolute errors (m) over all valid pixels."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    e = np.sort(abs_errors.astype(np.float64))
    if e.size > 20000:
        e = e[np.linspace(0, e.size - 1, 20000).astype(int)]
    y = np.linspace(0, 1, e.size)
    fig, ax = plt.subplots(figsize=(5, 3.6), dpi=110)
    ax.plot(e, y, lw=1.8)
    ax.set_xlim(0, max(float(np.percentile(e, 99)), 1e-3))
    ax.set_ylim(0, 1)
    ax.set_xlabel("absolute error |pred − gt| (m)")
    ax.set_ylabel("fraction of pixels")
    ax.grid(alpha=0.3)
    ax.set_title(f"{summary['frames']} frames, {summary['samples']} samples: MAE {summary['mae']:.3f} m, RMSE {summary['rmse']:.3f} m", fontsize=8)
    fig.tight_layout()

    def _save(p: Path) -> None:
        fig.savefig(p, format="png")

    try:
        write_atomic(path, _save)
    finally:
        plt.close(fig)
    return path
