"""From photos to meshes: `depthkit sfm` models as the sparse input (issue 22's benchmark).

    .venv/bin/python benchmarks/sfm.py [--tum DIR --tum-every 3] [--nyu DIR --nyu-scene office_0011
        --nyu-frames 120 --nyu-every 3] [--limit N] [--work DIR] [--json PATH]

Per sequence (TUM fr1/rpy every 3rd frame; one NYU training scene, every 3rd of its first 120 frames):
1. **SfM**: `depthkit.sfm.run_sfm` (pycolmap on the CPU, the sequence's own pinhole camera held
   fixed, the default matcher): seconds per phase, images registered, points, observations per image.
2. **Scale**: `--scale-from gt` (one scale for the whole model: the median of sensor / SfM depth over
   every point of every registered frame); beside it the Sim(3) scale `--scale-from poses` gives
   (TUM: the ground-truth trajectory) and its conditioning.
3. **The points' depth error** against the sensor after that one scale: median, p90 and share
   over 10 % of |d − gt| / gt over all points with sensor depth (and the same after a per-frame
   median scale, the alignment issue 21 used).
4. **Completion** (`samples/nyu.yaml`, per-image MAE / RMSE over valid sensor pixels, metres) from
   (a) the SfM points, (b) the exact sensor depth at the same pixels, (c) the same number of
   random exact samples (seeded) per frame.
5. **Fusion** (`benchmarks/fusion.py`'s method and settings, reused): the completed frames of (a)
   fused with the SfM poses (scaled) against the sensor depth fused with the same poses: F@5 cm
   and F@10 cm.
6. **ATE** of the SfM camera centres after a Sim(3) fit (Umeyama): TUM against groundtruth.txt;
   NYU (no ground-truth poses) against the poses estimated from the dataset depth, as fusion.py.
Timings are on the shared 2-core machine (noisy). Progress on stderr, Markdown on stdout.
"""
from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "benchmarks"))

import depthkit  # noqa: E402,F401  (first: it keeps OpenBLAS single-threaded before numpy loads)
import numpy as np  # noqa: E402
import yaml  # noqa: E402

import fusion as fusion_bench  # noqa: E402  (benchmarks/fusion.py: its fusion, F-score and reference poses)
from depthkit.datasets.base import Dataset  # noqa: E402
from depthkit.datasets.colmap import open_colmap  # noqa: E402
from depthkit.fusion.scene import FusionSettings  # noqa: E402
from depthkit.fusion.sequence import FrameInput, completed_frames  # noqa: E402
from depthkit.metrics import metrics_from_sums, pixel_sums  # noqa: E402
from depthkit.pipeline import Pipeline  # noqa: E402
from depthkit.sampling import sample_sparse  # noqa: E402
from depthkit.scale import ScaleSpec, align_similarity  # noqa: E402
from depthkit.sfm import list_source, run_sfm  # noqa: E402

DATA = REPO.parent / "shared" / "data"
say = fusion_bench.say


class ExactAtPixels:
    """Loader wrapper: the sensor depth at the pixels of the SfM samples (same pixels, exact depth)."""

    def __init__(self, inner):
        self.inner = inner

    def __call__(self, rec):
        s = self.inner(rec)
        s.sparse = np.where((s.sparse > 0) & (s.gt > 0), s.gt, 0.0).astype(np.float32)
        s.sparse_hints = {}
        return s


class RandomExact:
    """Loader wrapper: as many random exact samples as the frame has SfM samples with sensor depth (seed 0)."""

    def __init__(self, inner):
        self.inner = inner

    def __call__(self, rec):
        from depthkit.datasets.base import sample_seed

        s = self.inner(rec)
        n = int(np.count_nonzero((s.sparse > 0) & (s.gt > 0)))
        s.sparse = sample_sparse(s.gt, max(n, 1), seed=sample_seed(0, s.name))
        s.sparse_hints = {}
        return s


def wrapped(ds: Dataset, cls) -> Dataset:
    return Dataset(ds.root, ds.kind, ds._records, cls(ds._load), ds.protocol, ds.meta)


def point_errors(ds: Dataset) -> dict:
    """Relative depth error of the (scaled) SfM points against the sensor: one scale, and per-frame medians."""
    rel, rel_frame, counts = [], [], []
    for s in ds:
        m = (s.sparse > 0) & (s.gt > 0)
        counts.append(int(np.count_nonzero(s.sparse > 0)))
        if not np.any(m):
            continue
        d, g = s.sparse[m].astype(np.float64), s.gt[m].astype(np.float64)
        rel.append(np.abs(d - g) / g)
        rel_frame.append(np.abs(d * np.median(g / d) - g) / g)

    def stats(parts):
        e = np.concatenate(parts)
        return {"median": float(np.median(e)), "p90": float(np.percentile(e, 90)), "over_10pct": float(np.mean(e > 0.1)),
                "points": int(e.size)}

    return {"global_scale": stats(rel), "per_frame_scale": stats(rel_frame),
            "points_per_frame": float(np.mean(counts)), "frames": len(counts)}


