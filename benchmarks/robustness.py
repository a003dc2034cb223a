"""Noisy sparse input: what wrong and noisy samples do to each completion, and how well confidence ranks errors
(issue 21).

    .venv/bin/python benchmarks/robustness.py [--data ../shared/data] [--limit N] [--json PATH] [--figure PNG]

NYU-Depth-v2 (`nyu_depth_v2`, the 34 curated test frames, Ma et al. 304×228), 200 random
samples per frame (`sample_seed(0, frame)`), then perturbed by `depthkit.noise` with the same
seed (`--noise` of the command line): relative Gaussian, stereo (σ ∝ d²), outliers (a fraction
of the samples × a factor of {0.5, 0.6, 0.7, 1.4, 1.6, 1.8}), LiDAR–camera parallax, and
200 FAST keypoints with exact depth. Every pipeline sees the same samples:

- `default`: `samples/nyu.yaml` (felzenszwalb + robust guided, the default);
- `default, adapt off`: the same with `predict.adapt=false, predict.edge_fill=0` (the default
  before inverse-depth planes, the half-width kernel and the edge-aware correction);
- `default, robust off`: the same with `predict.robust=false, predict.shrink=false,
  predict.edge_fill=0` (what the default did before issue 21: it passes through every sample);
- `linear`: robust linear interpolation (`predict.linear`, trusted samples only);
- `nyu-ednet`: `samples/nyu-ednet.yaml` (the shipped small EDNet on the guided prior + SMD);
- PNCNN (Eldesokey et al. 2020, NYU-trained): quoted from issue 21 (run there as a peer on
  the same frames with the issue's own draws; no weights can be fetched here, so it is not
  re-run).

Then the real KITTI LiDAR input (`kitti_depth_velodyne`, 2 frames, `--sampler dataset
--protocol kitti`, devkit MAE/RMSE in mm), and the confidence of the default: the
sparsification curve (MAE left after removing the pixels with the largest expected error)
against the oracle, AUSE, and the MAE cut by removing 10 % (`depthkit.metrics.ause`), with
`--figure` a PNG of the mean curves. Also: samples rejected per frame and, where the noise
planted outliers, the share of them rejected (recall) and the share of rejected samples that
were planted (precision).

Prints Markdown on stdout, progress on stderr; `--json PATH` writes every number. `--limit N`
uses the first N frames. Seconds are this process's CPU seconds per frame (compiled kernels,
as `depthkit evaluate` uses), so they share the machine's load.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time
from collections.abc import Callable
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

import depthkit  # noqa: E402,F401  (first: it keeps OpenBLAS single-threaded before numpy loads)

# isort: split
import numpy as np  # noqa: E402

from depthkit.datasets import open_dataset  # noqa: E402
from depthkit.errors import DepthkitError  # noqa: E402
from depthkit.metrics import ause, compute_metrics, kitti_metrics, mean_metrics, sparsification_curve  # noqa: E402
from depthkit.pipeline import Pipeline  # noqa: E402
from depthkit.progress import Progress  # noqa: E402

NYU_YAML = str(REPO / "samples" / "nyu.yaml")
PIPELINES: dict[str, tuple[str | list, list[str]]] = {
    "default": (NYU_YAML, []),
    "default, adapt off": (NYU_YAML, ["predict.adapt=false", "predict.edge_fill=0"]),
    "default, robust off": (NYU_YAML, ["predict.robust=false", "predict.shrink=false", "predict.edge_fill=0"]),
    "linear": ([{"stage": "predict", "plugin": "linear"}], []),
    "nyu-ednet": (str(REPO / "samples" / "nyu-ednet.yaml"), []),
}
#: (row label, Sample.to_frame keywords).
CONDITIONS: list[tuple[str, dict]] = [
    ("exact", {}),
    ("relative σ = 5 %", {"noise": "relative:0.05"}),
    ("relative σ = 10 %", {"noise": "relative:0.1"}),
    ("outliers 5 %", {"noise": "outliers:0.05"}),
    ("outliers 10 %", {"noise": "outliers:0.1"}),
    ("stereo σ = 0.02·d²", {"noise": "stereo:0.02"}),
    ("parallax, sensor 0.1 m above", {"noise": "parallax:0.1"}),
    ("keypoints 200 (exact depth)", {"sampler": "keypoints"}),
]
#: PNCNN on the same frames and noise models, as measured in issue 21 (MAE, RMSE in metres).
PNCNN = {"exact": (0.0939, 0.2175), "relative σ = 5 %": (0.1410, 0.2489), "outliers 5 %": (0.1464, 0.3381),
         "outliers 10 %": (0.1795, 0.3852)}
#: Issue 21's targets, as ratios of the default's exact-sample MAE / RMSE (None = not set).
TARGETS = {"outliers 5 %": (1.15, 1.15), "outliers 10 %": (1.30, 1.30), "relative σ = 5 %": (1.35, 1.15)}


def build(spec: str | list, overrides: list[str]) -> tuple[Pipeline, list]:
    pipe = Pipeline.from_file(spec) if isinstance(spec, str) else Pipeline.from_data(spec)
    pipe.apply_overrides(overrides)
    return pipe, pipe.build()


def run_frame(pipe: Pipeline, plugins: list, frame) -> tuple[np.ndarray, float]:
    t0 = time.process_time()
    pipe.run(frame, plugins)
    return frame.result_depth(), time.process_time() - t0


def outlier_scores(frame) -> dict[str, float] | None:
    planted = frame.aux.get("noise_outliers")
    if planted is None or frame.sample_weight is None or not planted.any():
        return None
    rejected = (frame.sparse > 0) & (frame.sample_weight < 0.5)
    hit = int(np.count_nonzero(rejected & planted))
    return {"planted": int(planted.sum()), "rejected": int(rejected.sum()), "caught": hit}


def nyu_suite(data: Path, limit: int | None, progress: bool) -> dict:
    samples = list(open_dataset(data / "nyu_depth_v2", limit=limit))
    built = {name: build(*spec) for name, spec in PIPELINES.items()}
    out: dict = {"frames": len(samples), "rows": {}}
    curves: dict = {}
    with Progress(len(CONDITIONS) * len(samples), "robustness NYU", enabled=progress) as bar:
        for label, kw in CONDITIONS:
            per: dict = {name: [] for name in built}
            secs: dict = {name: 0.0 for name in built}
            conf: list = []
            scores: list = []
            rejected: list = []
            curve_sum = oracle_sum = None
            for s in samples:
                for name, (pipe, plugins) in built.items():
                    frame = s.to_frame(samples=200, seed=0, **kw)
                    depth, sec = run_frame(pipe, plugins, frame)
                    per[name].append(compute_metrics(depth, frame.gt))
                    secs[name] += sec
                    if name == "default":
                        rejected.append(int(frame.log.get("samples", {}).get("rejected", 0)))
                        sc = outlier_scores(frame)
                        if sc:
                            scores.append(sc)
                        conf.append(ause(depth, frame.gt, frame.confidence))
                        c, o = sparsification_curve(depth, frame.gt, frame.confidence)
                        curve_sum = c if curve_sum is None else curve_sum + c
                        oracle_sum = o if oracle_sum is None else oracle_sum + o
                bar.step(f"{label} {s.name}")
            n = len(samples)
            row = {name: {**mean_metrics(m), "cpu_s": secs[name] / n} for name, m in per.items()}
            row["default"]["confidence"] = {k: float(np.mean([c[k] for c in conf])) for k in conf[0]}
            row["default"]["samples_rejected"] = float(np.mean(rejected))
            if scores:
                planted = sum(x["planted"] for x in scores)
                caught = sum(x["caught"] for x in scores)
                rej = sum(x["rejected"] for x in scores)
                row["default"]["outliers"] = {"planted": planted, "recall": caught / planted,
                                              "precision": caught / rej if rej else 1.0}
            out["rows"][label] = row
            assert curve_sum is not None and oracle_sum is not None
            curves[label] = {"curve": (curve_sum / n).tolist(), "oracle": (oracle_sum / n).tolist()}
    out["curves"] = curves
    return out


def kitti_suite(data: Path, limit: int | None, progress: bool) -> dict | None:
    folder = data / "kitti_depth_velodyne"
    if not folder.is_dir():
        return None
    samples = list(open_dataset(folder, protocol="kitti", limit=limit))
    built = {name: build(*spec) for name, spec in PIPELINES.items() if name != "nyu-ednet"}
    per: dict = {name: [] for name in built}
    secs: dict = {name: 0.0 for name in built}
    rejected = []
    with Progress(len(samples) * len(built), "robustness KITTI", enabled=progress) as bar:
        for s in samples:
            for name, (pipe, plugins) in built.items():
                frame = s.to_frame(sampler="dataset", samples=None)
                depth, sec = run_frame(pipe, plugins, frame)
                per[name].append(kitti_metrics(depth, frame.gt))
                secs[name] += sec
                if name == "default":
                    rejected.append(frame.log.get("samples", {}))
                bar.step(f"{name} {s.name}")
    n = len(samples)
    return {"frames": n, "rows": {name: {"mae_mm": float(np.mean([m["mae_mm"] for m in ms])),
                                         "rmse_mm": float(np.mean([m["rmse_mm"] for m in ms])),
                                         "cpu_s": secs[name] / n} for name, ms in per.items()},
            "samples": rejected}


def metric_cells(row: dict, names: list[str] | tuple[str, ...], label: str, exact: dict) -> list[str]:
    """One table row's "MAE / RMSE" cells, one per pipeline of `names`; the default's with its ratios to `exact`
    (the default's exact-sample metrics) on every row but the exact one."""
    cells = []
    for name in names:
        m = row[name]
        cell = f"{m['mae']:.4f} / {m['rmse']:.4f}"
        if name == "default" and label != "exact":
            cell += f" (×{m['mae'] / exact['mae']:.2f} / ×{m['rmse'] / exact['rmse']:.2f})"
        cells.append(cell)
    return cells


def markdown(res: dict) -> str:
    nyu = res["nyu"]
    names = list(PIPELINES)
    lines = [f"NYU-Depth-v2, {nyu['frames']} curated frames, 200 samples, seed 0; MAE / RMSE (m), per-image means", "",
             "| input | " + " | ".join(names) + " | PNCNN (issue 21) |", "|---" * (len(names) + 2) + "|"]
    exact = nyu["rows"]["exact"]["default"]
    for label, row in nyu["rows"].items():
        cells = metric_cells(row, names, label, exact)
        peer = PNCNN.get(label)
        cells.append(f"{peer[0]:.4f} / {peer[1]:.4f}" if peer else "–")
        lines.append(f"| {label} | " + " | ".join(cells) + " |")
    lines += ["", "CPU seconds per frame: " + ", ".join(
        f"{name} {np.mean([row[name]['cpu_s'] for row in nyu['rows'].values()]):.3f}" for name in names), ""]
    lines += ["Targets (issue 21, against the default's exact-sample figures):", ""]
    for label, (tm, tr) in TARGETS.items():
        m = nyu["rows"][label]["default"]
        ok = m["mae"] <= tm * exact["mae"] and m["rmse"] <= tr * exact["rmse"]
        lines.append(f"- {label}: MAE ×{m['mae'] / exact['mae']:.3f} (≤ {tm}), RMSE ×{m['rmse'] / exact['rmse']:.3f} "
                     f"(≤ {tr}): {'met' if ok else 'not met'}")
    lines += ["", "Confidence of the default (expected absolute error, `depthkit.confidence`) and sample rejection:",
              "", "| input | AUSE (MAE) | MAE cut by removing 10 % | oracle cut | samples rejected / frame | "
              "planted outliers rejected | rejected that were planted |", "|---|---|---|---|---|---|---|"]
    for label, row in nyu["rows"].items():
        d = row["default"]
        c = d["confidence"]
        o = d.get("outliers")
        lines.append(f"| {label} | {c['ause']:.3f} | {c['cut10'] * 100:.1f} % | {c['oracle_cut10'] * 100:.1f} % | "
                     f"{d['samples_rejected']:.1f} | " + (f"{o['recall'] * 100:.0f} % | {o['precision'] * 100:.0f} % |"
                                                          if o else "– | – |"))
    k = res.get("kitti")
    if k:
        lines += ["", f"KITTI, real velodyne_raw input ({k['frames']} frames, `--sampler dataset --protocol kitti`), "
                  "devkit MAE / RMSE (mm); PNCNN's KITTI model (issue 21): 180.9 / 767", "",
                  "| pipeline | MAE | RMSE | CPU s/frame |", "|---|---|---|---|"]
        for name, m in k["rows"].items():
            lines.append(f"| {name} | {m['mae_mm']:.1f} | {m['rmse_mm']:.1f} | {m['cpu_s']:.2f} |")
    return "\n".join(lines)


def figure(res: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4), dpi=100)
    for label, colour in (("exact", "tab:blue"), ("outliers 5 %", "tab:red"), ("relative σ = 5 %", "tab:green")):
        c = res["nyu"]["curves"].get(label)
        if not c:
            continue
        x = np.arange(len(c["curve"])) / len(c["curve"]) * 100
        ax.plot(x, c["curve"], color=colour, label=f"{label}: confidence")
        ax.plot(x, c["oracle"], color=colour, linestyle="--", label=f"{label}: oracle")
    ax.set_xlabel("pixels removed, least trusted first (%)")
    ax.set_ylabel("MAE of the rest / MAE of all")
    ax.set_title("Sparsification, default pipeline, NYU (200 samples)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path)


def run_report(prog: str, compute: Callable[[], dict], to_markdown: Callable[[dict], str],
               json_path: Path | None) -> dict | None:
    """The benchmarks' common ending: compiled kernels on, `compute()`, its Markdown on stdout and its JSON at
    `json_path`. A `DepthkitError` (a missing or bad dataset) prints one line, `prog: error: ...`, and gives None."""
    from depthkit.kernels import use_compiled

    use_compiled(True)
    try:
        res = compute()
    except DepthkitError as err:
        print(f"{prog}: error: {err}", file=sys.stderr)
        return None
    print(to_markdown(res))
    if json_path:
        json_path.write_text(json.dumps(res, indent=1) + "\n")
    return res


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--data", type=Path,
                    default=Path(os.environ.get("DEPTHKIT_DATA") or REPO.parent / "shared" / "data"))
    ap.add_argument("--limit", type=int, default=None, help="first N frames of each dataset")
    ap.add_argument("--json", type=Path, default=None, help="write every number here")
    ap.add_argument("--figure", type=Path, default=None, help="write the sparsification curves here (PNG)")
    ap.add_argument("-q", "--quiet", action="store_true", help="no progress on stderr")
    args = ap.parse_args(argv)
    if not (args.data / "nyu_depth_v2").is_dir():
        print(f"robustness: error: {args.data / 'nyu_depth_v2'}: no such dataset folder (set --data or DEPTHKIT_DATA)",
              file=sys.stderr)
        return 1
    if args.limit is not None and args.limit <= 0:
        print(f"robustness: error: --limit: expected a positive number of frames, got {args.limit}", file=sys.stderr)
        return 2
    res = run_report("robustness", lambda: {"nyu": nyu_suite(args.data, args.limit, not args.quiet),
                                            "kitti": kitti_suite(args.data, args.limit, not args.quiet)},
                     markdown, args.json)
    if res is None:
        return 1
    if args.figure:
        figure(res, args.figure)
    return 0


if __name__ == "__main__":
    sys.exit(main())
