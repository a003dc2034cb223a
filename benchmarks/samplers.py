"""What the sparse pattern does to the result: random pixels against the patterns real sensors give (issue 11).

    .venv/bin/python benchmarks/samplers.py [--data ../shared/data] [--limit N] [--json PATH]

Two datasets, each with `predict.linear` and the default weight-free pipeline
(`samples/nyu.yaml`: Felzenszwalb segments + `predict.guided`), run side by side frame by
frame so the timings share the machine's load:

- NYU-Depth-v2 (`nyu_depth_v2`, 34 test frames, Ma et al. 304×228): `random` 200 samples
  (Ma et al.'s protocol) and `keypoints` 200 (FAST corners on valid depth, spread over a
  grid like a SLAM front end: `depthkit.sampling.sample_keypoints`). Metres, per-image means.
- KITTI (`kitti_depth_annotated`, the 2 frames here, `--protocol kitti` 1216×352 crop):
  `random` at 5 % of the image's pixels (the density of KITTI's own velodyne_raw), and a
  simulated HDL-64E `lidar` with 64 and with 32 beams (`depthkit.sampling.sample_lidar`,
  elevation −24.9°…+2°, 0.08° azimuth step). These frames have no velodyne_raw, so every
  input is simulated from the annotated ground truth (and the samples are part of the
  pixels evaluated): not comparable to the KITTI leaderboard. Reported as the devkit does
  (MAE/RMSE mm, iMAE/iRMSE 1/km, SILog, per-image means).

Seeds: `sample_seed(0, frame)` per frame (as `depthkit evaluate`). Prints a Markdown table
on stdout and progress on stderr; `--json PATH` writes every row. `--limit N` uses the
first N frames of each dataset. The CPU column is this process's CPU seconds per frame
for the whole pipeline (less load-dependent than wall time on the shared machine), after
one untimed warm-up pass over the first frame (lazy imports; compiled kernels load there when a frame is
large enough to use them).
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

import depthkit  # noqa: E402,F401  (first: it keeps OpenBLAS single-threaded before numpy loads)

# isort: split
import numpy as np  # noqa: E402

from depthkit.datasets import open_dataset  # noqa: E402
from depthkit.metrics import compute_metrics, kitti_metrics, mean_kitti, mean_metrics  # noqa: E402
from depthkit.pipeline import Pipeline  # noqa: E402
from depthkit.progress import Progress  # noqa: E402

PIPELINES = {
    "linear": [{"stage": "predict", "plugin": "linear"}],
    "default (samples/nyu.yaml)": str(REPO / "samples" / "nyu.yaml"),
}
#: (dataset folder, protocol, metric kind, [(label, to_frame keywords)]); "density" samples = that share of the pixels.
SUITES = {
    "NYU": ("nyu_depth_v2", "auto", "metres", [
        ("random 200", {"sampler": "random", "samples": 200}),
        ("keypoints 200", {"sampler": "keypoints", "samples": 200}),
    ]),
    "KITTI": ("kitti_depth_annotated", "kitti", "devkit", [
        ("random 5%", {"sampler": "random", "density": 0.05}),
        ("lidar 64 beams", {"sampler": "lidar", "beams": 64}),
        ("lidar 32 beams", {"sampler": "lidar", "beams": 32}),
    ]),
}


def build(spec) -> Pipeline:
    return Pipeline.from_file(spec) if isinstance(spec, str) else Pipeline.from_data(spec, source="benchmark")


def frame_for(sample, options: dict) -> depthkit.Frame:
    opts = dict(options)
    density = opts.pop("density", None)
    if density is not None:
        h, w = sample.gt.shape
        opts["samples"] = min(int(round(density * h * w)), int(np.count_nonzero(sample.gt > 0)))
    return sample.to_frame(seed=0, **opts)


def run_frame_cells(sample, cells, pipes, plugins, acc, units: str) -> None:
    """Every (sampler, pipeline) cell on one frame, in turn (so the timings share the load)."""
    for s_label, s_opts, p_label in cells:
        frame = frame_for(sample, s_opts)
        pipe = pipes[p_label]
        if p_label not in plugins:
            plugins[p_label] = pipe.build(frame.available())
        t0, c0 = time.perf_counter(), time.process_time()
        pipe.run(frame, plugins[p_label])
        wall, cpu = time.perf_counter() - t0, time.process_time() - c0
        pred = frame.result_depth()
        cell = acc[(s_label, p_label)]
        cell["rows"].append(compute_metrics(pred, frame.gt))
        if units == "devkit":
            cell["kitti"].append(kitti_metrics(pred, frame.gt))
        cell["cpu"].append(cpu)
        cell["wall"].append(wall)
        cell["samples"].append(int(np.count_nonzero(frame.sparse > 0)))


def run_suite(name: str, data: Path, limit: int | None, progress: bool) -> list[dict]:
    folder, protocol, units, samplers = SUITES[name]
    ds = open_dataset(data / folder, protocol=protocol, limit=limit)
    pipes = {label: build(spec) for label, spec in PIPELINES.items()}
    cells = [(s_label, s_opts, p_label) for s_label, s_opts in samplers for p_label in pipes]
    acc: dict[tuple[str, str], dict] = {(s, p): {"rows": [], "kitti": [], "cpu": [], "wall": [], "samples": []}
                                        for s, _, p in cells}
    plugins: dict[str, list] = {}
    # warm-up (JIT)
    run_frame_cells(ds[0], cells, pipes, plugins, {k: {kk: [] for kk in v} for k, v in acc.items()}, units)
    with Progress(len(ds), f"samplers {name}", enabled=progress) as bar:
        for sample in ds:
            run_frame_cells(sample, cells, pipes, plugins, acc, units)
            bar.step(sample.name)
    out = []
    for s_label, s_opts, p_label in cells:
        cell = acc[(s_label, p_label)]
        row = {"dataset": name, "frames": len(ds), "protocol": protocol, "sampler": s_label, "sampler_options": s_opts,
               "pipeline": p_label, "samples_mean": float(np.mean(cell["samples"])),
               "cpu_s_per_frame": float(np.mean(cell["cpu"])), "wall_s_per_frame": float(np.mean(cell["wall"])),
               **mean_metrics(cell["rows"])}
        if cell["kitti"]:
            row["kitti"] = mean_kitti(cell["kitti"])
        out.append(row)
    return out


def markdown(rows: list[dict]) -> str:
    lines = []
    nyu = [r for r in rows if r["dataset"] == "NYU"]
    if nyu:
        lines += [f"NYU-Depth-v2, {nyu[0]['frames']} frames, 304x228, per-image means (metres)", "",
                  "| sampler | pipeline | samples | MAE | RMSE | REL | δ1 | CPU s/frame |",
                  "|---|---|---|---|---|---|---|---|"]
        lines += [f"| {r['sampler']} | {r['pipeline']} | {r['samples_mean']:.0f} | {r['mae']:.4f} | {r['rmse']:.4f} | "
                  f"{r['rel']:.4f} | {r['delta1']:.4f} | {r['cpu_s_per_frame']:.3f} |" for r in nyu]
    kitti = [r for r in rows if r["dataset"] == "KITTI"]
    if kitti:
        lines += ["",
                  f"KITTI, {kitti[0]['frames']} frames, 1216x352 (--protocol kitti), simulated input, devkit units, "
                  "per-image means", "",
                  "| sampler | pipeline | samples | MAE (mm) | RMSE (mm) | iMAE (1/km) | iRMSE (1/km) | SILog "
                  "| CPU s/frame |",
                  "|---|---|---|---|---|---|---|---|---|"]
        lines += [f"| {r['sampler']} | {r['pipeline']} | {r['samples_mean']:.0f} | {r['kitti']['mae_mm']:.1f} | "
                  f"{r['kitti']['rmse_mm']:.1f} | {r['kitti']['imae_1km']:.3f} | {r['kitti']['irmse_1km']:.3f} | "
                  f"{r['kitti']['silog']:.3f} | {r['cpu_s_per_frame']:.3f} |" for r in kitti]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--data", type=Path,
                    default=Path(os.environ.get("DEPTHKIT_DATA") or REPO.parent / "shared" / "data"))
    ap.add_argument("--limit", type=int, default=None, help="only the first N frames of each dataset")
    ap.add_argument("--only", choices=sorted(SUITES), default=None, help="run one dataset")
    ap.add_argument("--json", type=Path, default=None, help="write every row here")
    ap.add_argument("-q", "--quiet", action="store_true", help="no progress on stderr")
    args = ap.parse_args(argv)
    rows: list[dict] = []
    for name in SUITES:
        if args.only and name != args.only:
            continue
        if not (args.data / SUITES[name][0]).is_dir():
            print(f"samplers: {args.data / SUITES[name][0]} not found; skipping {name}", file=sys.stderr)
            continue
        rows += run_suite(name, args.data, args.limit, not args.quiet)
    print(markdown(rows))
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps({"rows": rows}, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
