"""Run a pipeline over a dataset and measure it against ground truth (Ma et al. protocol).

The headline figures are per-image means (as Ma et al. and the paper report);
the pooled figures over all pixels sit beside them under `pooled`. Frames run through
`depthkit.runner` (any backend); each frame's record (metrics, pooled sums, error
quantiles) is what both a fresh run and `--resume` summarise, so the two give the same
summary. Metrics cover the frames that ran; `failed` lists the others.
"""
from __future__ import annotations

import csv
import io
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from depthkit.errors import DataError
from depthkit.io.atomic import write_atomic, write_text_atomic
from depthkit.metrics import (
    KITTI_METRIC_NAMES,
    METRIC_NAMES,
    PooledMetrics,
    absolute_errors,
    kitti_markdown,
    kitti_metrics,
    mean_kitti,
    mean_metrics,
    metrics_from_sums,
    pixel_sums,
)
from depthkit.pipeline import Pipeline

#: Points of each frame's error quantile function kept for the CDF plot.
QUANTILES = 257


def frame_record(frame: Any, keep_errors: bool = True) -> dict[str, Any]:
    """One finished frame's evaluation record: its metrics row, pixel sums and error quantiles (plain JSON data)."""
    if frame.gt is None or not np.any(frame.gt > 0):
        raise DataError(f"evaluate: frame {frame.name} has no ground truth")
    pred = frame.result_depth()
    if pred is None:
        raise DataError("evaluate: the pipeline produced no depth map (add a predict or rasterize stage)")
    sums = pixel_sums(pred, frame.gt)
    row = {"frame": frame.name, **metrics_from_sums(sums), "samples": int(np.count_nonzero(frame.sparse > 0)),
           "gt_pixels": int(sums["n"])}  # the pixels scored: a frame's mean weighs as much on 1 pixel as on 10^5
    if is_kitti(frame):
        row["kitti"] = kitti_metrics(pred, frame.gt)
    record: dict[str, Any] = {"row": row, "sums": sums}
    if "scale" in frame.aux:  # a sparse model's units (depthkit.scale)
        record["scale"] = frame.aux["scale"]
    if keep_errors:
        e = absolute_errors(pred, frame.gt)
        q = np.quantile(e.astype(np.float64), np.linspace(0.0, 1.0, QUANTILES))
        record["errors"] = {"count": int(e.size), "quantiles": [float(x) for x in q]}
    return record


def is_kitti(frame: Any) -> bool:
    """True for KITTI frames: they are also measured as the KITTI devkit does (`kitti` block, devkit units)."""
    return frame.aux.get("dataset") == "kitti"


def summarise(records: list[dict[str, Any]], failed: list[str], provenance: dict[str, Any],
              first_failure: str = "", not_run: Sequence[str] = ()) -> dict[str, Any]:
    """The summary (summary.json) of the records of the frames that ran, in dataset order.

    With no record nothing is kept (so no failures.csv either): the error names `first_failure`
    ("frame NAME at STAGE: reason"). `not_run`: the frames a stopped run (`--on-error stop`) did not reach,
    which the means leave out as they leave out the failed ones.
    """
    if not records:
        raise DataError(f"evaluate: no frame succeeded ({len(failed)} failed"
                        + (f"; {first_failure})" if first_failure else ")"))
    rows = [r["row"] for r in records]
    pooled = PooledMetrics()
    for r in records:
        pooled.add_sums(r["sums"])
    sampling = provenance.get("sampling", {})
    kitti = [r["kitti"] for r in rows if "kitti" in r]
    extra = {"kitti": {**mean_kitti(kitti), "frames": len(kitti)}} if kitti else {}
    return {
        **provenance,
        "frames": len(rows),
        "samples": sampling.get("samples"),
        "samples_used": samples_used(rows),
        "seed": sampling.get("seed"),
        "failed": list(failed),
        "not_run": list(not_run),
        **mean_metrics(rows),
        "pooled": pooled.result(),
        **extra,
        "timings": "timings.json",
        "per_frame": rows,
    }


def samples_used(rows: Sequence[dict[str, Any]]) -> dict[str, Any] | None:
    """{"min", "max", "mean"} of the sparse samples the frames of `rows` had (a sampler may find fewer than asked:
    keypoints on a plain image), or None without a row that counts them."""
    counts = [int(r["samples"]) for r in rows if isinstance(r.get("samples"), int)]
    if not counts:
        return None
    return {"min": min(counts), "max": max(counts), "mean": float(np.mean(counts))}


def evaluate(
    pipeline: Pipeline,
    dataset: Sequence[Any],
    samples: int | None = 200,
    seed: int = 0,
    out_dir: str | Path | None = None,
    progress: bool = True,
    keep_errors: bool = True,
    **run: Any,
) -> dict[str, Any]:
    """Run `pipeline` on every sample of `dataset`; returns the summary (see module docstring).

    `samples=None` uses each sample's own sparse input (e.g. KITTI velodyne_raw).
    With `out_dir`, writes per_frame.csv, failures.csv, summary.md, cdf.png, summary.json,
    pipeline.yaml and timings.json. `run` takes `run_evaluation`'s options (jobs, backend, ...).
    """
    return run_evaluation(pipeline, dataset, {"samples": samples, "seed": seed}, out_dir=out_dir, progress=progress,
                          keep_errors=keep_errors, **run)[0]