def complete(ds: Dataset, stages) -> tuple[list[FrameInput], dict, float]:
    pipe = Pipeline.from_data(stages)
    frames, rows, t0 = [], [], time.perf_counter()
    gts = {s.name: s.gt for s in ds}
    for f in completed_frames(pipe, ds, {"sampler": "dataset", "samples": None, "seed": 0}):
        if not isinstance(f, FrameInput):
            say(f"  completion failed: {f}")
            continue
        frames.append(f)
        rows.append(metrics_from_sums(pixel_sums(f.depth, gts[f.name])))
    seconds = time.perf_counter() - t0
    return frames, {"mae": float(np.mean([r["mae"] for r in rows])), "rmse": float(np.mean([r["rmse"] for r in rows])),
                    "frames": len(rows)}, seconds


def sim3_ate(est_centres: np.ndarray, ref_centres: np.ndarray) -> dict:
    s, r, t = align_similarity(est_centres, ref_centres)
    err = np.linalg.norm(s * est_centres @ r.T + t - ref_centres, axis=1)
    return {"rmse_m": float(np.sqrt(np.mean(err ** 2))), "median_m": float(np.median(err)), "frames": int(len(err)),
            "sim3_scale": float(s)}


def run_sequence(label: str, source, work: Path, ref_traj, settings: FusionSettings, stages) -> dict:
    out: dict = {"dataset": label, "images": len(source.images)}
    model = work / label.replace(" ", "_").replace("/", "-")
    say(f"[{label}] sfm on {len(source.images)} images -> {model}")
    t0 = time.perf_counter()
    rep = run_sfm(source, model, overwrite=True, progress=True)
    out["sfm"] = {**{k: rep.to_dict()[k] for k in ("registered", "points", "observations_per_image", "mean_track_length",
                                                   "mean_reprojection_error", "matcher", "camera", "models")},
                  "seconds": rep.seconds, "wall_s": time.perf_counter() - t0}
    ds = open_colmap(model, scale=ScaleSpec("gt"))
    out["scale_gt"] = ds.meta["scale"]
    if ref_traj is not None:  # TUM: the Sim(3) scale from the ground-truth trajectory, for comparison
        try:
            out["scale_poses"] = open_colmap(model, scale=ScaleSpec("poses", trajectory=str(ref_traj))).meta["scale"]
        except depthkit.errors.DepthkitError as err:
            out["scale_poses"] = {"error": str(err)}
    say(f"[{label}] scale from gt {out['scale_gt']['factor']:.5g}; point errors")
    out["points"] = point_errors(ds)
    results = {}
    frames_sfm = None
    t_c = 0.0
    for name, variant in (("sfm points", ds), ("exact at the same pixels", wrapped(ds, ExactAtPixels)),
                          ("random exact, same count", wrapped(ds, RandomExact))):
        say(f"[{label}] completing {len(ds)} frames from {name}")
        frames, m, secs = complete(variant, stages)
        results[name] = {**m, "seconds_per_frame": secs / max(1, len(frames))}
        if frames_sfm is None:
            frames_sfm, t_c = frames, secs
        say(f"[{label}]   MAE {m['mae']:.4f} RMSE {m['rmse']:.4f}")
    out["completion"] = results
    poses = {s.name: s.pose for s in ds}
    sensor = fusion_bench.sensor_frames(ds)
    t_f = time.perf_counter()
    ref_fusion, _ = fusion_bench.fuse_with(sensor, [poses[f.name] for f in sensor], settings)
    ref_mesh = ref_fusion.scene_mesh()
    t_f = time.perf_counter()
    fu, _ = fusion_bench.fuse_with(frames_sfm, [poses[f.name] for f in frames_sfm], settings)
    mesh = fu.scene_mesh()
    fuse_s = time.perf_counter() - t_f
    out["fusion"] = {"score": fusion_bench.score(mesh, ref_mesh), "reference_triangles": len(ref_mesh.triangles),
                     "triangles": len(mesh.triangles), "frames": len(frames_sfm), "fuse_s": fuse_s}
    say(f"[{label}] fused F@5 {out['fusion']['score']['5cm']['fscore']:.3f}")
    est = np.array([poses[s] for s in ds.names])
    if ref_traj is not None:
        from depthkit.scale import match_poses, read_poses

        idx = match_poses(ds.names, ds.timestamps, ref_traj)
        ok = idx >= 0
        ref = read_poses(ref_traj)[0].poses[idx[ok]]
        out["ate"] = {**sim3_ate(est[ok, :3, 3], ref[:, :3, 3]), "against": "ground truth (groundtruth.txt)"}
    else:
        say(f"[{label}] reference poses: odometry (+ loop closure) on the dataset depth")
        ref, _, _ = fusion_bench.estimate(sensor, True, settings.depth_max)
        ok = np.array([p is not None for p in ref])
        out["ate"] = {**sim3_ate(est[ok, :3, 3], np.array([p for p in ref if p is not None])[:, :3, 3]),
                      "against": "poses estimated from the dataset depth (fusion.py's reference)"}
    say(f"[{label}] ATE after Sim(3) {out['ate']['rmse_m'] * 100:.1f} cm")
    out["sfm_plus_fuse_s"] = out["sfm"]["wall_s"] + t_c + fuse_s
    return out


