"""Fusion of completed frames against the fusion of the sensor's depth (issue 15's benchmark).

    .venv/bin/python benchmarks/fusion.py [--tum DIR] [--nyu DIR --nyu-scene office_0011] [--frames 100]
        [--every 4] [--samples 200] [--rows linear,default,smd,ednet] [--noise SPEC] [--ablation] [--preview PNG]
        [--json PATH]

Protocol:
- **TUM** (`rgbd_dataset_freiburg1_rpy`, the first `--frames` frames, every `--every`-th fused):
  each pipeline completes the frames from `--samples` random samples of the sensor depth (seed 0).
  The reference is the fusion of the *sensor depth* of the same frames with the same poses and the
  same fusion settings (1 cm voxels, depth ≤ 3 m, view angle ≤ 75°, surfaces seen in ≥ 2 frames). Poses: ground truth
  (groundtruth.txt), or `--poses estimate` on the completed frames (frame to frame, and with key
  frames + loop closures + pose graph); an estimated reconstruction is put into the ground-truth
  frame by the whole-pose alignment `depthkit.poses.align_poses` before scoring. ATE: TUM's
  definition (camera centres after a rigid Horn alignment), beside the ATE of a camera that
  never moves (the sequence mostly rotates in place, so ATE alone says little here) and the median
  rotation error between consecutive fused frames.
- **NYU** (one training scene, no ground-truth poses): the reference poses are estimated from the
  dataset's own (filled, 8-bit quantised) depth; the reference is the fusion of that depth with
  those poses; each pipeline's frames are fused with the same poses, and also with poses estimated
  from its own completed depth (ATE then against the reference poses).
- F-score (`depthkit.fusion.compare`): 200,000 points drawn area-uniformly from each mesh, their
  distance to the other *surface* (point-to-triangle), precision / recall / F at 5 and 10 cm.
- Seconds: completion wall seconds per frame through `depthkit.runner.iter_frames` (in-process),
  and fusion (odometry + integration) per frame, on the shared CPU (noisy; side by side in one run).

Rows: `linear` (predict.linear), `default` (samples/nyu.yaml), `smd` (default + project.pinhole →
triangulate.grid → deform.smd → rasterize.raycast), `ednet` (samples/nyu-ednet.yaml).
`--noise SPEC` (`depthkit.noise`, e.g. outliers:0.05): every row again from noisy samples (the same
seeds), with ground-truth / reference poses. Completed frames are fused with their confidence as the
integration weight (`depthkit.fusion.confidence.integration_weights`), as `depthkit fuse` does.
`--ablation`: the default pipeline with ground-truth / reference poses under other fusion
settings (depth limit, view-angle filter, views a surface needs), on both datasets.
Prints Markdown on stdout, progress on stderr; `--json PATH` writes every row.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

import depthkit  # noqa: E402,F401  (first: it keeps OpenBLAS single-threaded before numpy loads)

# isort: split
import numpy as np  # noqa: E402
import yaml  # noqa: E402

from depthkit.datasets import open_dataset  # noqa: E402
from depthkit.fusion.compare import fscore  # noqa: E402
from depthkit.fusion.odometry import OdometrySettings, RGBDOdometry, rotation_angle_deg  # noqa: E402
from depthkit.fusion.scene import FusionSettings, SceneFusion  # noqa: E402
from depthkit.fusion.sequence import FrameInput, completed_frames  # noqa: E402
from depthkit.pipeline import Pipeline  # noqa: E402
from depthkit.poses import align_poses, ate, invert  # noqa: E402

DATA = REPO.parent / "shared" / "data"
SMD_CHAIN = [
    {"stage": "project", "plugin": "pinhole"},
    {"stage": "triangulate", "plugin": "grid"},
    {"stage": "deform", "plugin": "smd", "params": {"iterations": 10}},
    {"stage": "rasterize", "plugin": "raycast"},
]


def pipelines() -> dict[str, list[dict]]:
    default = yaml.safe_load((REPO / "samples" / "nyu.yaml").read_text())["stages"]
    return {
        "linear": [{"stage": "predict", "plugin": "linear"}],
        "default": default,
        "smd": default + SMD_CHAIN,
        "ednet": yaml.safe_load((REPO / "samples" / "nyu-ednet.yaml").read_text())["stages"],
    }


def say(*parts) -> None:
    print(*parts, file=sys.stderr, flush=True)


# -- fusion helpers ---------------------------------------------------------------------------------
def fuse_with(frames: list[FrameInput], poses, settings: FusionSettings):
    fusion = SceneFusion(settings)
    t0 = time.perf_counter()
    for f, p in zip(frames, poses, strict=True):
        if p is not None:
            fusion.add(f.depth, f.rgb, f.intrinsics, p, f.labels, f.label_names, f.name, confidence=f.confidence)
    return fusion, (time.perf_counter() - t0) / max(1, len(frames))


def estimate(frames: list[FrameInput], loop: bool, depth_max: float | None = None):
    odo = RGBDOdometry(frames[0].intrinsics, OdometrySettings(loop_closure=loop))
    t0 = time.perf_counter()
    ok = []
    for f in frames:
        pose, _ = odo.track(f.name, f.rgb, f.depth, f.sparse)
        ok.append(pose is not None)
    poses = odo.optimise()
    seconds = (time.perf_counter() - t0) / len(frames)
    full: list = []
    it = iter(poses)
    for good in ok:
        full.append(next(it) if good else None)
    return full, seconds, odo.summary()


def pose_figures(est: list, ref: np.ndarray) -> dict:
    idx = [i for i, p in enumerate(est) if p is not None]
    e = np.array([est[i] for i in idx])
    r = ref[idx]
    rot = [rotation_angle_deg(invert(invert(r[i]) @ r[i + 1]) @ (invert(e[i]) @ e[i + 1])) for i in range(len(idx) - 1)]
    return {"ate_m": ate(e, r)["rmse"], "rot_step_median_deg": float(np.median(rot)) if rot else 0.0,
            "tracked": len(idx), "frames": len(est)}


def aligned(est: list, ref: np.ndarray) -> list:
    idx = [i for i, p in enumerate(est) if p is not None]
    t = align_poses(np.array([est[i] for i in idx]), ref[idx])
    return [None if p is None else t @ p for p in est]


def score(mesh, ref_mesh) -> dict:
    return {k: {m: round(v[m], 4) for m in ("precision", "recall", "fscore")}
            for k, v in fscore(mesh, ref_mesh).items()}


def sensor_frames(ds, which: str = "gt") -> list[FrameInput]:
    out = []
    for i, s in enumerate(ds):
        out.append(FrameInput(s.name, s.gt, s.rgb, s.intrinsics, None, {}, s.timestamp, i, 0.0))
    return out


def complete(stages, ds, samples: int, noise: str | None = None) -> tuple[list[FrameInput], float]:
    pipe = Pipeline.from_data(stages)
    sampling = {"samples": samples, "seed": 0, **({"noise": noise} if noise else {})}
    frames = [f for f in completed_frames(pipe, ds, sampling) if isinstance(f, FrameInput)]
    if len(frames) != len(ds):
        raise SystemExit(f"completion failed on {len(ds) - len(frames)} frames")
    return frames, float(np.mean([f.seconds for f in frames]))


# -- one dataset ----------------------------------------------------------------------------------------
def run_dataset(label: str, ds, ref_poses, rows: list[str], samples: int, settings: FusionSettings,
                with_estimate: bool, nyu: bool, ablation: bool, preview: Path | None,
                noise: str | None = None) -> list[dict]:
    results: list[dict] = []
    sensor = sensor_frames(ds)
    if ref_poses is None:  # NYU: reference poses from the dataset depth
        say(f"[{label}] reference poses: odometry (+ loop closure) on the dataset depth")
        est, _, summ = estimate(sensor, True, settings.depth_max)
        if any(p is None for p in est):
            say(f"[{label}] warning: {sum(p is None for p in est)} reference frames not tracked")
        ref_poses = np.array([p if p is not None else np.full((4, 4), np.nan) for p in est])
    keep = [bool(np.all(np.isfinite(p))) for p in ref_poses]
    gt_list = [p if k else None for p, k in zip(ref_poses, keep, strict=True)]
    ref_fusion, _ = fuse_with(sensor, gt_list, settings)
    ref_mesh = ref_fusion.scene_mesh()
    say(f"[{label}] reference: {len(ref_mesh.triangles)} triangles")
    still = ate(np.tile(np.eye(4), (sum(keep), 1, 1)), ref_poses[keep])["rmse"]
    if with_estimate and not nyu:  # on NYU the reference poses are this very estimate
        for loop in (False, True):
            est, spf, summ = estimate(sensor, loop, settings.depth_max)
            fig = pose_figures(est, ref_poses)
            fu, _ = fuse_with(sensor, aligned(est, ref_poses), settings)
            results.append({"dataset": label, "pipeline": "sensor depth",
                            "poses": "estimate" + (" + loops" if loop else ""),
                            **{"score": score(fu.scene_mesh(), ref_mesh)}, **fig, "ate_still_m": still,
                            "complete_s": 0.0, "fuse_s": spf, "loop_edges": summ["loop_edges"]})
            say(f"[{label}] sensor depth estimate loop={loop}: ATE {fig['ate_m']:.4f}")
    cached: dict[str, list[FrameInput]] = {}
    for name in rows:
        stages = pipelines()[name]
        say(f"[{label}] completing {len(ds)} frames with {name}")
        frames, c_s = complete(stages, ds, samples)
        cached[name] = frames
        fu, f_s = fuse_with(frames, gt_list, settings)
        mesh = fu.scene_mesh()
        results.append({"dataset": label, "pipeline": name, "poses": "reference" if nyu else "ground truth",
                        "score": score(mesh, ref_mesh), "complete_s": c_s, "fuse_s": f_s,
                        "objects": len(fu.object_meshes(mesh))})
        say(f"[{label}] {name} / reference poses: F@5 {results[-1]['score']['5cm']['fscore']:.3f}")
        if preview is not None and name == "default":
            write_preview(preview, mesh, fu.object_meshes(mesh), np.array([p for p in gt_list if p is not None]))
        if with_estimate:
            for loop in (False, True):
                est, o_s, summ = estimate(frames, loop, settings.depth_max)
                fig = pose_figures(est, ref_poses)
                fu2, f2_s = fuse_with(frames, aligned(est, ref_poses), settings)
                results.append({"dataset": label, "pipeline": name, "poses": "estimate" + (" + loops" if loop else ""),
                                "score": score(fu2.scene_mesh(), ref_mesh), **fig, "ate_still_m": still,
                                "complete_s": c_s, "fuse_s": o_s + f2_s, "loop_edges": summ["loop_edges"]})
                say(f"[{label}] {name} / estimate loop={loop}: ATE {fig['ate_m']:.4f} F@5 "
                    f"{results[-1]['score']['5cm']['fscore']:.3f}")
    if noise:  # the same rows from noisy samples (same seeds), ground-truth / reference poses
        for name in rows:
            say(f"[{label}] completing {len(ds)} frames with {name}, --noise {noise}")
            frames, c_s = complete(pipelines()[name], ds, samples, noise)
            fu, f_s = fuse_with(frames, gt_list, settings)
            mesh = fu.scene_mesh()
            results.append({"dataset": label, "pipeline": f"{name}, noise {noise}",
                            "poses": "reference" if nyu else "ground truth", "score": score(mesh, ref_mesh),
                            "complete_s": c_s, "fuse_s": f_s, "objects": len(fu.object_meshes(mesh))})
            say(f"[{label}] {name} + noise {noise}: F@5 {results[-1]['score']['5cm']['fscore']:.3f}")
    if ablation and "default" in cached:
        from dataclasses import replace

        variants = {"depth ≤ 4 m": dict(depth_max=4.0), "no view-angle filter": dict(max_angle_deg=None),
                    "view angle ≤ 80°": dict(max_angle_deg=80.0), "view angle ≤ 70°": dict(max_angle_deg=70.0),
                    "seen in ≥ 1 frame": dict(min_views=1), "seen in ≥ 3 frames": dict(min_views=3)}
        for vname, change in variants.items():
            s2 = replace(settings, objects=False, **change)
            r2, _ = fuse_with(sensor, gt_list, s2)
            d2, _ = fuse_with(cached["default"], gt_list, s2)
            results.append({"dataset": label, "pipeline": "default", "poses": "reference" if nyu else "ground truth",
                            "variant": vname, "score": score(d2.scene_mesh(), r2.scene_mesh())})
            say(f"[{label}] ablation {vname}: F@5 {results[-1]['score']['5cm']['fscore']:.3f}")
    return results


def write_preview(path: Path, scene, objects, poses) -> None:
    """The fused scene (left) and its per-object meshes in false colours (right), as `depthkit fuse` draws them."""
    from depthkit.fusion.sequence import fused_preview
    from depthkit.io.images import write_png

    path.parent.mkdir(parents=True, exist_ok=True)
    write_png(path, fused_preview(scene, objects, poses))
    say(f"wrote {path}")


# -- report ---------------------------------------------------------------------------------------------
def markdown(results: list[dict]) -> str:
    head = ("| data | pipeline | poses | P@5cm | R@5cm | F@5cm | P@10cm | R@10cm | F@10cm | ATE cm (still camera) | "
            "rot. err./step ° | s/frame complete | s/frame fuse |")
    lines = [head, "|" + "---|" * 13]
    for r in results:
        if "variant" in r:
            continue
        s5, s10 = r["score"]["5cm"], r["score"]["10cm"]
        ate_s = f"{r['ate_m'] * 100:.1f} ({r['ate_still_m'] * 100:.1f})" if "ate_m" in r else "–"
        rot = f"{r['rot_step_median_deg']:.2f}" if "rot_step_median_deg" in r else "–"
        lines.append(f"| {r['dataset']} | {r['pipeline']} | {r['poses']} | {s5['precision']:.3f} | "
                     f"{s5['recall']:.3f} | "
                     f"**{s5['fscore']:.3f}** | {s10['precision']:.3f} | {s10['recall']:.3f} | {s10['fscore']:.3f} | "
                     f"{ate_s} | {rot} | {r['complete_s']:.2f} | {r['fuse_s']:.2f} |")
    abl = [r for r in results if "variant" in r]
    if abl:
        lines += ["", "| data | fusion setting (default pipeline) | F@5cm | F@10cm |", "|---|---|---|---|"]
        for r in abl:
            lines.append(f"| {r['dataset']} | {r['variant']} | {r['score']['5cm']['fscore']:.3f} | "
                         f"{r['score']['10cm']['fscore']:.3f} |")
    return "\n".join(lines)


def memory_run(n_frames: int, voxel: float) -> dict:
    """Fuse an `n_frames` orbit through the synthetic room (320×240, exact poses, objects on) and report memory."""
    import resource

    from depthkit.fusion.sequence import fuse_stream
    from depthkit.samplegen import OBJECTS, default_intrinsics, orbit_poses, render_view

    k = default_intrinsics(320, 240)
    names = {i: n for i, n, _ in OBJECTS}
    poses = orbit_poses(n_frames, span_deg=120.0)

    def frames():
        for i, pose in enumerate(poses):
            v = render_view(pose, k)
            yield FrameInput(f"f{i:04d}", v["depth"], v["rgb"], k, v["labels"], names, None, i)

    t0 = time.perf_counter()
    rss0 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    res = fuse_stream(frames(), list(poses), FusionSettings(voxel=voxel, depth_max=6.0))
    wall = time.perf_counter() - t0
    vol = res.metrics["volume"]
    out = {"frames": n_frames, "voxel_m": voxel, "blocks_used": vol["tsdf"]["blocks_used"],
           "tsdf_mib": vol["tsdf"]["bytes_allocated"] / 2**20, "labels_mib": vol["labels"]["bytes"] / 2**20,
           "peak_rss_mib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, "rss_before_mib": rss0 / 1024,
           "frames_per_s": n_frames / wall, "objects": len(res.objects), "triangles": len(res.scene.triangles)}
    say(f"memory run: {out}")
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--tum", type=Path, default=DATA / "rgbd_dataset_freiburg1_rpy")
    ap.add_argument("--nyu", type=Path, default=DATA / "nyu_depth_v2_train")
    ap.add_argument("--nyu-scene", default="office_0011")
    ap.add_argument("--frames", type=int, default=100, help="first N frames of each sequence")
    ap.add_argument("--every", type=int, default=4)
    ap.add_argument("--samples", type=int, default=200)
    ap.add_argument("--rows", default="linear,default,smd,ednet")
    ap.add_argument("--skip", default="", help="comma list of datasets to skip: tum,nyu")
    ap.add_argument("--no-estimate", action="store_true", help="ground-truth / reference poses only")
    ap.add_argument("--noise", default=None, help="also every row from samples with this depthkit.noise spec")
    ap.add_argument("--ablation", action="store_true")
    ap.add_argument("--preview", type=Path, default=None,
                    help="PNG of the fused TUM scene and objects (default pipeline)")
    ap.add_argument("--json", type=Path, default=None)
    ap.add_argument("--merge", type=Path, nargs="+", default=None, help="print one table from earlier --json files")
    ap.add_argument("--memory", type=int, default=0, metavar="N",
                    help="only: fuse an N-frame synthetic orbit at 1 cm and report blocks, MiB, peak RSS, frames/s")
    args = ap.parse_args()
    if args.memory:
        out = memory_run(args.memory, 0.01)
        print("| frames | voxel | blocks used | TSDF MiB | label maps MiB | peak RSS MiB | frames/s | objects |\n"
              "|---|---|---|---|---|---|---|---|\n"
              f"| {out['frames']} | 1 cm | {out['blocks_used']} | {out['tsdf_mib']:.0f} | {out['labels_mib']:.0f} | "
              f"{out['peak_rss_mib']:.0f} | {out['frames_per_s']:.2f} | {out['objects']} |")
        if args.json:
            args.json.write_text(json.dumps(out, indent=1) + "\n")
        return
    if args.merge:
        rows, seen = [], set()
        for p in args.merge:
            for r in json.loads(p.read_text())["rows"]:
                key = (r["dataset"], r["pipeline"], r["poses"], r.get("variant"))
                if key not in seen:
                    seen.add(key)
                    rows.append(r)
        order = {n: i for i, n in enumerate(["sensor depth", *pipelines()])}
        rows.sort(key=lambda r: (r["dataset"] != "TUM fr1/rpy", "variant" in r, order.get(r["pipeline"], 99)))
        print(markdown(rows))
        if args.json:
            args.json.write_text(json.dumps({"merged_from": [str(p) for p in args.merge], "rows": rows},
                                            indent=1) + "\n")
        return
    rows = [r for r in args.rows.split(",") if r]
    skip = set(args.skip.split(","))
    settings = FusionSettings()
    results: list[dict] = []
    t0 = time.perf_counter()
    if "tum" not in skip:
        ds = open_dataset(args.tum, limit=args.frames)
        ds = ds.subset(range(0, len(ds), args.every))
        results += run_dataset("TUM fr1/rpy", ds, np.array(ds.poses), rows, args.samples, settings,
                               not args.no_estimate, False, args.ablation, args.preview, args.noise)
    if "nyu" not in skip:
        ds = open_dataset(args.nyu).by_scene([args.nyu_scene])[: args.frames]
        ds = ds.subset(range(0, len(ds), args.every))
        results += run_dataset(f"NYU {args.nyu_scene}", ds, None, rows, args.samples, settings,
                               not args.no_estimate, True, args.ablation, None, args.noise)
    md = markdown(results)
    print(f"# Fusion benchmark ({args.frames} frames, every {args.every}th, {args.samples} samples, "
          f"{time.perf_counter() - t0:.0f} s)\n\n{md}")
    if args.json:
        args.json.write_text(json.dumps({"args": {k: str(v) for k, v in vars(args).items()},
                                         "settings": settings.to_dict(), "rows": results}, indent=1) + "\n")


if __name__ == "__main__":
    main()