def run_evaluation(pipeline: Pipeline, dataset: Sequence[Any], sampling: dict[str, Any] | None = None,
                   out_dir: str | Path | None = None, progress: bool = True, keep_errors: bool = True,
                   backend: str = "local", jobs: int = 1, ray_address: str | None = None, on_error: str = "skip",
                   resume: bool = False, overwrite: bool = False, protected: Sequence[str | Path] = (),
                   save_images: bool = False, outputs: dict[str, Any] | None = None) -> tuple[dict, Any]:
    """`evaluate` with every runner option; returns `(summary, RunReport)` (the report holds the timings).

    `save_images` writes each frame's depth.png, depth_color.png, error.png and overlay.png
    (with colour-bar legends) into `frames/NAME/` of `out_dir`; `outputs` may set their
    `depth_png_scale` and `color_max`.
    """
    from depthkit.runner.batch import available_fields, run_dataset
    from depthkit.runner.spec import RunSpec

    if len(dataset) == 0:
        raise DataError("evaluate: the dataset holds no frames")
    spec = RunSpec(dataset, pipeline.resolved_data(), sampling or {}, available=available_fields(pipeline, dataset),
                   task="evaluate", keep_errors=keep_errors, save_images=save_images, outputs=dict(outputs or {}))

    def report(folder: Path | None, rep: Any, provenance: dict[str, Any]) -> dict[str, Any]:
        records = [o.record for o in rep.ok]
        first = rep.failed[0] if rep.failed else None
        ran = {o.name for o in rep.outcomes}
        summary = summarise(records, [o.name for o in rep.failed], provenance,
                            f"frame {first.name} at {first.stage}: {first.reason}" if first else "",
                            [n for n in spec.names if n not in ran])
        if folder is not None:
            write_report(summary, records, folder)
        return summary

    return run_dataset(spec, report, out_dir=out_dir, backend=backend, jobs=jobs, ray_address=ray_address,
                       on_error=on_error, resume=resume, overwrite=overwrite, protected=protected, progress=progress,
                       label="evaluate")


def markdown_table(summary: dict[str, Any], seconds_per_frame: float | None = None) -> str:
    """Two-row Markdown table: per-image mean and pooled metrics (s/frame when given, from timings.json)."""
    cols = ["mae", "rmse", "rel", "delta1", "delta2", "delta3", "irmse", "imae"]
    spf = f"{seconds_per_frame:.3f}" if seconds_per_frame is not None else "–"
    head = "| figure | " + " | ".join(cols) + " | s/frame |"
    sep = "|" + "---|" * (len(cols) + 2)
    mean = "| per-image mean | " + " | ".join(f"{summary[c]:.4f}" for c in cols) + f" | {spf} |"
    pool = "| pooled | " + " | ".join(f"{summary['pooled'][c]:.4f}" for c in cols) + " | |"
    table = "\n".join([head, sep, mean, pool])
    if summary.get("kitti"):
        table += "\n\n" + kitti_markdown(summary["kitti"])
    return table


def write_csv(path: Path, fields: list[str], rows: list[dict[str, Any]]) -> Path:
    """`rows` under `fields` as CSV (floats to 6 decimals, lines ending in \\n).

    A row with a carriage return in a value (a frame file named `a\\rb.png`) is written with every field quoted:
    with "\\n" as line end, csv's minimal quoting left the \\r bare and a reader split the row in two there."""
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=fields, extrasaction="ignore", lineterminator="\n")
    quoted = csv.DictWriter(buf, fieldnames=fields, extrasaction="ignore", lineterminator="\n", quoting=csv.QUOTE_ALL)
    writer.writeheader()
    for row in rows:
        values = {k: (f"{v:.6f}" if isinstance(v, float) else v) for k, v in row.items()}
        (quoted if any(isinstance(v, str) and "\r" in v for v in values.values()) else writer).writerow(values)
    return write_text_atomic(path, buf.getvalue())


def run_words(summary: dict[str, Any]) -> tuple[str, str]:
    """("N frame(s)", "S samples") of summary.md and the CDF title: "1 frame" (was "1 frames"), "all samples" for
    a sampler that keeps every point (--sampler dataset or lidar without --samples; was "None samples"), and
    "50 samples asked, 4–12 used" where a frame had fewer than asked (`samples_used`)."""
    n, samples = summary["frames"], summary.get("samples")
    used = summary.get("samples_used") or {}
    asked = "all samples" if samples is None else f"{samples} sample{'' if samples == 1 else 's'}"
    if samples is not None and used and used["min"] < samples:  # was the number asked, as if every frame had it
        lo, hi = used["min"], min(used["max"], samples)
        asked += f" asked, {lo}{'' if lo == hi else f'–{hi}'} used"
    return f"{n} frame{'' if n == 1 else 's'}", asked