def markdown(rows: list[dict]) -> str:
    lines = ["| sequence | images | registered | points | obs./image | extract s | match s | map s | scale (gt) | "
             "scale (poses) |", "|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        sp = r.get("scale_poses", {})
        poses = (f"{sp['factor']:.4g} ({sp['conditioning'].split(':')[0]})" if "factor" in sp else "–")
        sec = r["sfm"]["seconds"]
        lines.append(f"| {r['dataset']} | {r['images']} | {r['sfm']['registered']} | {r['sfm']['points']} | "
                     f"{r['sfm']['observations_per_image']:.0f} | {sec.get('extract', 0):.0f} | {sec.get('match', 0):.0f} | "
                     f"{sec.get('map', 0):.0f} | {r['scale_gt']['factor']:.4g} | {poses} |")
    lines += ["", "| sequence | point depth error (one scale): median / p90 / > 10 % | (per-frame scale) | "
              "MAE / RMSE from SfM points | exact, same pixels | random exact, same count | F@5 cm / F@10 cm | "
              "ATE (Sim(3)) | sfm + complete + fuse s |", "|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        g, f = r["points"]["global_scale"], r["points"]["per_frame_scale"]
        c = r["completion"]
        s5, s10 = r["fusion"]["score"]["5cm"]["fscore"], r["fusion"]["score"]["10cm"]["fscore"]

        def mr(k):
            return f"{c[k]['mae']:.3f} / {c[k]['rmse']:.3f}"

        lines.append(f"| {r['dataset']} | {g['median'] * 100:.1f} % / {g['p90'] * 100:.0f} % / {g['over_10pct'] * 100:.0f} % | "
                     f"{f['median'] * 100:.1f} % / {f['p90'] * 100:.0f} % / {f['over_10pct'] * 100:.0f} % | "
                     f"{mr('sfm points')} | {mr('exact at the same pixels')} | {mr('random exact, same count')} | "
                     f"{s5:.3f} / {s10:.3f} | {r['ate']['rmse_m'] * 100:.1f} cm | {r['sfm_plus_fuse_s']:.0f} |")
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--tum", type=Path, default=DATA / "rgbd_dataset_freiburg1_rpy")
    ap.add_argument("--tum-every", type=int, default=3)
    ap.add_argument("--nyu", type=Path, default=DATA / "nyu_depth_v2_train")
    ap.add_argument("--nyu-scene", default="office_0011")
    ap.add_argument("--nyu-frames", type=int, default=120)
    ap.add_argument("--nyu-every", type=int, default=3)
    ap.add_argument("--limit", type=int, default=None, help="at most N images per sequence (after --every)")
    ap.add_argument("--skip", default="", help="comma list: tum,nyu")
    ap.add_argument("--work", type=Path, default=None, help="where the models go (default: a temporary folder)")
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args()
    stages = yaml.safe_load((REPO / "samples" / "nyu.yaml").read_text())["stages"]
    settings = FusionSettings()
    work = args.work or Path(tempfile.mkdtemp(prefix="depthkit-sfm-bench-"))
    rows = []
    t0 = time.perf_counter()
    skip = set(args.skip.split(","))
    if "tum" not in skip:
        src = list_source(args.tum, every=args.tum_every)
        src.images = src.images[: args.limit]
        rows.append(run_sequence("TUM fr1/rpy", src, work, args.tum / "groundtruth.txt", settings, stages))
    if "nyu" not in skip:
        src = list_source(args.nyu, every=args.nyu_every, limit=args.nyu_frames, scene=args.nyu_scene)
        src.images = src.images[: args.limit]
        rows.append(run_sequence(f"NYU {args.nyu_scene}", src, work, None, settings, stages))
    md = markdown(rows)
    print(f"# SfM points as the sparse input ({time.perf_counter() - t0:.0f} s)\n\n{md}")
    if args.json:
        args.json.write_text(json.dumps({"args": {k: str(v) for k, v in vars(args).items()}, "rows": rows}, indent=1) + "\n")


if __name__ == "__main__":
    main()
