"""From photos to meshes: `depthkit sfm` models as the sparse input (issue 22's benchmark).

    .venv/bin/python benchmarks/sfm.py [--tum DIR --tum-every 3 --tum-late 40] [--nyu DIR --nyu-scene office_0011
        --nyu-frames 120 --nyu-every 3] [--limit N] [--skip tum,late,nyu] [--work DIR] [--json PATH]

Per sequence (TUM fr1/rpy every 3rd frame; its last 40 frames, consecutive, the feasibility run's
choice; one NYU training scene, every 3rd of its first 120 frames):
1. **SfM**: `depthkit.sfm.run_sfm` (pycolmap on the CPU, the sequence's own camera held fixed: TUM
   with its published lens distortion; the default matcher): seconds per phase, images registered,
   points, observations per image.
2. **Scale**: `--scale-from gt` (one scale for the whole model: the median of sensor / SfM depth over
   every kept point of every registered frame); beside it the Sim(3) scale `--scale-from poses` gives
   (TUM: the ground-truth trajectory) and its conditioning.
3. **The points' depth error** against the sensor: median, p90 and share over 10 % of
   |d − gt| / gt over all points with sensor depth, with that one scale and with a scale per frame
   (the alignment issue 21 used; the difference is the model's scale drift), for every point of the
   model and for the points the dataset's default filter keeps (`PointFilter`); by track length and
   triangulation angle; and the ROC AUC with which `depthkit.hints.prior_weights` (and each of its
   factors alone) tells points within 10 % from the others.
4. **Completion** (`samples/nyu.yaml`, per-image MAE / RMSE over valid sensor pixels, metres) from
   (a) the SfM points the default filter keeps, one scale (what a user gets), (a') the same with a
   scale per frame (an oracle: it shows what the drift costs), (a'') every SfM point, one scale,
   (b) the exact sensor depth at the pixels of (a), (c) as many random exact samples (seeded) per
   frame. A frame left without samples cannot be completed: the count of completed frames is given.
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

# isort: split
import fusion as fusion_bench  # noqa: E402  (benchmarks/fusion.py: its fusion, F-score and reference poses)
import numpy as np  # noqa: E402
import yaml  # noqa: E402

from depthkit.datasets.base import Dataset  # noqa: E402
from depthkit.datasets.colmap import PointFilter, open_colmap  # noqa: E402
from depthkit.fusion.scene import FusionSettings  # noqa: E402
from depthkit.fusion.sequence import FrameInput, completed_frames  # noqa: E402
from depthkit.hints import FACTORS, prior_weights  # noqa: E402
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


class PerFrameScale:
    """Loader wrapper: the SfM samples rescaled per frame by median(sensor / SfM) at their pixels (an oracle)."""

    def __init__(self, inner):
        self.inner = inner

    def __call__(self, rec):
        s = self.inner(rec)
        m = (s.sparse > 0) & (s.gt > 0)
        if np.any(m):
            s.sparse = (s.sparse * np.median(s.gt[m] / s.sparse[m])).astype(np.float32)
        return s


def wrapped(ds: Dataset, cls) -> Dataset:
    return Dataset(ds.root, ds.kind, ds._records, cls(ds._load), ds.protocol, ds.meta)


def point_table(ds: Dataset) -> dict[str, np.ndarray]:
    """Every SfM sample with sensor depth: frame index, depth, sensor depth and the hints (1-D arrays)."""
    cols: dict[str, list] = {"frame": [], "depth": [], "gt": [], "weight": [], "counts": []}
    for i, s in enumerate(ds):
        m = (s.sparse > 0) & (s.gt > 0)
        cols["counts"].append(int(np.count_nonzero(s.sparse > 0)))
        cols["frame"].append(np.full(int(m.sum()), i))
        cols["depth"].append(s.sparse[m].astype(np.float64))
        cols["gt"].append(s.gt[m].astype(np.float64))
        w = prior_weights(s.sparse_hints, s.sparse.shape)
        cols["weight"].append(w[m] if w is not None else np.ones(int(m.sum())))
        for key, arr in s.sparse_hints.items():
            cols.setdefault(key, []).append(arr[m].astype(np.float64))
    out = {k: np.concatenate(v) if k != "counts" else np.array(v) for k, v in cols.items()}
    return out


def error_stats(e: np.ndarray) -> dict:
    return {"median": float(np.median(e)), "p90": float(np.percentile(e, 90)), "over_10pct": float(np.mean(e > 0.1)),
            "points": int(e.size)}


def point_errors(ds: Dataset) -> dict:
    """Relative depth error of the (scaled) SfM points against the sensor: one scale, and per-frame medians."""
    t = point_table(ds)
    rel = np.abs(t["depth"] - t["gt"]) / t["gt"]
    frame_scale = np.ones_like(rel)
    ratios = []
    for i in np.unique(t["frame"]):
        m = t["frame"] == i
        frame_scale[m] = np.median(t["gt"][m] / t["depth"][m])
        ratios.append(float(frame_scale[m][0]))
    rel_frame = np.abs(t["depth"] * frame_scale - t["gt"]) / t["gt"]
    ratios_arr = np.array(ratios)
    return {"global_scale": error_stats(rel), "per_frame_scale": error_stats(rel_frame),
            "points_per_frame": float(np.mean(t["counts"])), "min_points": int(np.min(t["counts"])),
            "frames": len(t["counts"]), "frame_ratio": {"min": float(ratios_arr.min()), "max": float(ratios_arr.max()),
                                                          "off_25pct": int(np.sum(np.abs(ratios_arr - 1) > 0.25))},
            "hints": hint_figures(t, rel)}


def auc(score: np.ndarray, good: np.ndarray) -> float:
    """ROC AUC of `score` for `good` (ties count half: Mann-Whitney with average ranks)."""
    from scipy.stats import rankdata

    n1, n0 = int(good.sum()), int((~good).sum())
    if not n1 or not n0:
        return float("nan")
    r = rankdata(score)
    return float((r[good].sum() - n1 * (n1 + 1) / 2) / (n1 * n0))


TRACK_BINS = ((2, 3), (3, 5), (5, 10), (10, 10 ** 6))
ANGLE_BINS = ((0.0, 2.0), (2.0, 3.0), (3.0, 5.0), (5.0, 180.0))


def hint_figures(t: dict[str, np.ndarray], rel: np.ndarray) -> dict:
    """Median error by track length and angle bins, and the AUC of the prior weight and of each factor."""
    good = rel < 0.1

    def bins(key, edges):
        rows = []
        for lo, hi in edges:
            m = (t[key] >= lo) & (t[key] < hi)
            rows.append({"from": lo, "to": hi, "points": int(m.sum()),
                         "median": float(np.median(rel[m])) if m.any() else None})
        return rows

    aucs = {"prior_weights": auc(t["weight"], good)}
    for key, fn in FACTORS.items():
        aucs[key] = auc(fn(t[key]), good)
    return {"track_length": bins("track_length", TRACK_BINS),
            "triangulation_angle": bins("triangulation_angle", ANGLE_BINS), "auc": aucs}


def complete(ds: Dataset, stages) -> tuple[list[FrameInput], dict, float]:
    pipe = Pipeline.from_data(stages)
    frames, rows, t0 = [], [], time.perf_counter()
    gts = {s.name: s.gt for s in ds}
    failed = 0
    for f in completed_frames(pipe, ds, {"sampler": "dataset", "samples": None, "seed": 0}):
        if not isinstance(f, FrameInput):
            say(f"  completion failed: {f}")
            failed += 1
            continue
        frames.append(f)
        rows.append(metrics_from_sums(pixel_sums(f.depth, gts[f.name])))
    seconds = time.perf_counter() - t0
    return frames, {"mae": float(np.mean([r["mae"] for r in rows])), "rmse": float(np.mean([r["rmse"] for r in rows])),
                    "frames": len(rows), "failed": failed}, seconds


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
    out["sfm"] = {**{k: rep.to_dict()[k] for k in ("registered", "points", "observations_per_image",
                                                   "mean_track_length", "mean_reprojection_error", "matcher", "camera",
                                                   "models")},
                  "seconds": rep.seconds, "wall_s": time.perf_counter() - t0}
    ds = open_colmap(model, scale=ScaleSpec("gt"))
    every = open_colmap(model, scale=ScaleSpec("gt"), points=PointFilter.none())
    out["scale_gt"] = ds.meta["scale"]
    out["point_filter"] = ds.meta["points"]
    if ref_traj is not None:  # TUM: the Sim(3) scale from the ground-truth trajectory, for comparison
        try:
            out["scale_poses"] = open_colmap(model, scale=ScaleSpec("poses", trajectory=str(ref_traj))).meta["scale"]
        except depthkit.errors.DepthkitError as err:
            out["scale_poses"] = {"error": str(err)}
    say(f"[{label}] scale from gt {out['scale_gt']['factor']:.5g}; point errors")
    out["points"] = point_errors(ds)
    out["points_all"] = point_errors(every)
    results = {}
    frames_sfm = None
    t_c = 0.0
    for name, variant in (("sfm points", ds), ("sfm points, per-frame scale", wrapped(ds, PerFrameScale)),
                          ("every sfm point", every), ("exact at the same pixels", wrapped(ds, ExactAtPixels)),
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


def _err(e: dict) -> str:
    return f"{e['median'] * 100:.1f} % / {e['p90'] * 100:.0f} % / {e['over_10pct'] * 100:.0f} %"


def markdown(rows: list[dict]) -> str:
    lines = ["| sequence | images | registered | points | obs./image | extract s | match s | map s | scale (gt) | "
             "scale (poses) |", "|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        sp = r.get("scale_poses", {})
        poses = (f"{sp['factor']:.4g} ({sp['conditioning'].split(':')[0]})" if "factor" in sp else "–")
        sec = r["sfm"]["seconds"]
        lines.append(f"| {r['dataset']} | {r['images']} | {r['sfm']['registered']} | {r['sfm']['points']} | "
                     f"{r['sfm']['observations_per_image']:.0f} | {sec.get('extract', 0):.0f} | "
                     f"{sec.get('match', 0):.0f} | "
                     f"{sec.get('map', 0):.0f} | {r['scale_gt']['factor']:.4g} | {poses} |")
    lines += ["", "Point depth error, median / p90 / share over 10 %:", "",
              "| sequence | every point, one scale | every point, per-frame scale | kept, one scale | kept, per-frame "
              "scale | per-frame scale ÷ one scale (kept): min – max, frames off > 25 % | kept points / frame (min) |",
              "|---|---|---|---|---|---|---|"]
    for r in rows:
        a, k = r["points_all"], r["points"]
        fr = k["frame_ratio"]
        lines.append(f"| {r['dataset']} | {_err(a['global_scale'])} | {_err(a['per_frame_scale'])} | "
                     f"{_err(k['global_scale'])} | {_err(k['per_frame_scale'])} | {fr['min']:.2f} – {fr['max']:.2f}, "
                     f"{fr['off_25pct']} | {k['points_per_frame']:.0f} ({k['min_points']}) of "
                     f"{a['points_per_frame']:.0f} |")
    lines += ["", "Completion, per-image MAE / RMSE (m) over the completed frames:", "",
              "| sequence | frames completed | kept SfM points, one scale | kept, per-frame scale | every SfM point, "
              "one scale | exact, same pixels as kept | random exact, same count | kept ÷ exact (MAE) |",
              "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        c = r["completion"]

        def mr(key, c=c):
            return f"{c[key]['mae']:.3f} / {c[key]['rmse']:.3f}"

        done = c["sfm points"]
        lines.append(f"| {r['dataset']} | {done['frames']}/{done['frames'] + done['failed']} | {mr('sfm points')} | "
                     f"{mr('sfm points, per-frame scale')} | {mr('every sfm point')} | "
                     f"{mr('exact at the same pixels')} | {mr('random exact, same count')} | "
                     f"{c['sfm points']['mae'] / c['exact at the same pixels']['mae']:.2f}× |")
    lines += ["", "| sequence | F@5 cm / F@10 cm (SfM poses) | ATE (Sim(3)) | sfm + complete + fuse s |",
              "|---|---|---|---|"]
    for r in rows:
        s5, s10 = r["fusion"]["score"]["5cm"]["fscore"], r["fusion"]["score"]["10cm"]["fscore"]
        lines.append(f"| {r['dataset']} | {s5:.3f} / {s10:.3f} | {r['ate']['rmse_m'] * 100:.1f} cm | "
                     f"{r['sfm_plus_fuse_s']:.0f} |")
    lines += ["", "Every point of each model (one scale): median error by hint (points), and the ROC AUC for "
              "\"within 10 %\":", "",
              "| sequence | track 2 / 3–4 / 5–9 / ≥ 10 | angle < 2° / 2–3° / 3–5° / ≥ 5° | AUC prior_weights | "
              "AUC angle / track / error factor |", "|---|---|---|---|---|"]
    for r in rows:
        h = r["points_all"]["hints"]

        def cells(key, h=h):
            return " / ".join(f"{b['median'] * 100:.0f} % ({b['points']})" if b["median"] is not None else "–"
                              for b in h[key])

        au = h["auc"]
        lines.append(f"| {r['dataset']} | {cells('track_length')} | {cells('triangulation_angle')} | "
                     f"{au['prior_weights']:.2f} | {au['triangulation_angle']:.2f} / {au['track_length']:.2f} / "
                     f"{au['reprojection_error']:.2f} |")
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--tum", type=Path, default=DATA / "rgbd_dataset_freiburg1_rpy")
    ap.add_argument("--tum-every", type=int, default=3)
    ap.add_argument("--tum-late", type=int, default=40, help="also the last N frames of the TUM folder, consecutive")
    ap.add_argument("--nyu", type=Path, default=DATA / "nyu_depth_v2_train")
    ap.add_argument("--nyu-scene", default="office_0011")
    ap.add_argument("--nyu-frames", type=int, default=120)
    ap.add_argument("--nyu-every", type=int, default=3)
    ap.add_argument("--limit", type=int, default=None, help="at most N images per sequence (after --every)")
    ap.add_argument("--skip", default="", help="comma list: tum,late,nyu")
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
    if "late" not in skip and args.tum_late > 0:
        src = list_source(args.tum)
        src.images = src.images[-args.tum_late:][: args.limit]
        rows.append(run_sequence(f"TUM fr1/rpy, last {len(src.images)}", src, work, args.tum / "groundtruth.txt",
                                 settings, stages))
    if "nyu" not in skip:
        src = list_source(args.nyu, every=args.nyu_every, limit=args.nyu_frames, scene=args.nyu_scene)
        src.images = src.images[: args.limit]
        rows.append(run_sequence(f"NYU {args.nyu_scene}", src, work, None, settings, stages))
    md = markdown(rows)
    print(f"# SfM points as the sparse input ({time.perf_counter() - t0:.0f} s)\n\n{md}")
    if args.json:
        args.json.write_text(json.dumps({"args": {k: str(v) for k, v in vars(args).items()}, "rows": rows},
                                        indent=1) + "\n")


if __name__ == "__main__":
    main()
