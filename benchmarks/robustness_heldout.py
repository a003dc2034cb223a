"""The robust default on frames none of its constants were chosen on (issue 21: "prefer methods that generalise").

    .venv/bin/python benchmarks/robustness_heldout.py [--data ../shared/data] [--per-scene N] [--json PATH]

`benchmarks/robustness.py` measures on the 34 curated NYU test frames, which chose the constants of
`depthkit.robust` and `depthkit.propagation` (`CONSENSUS_HALF`, `LONE_*`, the kernel ladder). This
script runs the same noise models on sets that chose nothing:

- `nyu train`: the 4 NYU-Depth-v2 *training* scenes of `nyu_depth_v2_train` (other rooms, other
  Kinect takes; DenseDepth's filled depth, 8-bit before conversion, so 39 mm steps), `--per-scene`
  frames spread evenly over each scene's video (Ma et al. 304×228 crop, as the test frames);
- `nyu raw`: the 5 `nyu_depth_v2_rawdepth` frames, raw Kinect depth with its holes (scored where valid);
- `tum`: the 3 `tum_rgbd` single frames (another Kinect, 640×480, other rooms).

200 random samples per frame (`sample_seed(0, frame)`), perturbed by `depthkit.noise` with the same
seed; the pipelines and rows are `robustness.py`'s (`default`, `default, robust off`, `linear`).
The ratios against each set's own exact row are what issue 21's targets are stated in.
Prints Markdown on stdout, progress on stderr; `--json PATH` writes every number.
"""
from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import depthkit  # noqa: E402,F401  (first: it keeps OpenBLAS single-threaded before numpy loads)

# isort: split
import numpy as np  # noqa: E402
from robustness import CONDITIONS, PIPELINES, REPO, TARGETS, build, metric_cells, outlier_scores, run_frame, run_report  # noqa: E402

from depthkit.datasets import open_dataset  # noqa: E402
from depthkit.errors import DataError  # noqa: E402
from depthkit.metrics import compute_metrics, mean_metrics  # noqa: E402
from depthkit.progress import Progress  # noqa: E402

#: The pipelines compared (names from `robustness.PIPELINES`).
NAMES = ("default", "default, robust off", "linear")


def spread(samples: list, per_scene: int) -> list:
    """`per_scene` frames evenly spaced over each scene of a training-scene list (scene = name before `_NNNNN`)."""
    scenes: dict[str, list] = {}
    for s in samples:
        scenes.setdefault(s.name.rsplit("_", 1)[0], []).append(s)
    out = []
    for frames in scenes.values():
        idx = np.linspace(0, len(frames) - 1, min(per_scene, len(frames))).round().astype(int)
        out.extend(frames[i] for i in idx)
    return out


def held_out_sets(data: Path, per_scene: int) -> dict[str, list]:
    """The sets that exist under `data`: name → list of dataset samples."""
    sets: dict[str, list] = {}
    if (data / "nyu_depth_v2_train").is_dir():
        sets["nyu train"] = spread(list(open_dataset(data / "nyu_depth_v2_train")), per_scene)
    if (data / "nyu_depth_v2_rawdepth").is_dir():
        sets["nyu raw"] = list(open_dataset(data / "nyu_depth_v2_rawdepth"))
    if (data / "tum_rgbd").is_dir():
        sets["tum"] = list(open_dataset(data / "tum_rgbd"))
    return sets


def run_set(samples: list, built: dict, label: str, progress: bool) -> dict:
    """Every row of `CONDITIONS` on one set: per pipeline the mean metrics; for the default also the
    samples rejected per frame and the planted outliers caught."""
    out: dict = {"frames": len(samples), "rows": {}}
    with Progress(len(CONDITIONS) * len(samples), f"held-out {label}", enabled=progress) as bar:
        for row, kw in CONDITIONS:
            per: dict = {name: [] for name in built}
            rejected, scores = [], []
            for s in samples:
                for name, (pipe, plugins) in built.items():
                    frame = s.to_frame(samples=200, seed=0, **kw)
                    depth, _ = run_frame(pipe, plugins, frame)
                    per[name].append(compute_metrics(depth, frame.gt))
                    if name == "default":
                        rejected.append(int(frame.log.get("samples", {}).get("rejected", 0)))
                        sc = outlier_scores(frame)
                        if sc:
                            scores.append(sc)
                bar.step(f"{row} {s.name}")
            res = {name: mean_metrics(m) for name, m in per.items()}
            res["default"]["samples_rejected"] = float(np.mean(rejected))
            if scores:
                planted = sum(x["planted"] for x in scores)
                res["default"]["recall"] = sum(x["caught"] for x in scores) / planted
            out["rows"][row] = res
    return out


def markdown(res: dict) -> str:
    lines = ["Held-out sets, 200 samples, seed 0; MAE / RMSE (m), per-image means; (×) = against the set's own "
             "exact row", ""]
    for label, st in res.items():
        exact = st["rows"]["exact"]["default"]
        lines += [f"**{label}** ({st['frames']} frames)", "",
                  "| input | " + " | ".join(NAMES) + " | default: rejected / frame | outliers caught |",
                  "|---|" + "---|" * (len(NAMES) + 2)]
        for row, r in st["rows"].items():
            cells = metric_cells(r, NAMES, row, exact)
            d = r["default"]
            caught = f"{100 * d['recall']:.0f} %" if "recall" in d else "–"
            lines.append(f"| {row} | " + " | ".join(cells) + f" | {d['samples_rejected']:.1f} | {caught} |")
        met = []
        for row, (tm, tr) in TARGETS.items():
            m = st["rows"][row]["default"]
            a, b = m["mae"] / exact["mae"], m["rmse"] / exact["rmse"]
            met.append(f"{row}: ×{a:.2f} (≤ {tm}) / ×{b:.2f} (≤ {tr}): "
                       + ("met" if a <= tm and b <= tr else "not met"))
        lines += ["", "Issue 21's ratio targets on this set: " + "; ".join(met) + ".", ""]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--data", type=Path,
                    default=Path(os.environ.get("DEPTHKIT_DATA") or REPO.parent / "shared" / "data"))
    ap.add_argument("--per-scene", type=int, default=10, help="frames per NYU training scene (default 10)")
    ap.add_argument("--json", type=Path, default=None, help="write every number here")
    ap.add_argument("-q", "--quiet", action="store_true", help="no progress on stderr")
    args = ap.parse_args(argv)
    if args.per_scene <= 0:
        print(f"robustness_heldout: error: --per-scene: expected a positive number, got {args.per_scene}",
              file=sys.stderr)
        return 2
    def compute() -> dict:
        sets = held_out_sets(args.data, args.per_scene)
        if not sets:
            raise DataError(f"{args.data}: none of nyu_depth_v2_train, nyu_depth_v2_rawdepth, tum_rgbd is there "
                            "(set --data or DEPTHKIT_DATA)")
        built = {name: build(*PIPELINES[name]) for name in NAMES}
        return {label: run_set(samples, built, label, not args.quiet) for label, samples in sets.items()}

    return 0 if run_report("robustness_heldout", compute, markdown, args.json) is not None else 1


if __name__ == "__main__":
    sys.exit(main())