def write_report(summary: dict[str, Any], records: list[dict[str, Any]], out: Path) -> list[Path]:
    """per_frame.csv, summary.md, cdf.png (CDF of absolute errors) and summary.json under `out`."""
    from depthkit.io.atomic import write_json

    out.mkdir(parents=True, exist_ok=True)
    rows = [{**r, **{f"kitti_{k}": v for k, v in (r.get("kitti") or {}).items()}} for r in summary["per_frame"]]
    kitti_cols = [f"kitti_{k}" for k in KITTI_METRIC_NAMES] if summary.get("kitti") else []
    paths = [write_csv(out / "per_frame.csv", ["frame", *METRIC_NAMES, "samples", "gt_pixels", *kitti_cols], rows)]
    stages = " → ".join(f"{s['stage']}.{s['plugin']}" for s in summary["pipeline"])
    failed = f", {len(summary['failed'])} failed (see failures.csv)" if summary["failed"] else ""
    if summary.get("not_run"):
        failed += f", {len(summary['not_run'])} not run (the run stopped)"
    sampling = summary.get("sampling") or {}
    how = ", ".join(f"{k} {v}" for k, v in sampling.items() if k not in ("samples", "seed") and v is not None)
    units = "; the KITTI devkit table in its own units (mm, 1/km)" if summary.get("kitti") else ""
    frames, samples = run_words(summary)
    md = (f"# depthkit evaluation\n\n{frames}{failed}, {samples}, seed "
          f"{summary['seed']}"
          f"{' (' + how + ')' if how else ''}\n\n"
          f"Pipeline: {stages}\n\n{markdown_table(summary)}\n\nDepths in metres; irmse/imae in 1/km{units}; "
          f"timings in timings.json.\n")
    paths.append(write_text_atomic(out / "summary.md", md))
    errors = [r["errors"] for r in records if r.get("errors")]
    if errors:
        paths.append(write_cdf_png(out / "cdf.png", errors, summary))
    paths.append(write_json(out / "summary.json", summary))
    return paths


def pooled_cdf(errors: list[dict[str, Any]], points: int = 2000) -> tuple[np.ndarray, np.ndarray]:
    """(x metres, F(x)) of the pooled absolute-error distribution from per-frame quantile functions.

    Each frame's CDF is its quantile function inverted (linear between the stored quantiles);
    the pooled CDF weights them by their pixel counts. x runs to the pooled 99th percentile.
    """
    qs = [np.asarray(e["quantiles"], dtype=np.float64) for e in errors]
    ns = np.asarray([e["count"] for e in errors], dtype=np.float64)
    p = np.linspace(0.0, 1.0, qs[0].size)
    top = max(float(q[-1]) for q in qs)
    fine = np.linspace(0.0, max(top, 1e-3), 8 * points)
    f_fine = sum(n * np.interp(fine, q, p) for n, q in zip(ns, qs, strict=True)) / ns.sum()
    x_max = max(float(fine[min(int(np.searchsorted(f_fine, 0.99)), fine.size - 1)]), 1e-3)
    x = np.linspace(0.0, x_max, points)
    return x, np.interp(x, fine, f_fine)


def write_cdf_png(path: Path, errors: list[dict[str, Any]], summary: dict[str, Any]) -> Path:
    """PNG of the cumulative distribution of absolute errors (m) over all valid pixels."""
    import logging
    import os
    import sys

    if "matplotlib" not in sys.modules:  # MPLBACKEND unknown to matplotlib fails its import: Agg for the import only
        caller = os.environ.get("MPLBACKEND")
        os.environ["MPLBACKEND"] = "Agg"
        # An unwritable HOME (or MPLCONFIGDIR): matplotlib makes a temporary config folder and says so in two
        # warnings, which came out as "depthkit: mkdir -p failed …" lines; one PNG needs no cache.
        mpl_log = logging.getLogger("matplotlib")
        if mpl_log.level == logging.NOTSET:
            mpl_log.setLevel(logging.ERROR)
        try:
            import matplotlib  # noqa: F401
        finally:  # the caller's environment as it was
            if caller is None:
                os.environ.pop("MPLBACKEND", None)
            else:
                os.environ["MPLBACKEND"] = caller
    # A Figure of its own, not pyplot's: matplotlib.use("Agg") switched a notebook's (a caller's) backend
    from matplotlib.figure import Figure

    x, y = pooled_cdf(errors)
    fig = Figure(figsize=(5, 3.6), dpi=110)
    ax = fig.subplots()
    ax.plot(x, y, lw=1.8)
    ax.set_xlim(0, float(x[-1]))
    ax.set_ylim(0, 1)
    ax.set_xlabel("absolute error |pred − gt| (m)")
    ax.set_ylabel("fraction of pixels")
    ax.grid(alpha=0.3)
    frames, samples = run_words(summary)
    ax.set_title(f"{frames}, {samples}: MAE {summary['mae']:.3f} m, RMSE "
                 f"{summary['rmse']:.3f} m", fontsize=8)
    fig.tight_layout()

    def _save(p: Path) -> None:
        fig.savefig(p, format="png", metadata={"Software": None})

    write_atomic(path, _save)
    return path
