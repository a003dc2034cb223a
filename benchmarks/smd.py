"""Semantic vs global mesh deformation on the real NYU frames (issue 3's "must show").

    .venv/bin/python benchmarks/smd.py [--data ../shared/data/nyu_depth_v2] [--samples 200] [--seed 0]
                                       [--limit N] [--options] [--json PATH]

Two predictors: `misplaced` (benchmark-only, it reads the ground truth: GT blurred with
σ = 3 px and multiplied by a smooth seeded ±6 % field — the right local shape, misplaced)
and `predict.linear`. Two mask sources: the NYU label13 ground truth split into connected
components (`depthkit.segmentation.split_components`) and the default segmenter
(`segment.felzenszwalb`). Boundary pixels: within 3 px of a change of the ground-truth
component labels (label 0 counted as a region), whatever masks the run used.

Prints Markdown tables (per-image mean MAE / RMSE, boundary and elsewhere MAE) and, with
`--json`, writes the keys asked for in issue 3 (`smd_mae_reduction`, `gmd_mae_reduction`,
`smd_boundary_mae`, `gmd_boundary_mae`, `linear_worst_frame_change`, `collapsed_vertices`,
`smd_seconds_per_frame`) plus every variant's figures. `--options` adds the option study
(lattice step, alignment, sample-less objects, fallbacks, snapping, background, Delaunay,
vertex rasterizer). Variants: `smd` = the shipped defaults, `smd_field` = every object
started from the whole-frame ratio field, `smd_prev` = the earlier defaults (full-resolution
grid, no alignment, sample-less objects keep the prediction). Progress on stderr. Timings
are wall-clock on a shared CPU (noisy; the 1-minute load average is recorded) with the
process CPU time beside them; "ARAP" is the time spent inside Open3D's solver.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from depthkit.frame import Frame  # noqa: E402
from depthkit.plugin import Param, Plugin  # noqa: E402
from depthkit.registry import get, register  # noqa: E402


def misplaced_prediction(gt: np.ndarray, seed: int, sigma: float = 3.0, amplitude: float = 0.06,
                         cells: tuple[int, int] = (4, 5)) -> np.ndarray:
    """GT blurred (σ px, invalid pixels filled by normalised convolution) × (1 + a smooth field).

    The field is the bicubic interpolation of a (rows, cols) grid of standard normal
    values drawn with `seed` (so it varies over about a quarter of the image), scaled to
    an RMS of `amplitude` over the image ("±6 %" read as one standard deviation: the
    input MAE, 0.140 m on the 34 frames, is then close to NOTES.md's stand-in, 0.158 m;
    read as a hard bound, uniform values clipped to ±6 %, it is 0.085 m).
    """
    import cv2
    from scipy import ndimage

    valid = (gt > 0).astype(np.float64)
    num = ndimage.gaussian_filter(gt.astype(np.float64) * valid, sigma)
    den = ndimage.gaussian_filter(valid, sigma)
    blurred = np.where(den > 1e-6, num / np.maximum(den, 1e-6), 0.0)
    rng = np.random.default_rng(seed)
    coarse = rng.standard_normal(size=cells).astype(np.float32)
    h, w = gt.shape
    field = cv2.resize(coarse, (w, h), interpolation=cv2.INTER_CUBIC).astype(np.float64)
    field *= amplitude / max(float(np.sqrt(np.mean(field**2))), 1e-12)
    return (blurred * (1.0 + field)).astype(np.float32)


@register("predict")
class MisplacedPredictor(Plugin):
    """Benchmark only (reads ground truth): GT blurred and scaled by a smooth seeded ±6% field."""

    name = "misplaced_gt"
    requires = ("gt",)
    provides = ("depth_pred",)
    params = (Param("sigma", float, 3.0, "blur, pixels", minimum=0.0),
              Param("amplitude", float, 0.06, "field amplitude (fraction)", minimum=0.0, maximum=0.5),
              Param("seed", int, 0, "seed (mixed with the frame name)"))

    def run(self, frame: Frame) -> None:
        from depthkit.datasets import sample_seed

        frame.set_depth_pred(misplaced_prediction(frame.gt, sample_seed(self["seed"], frame.name),
                                                  self["sigma"], self["amplitude"]))


# variant name -> (project params, triangulate (plugin, params), deform (plugin, params), rasterize (plugin, params))
# "smd" is the shipped default chain (grid step 2, align auto, sampleless field); "smd_field" the same with the
# whole-frame ratio field as every object's start; "smd_prev" the earlier defaults (full-resolution grid, no
# alignment, sample-less objects keep the prediction, rays' z as depth).
PREV_TRI = ("grid", {"step": 1})
PREV = {"align": "none", "sampleless": "keep", "snap_radius": 0.0}
CORE = {
    "gmd": ({}, ("grid", {}), ("gmd", {}), ("raycast", {})),
    "smd": ({}, ("grid", {}), ("smd", {}), ("raycast", {})),
    "smd_field": ({}, ("grid", {}), ("smd", {"align": "field"}), ("raycast", {})),
    "smd_prev": ({}, PREV_TRI, ("smd", PREV), ("raycast", {"detail": "mesh"})),
}
LINEAR = {"smd": CORE["smd"], "smd_field": CORE["smd_field"]}
SEGMENTER = dict(CORE)
PAPER = {"on_rays": False}
OPTIONS = {
    "gmd_raw_arap": ({}, ("grid", {}), ("gmd", PAPER), ("raycast", {})),
    "smd_paper": ({}, PREV_TRI, ("smd", {**PREV, **PAPER}), ("raycast", {"fallback": "prediction", "detail": "mesh"})),
    "smd_step1": ({}, PREV_TRI, ("smd", {}), ("raycast", {})),
    "smd_step3": ({}, ("grid", {"step": 3}), ("smd", {}), ("raycast", {})),
    "smd_detail_mesh": ({}, ("grid", {}), ("smd", {}), ("raycast", {"detail": "mesh"})),
    "smd_fb_prediction": ({}, ("grid", {}), ("smd", {}), ("raycast", {"fallback": "prediction"})),
    "smd_align_own_field": ({}, ("grid", {}), ("smd", {"align": "own_field"}), ("raycast", {})),
    "smd_align_scale_offset": ({}, ("grid", {}), ("smd", {"align": "scale_offset"}), ("raycast", {})),
    "smd_align_none": ({}, ("grid", {}), ("smd", {"align": "none"}), ("raycast", {})),
    "smd_sampleless_keep": ({}, ("grid", {}), ("smd", {"sampleless": "keep"}), ("raycast", {})),
    "smd_sampleless_gmd": ({}, ("grid", {}), ("smd", {"sampleless": "gmd"}), ("raycast", {})),
    "smd_no_snap": ({}, ("grid", {}), ("smd", {"snap_radius": 0.0}), ("raycast", {})),
    "smd_background_none": ({"background": "none"}, ("grid", {}), ("smd", {}), ("raycast", {})),
    "smd_delaunay": ({}, ("delaunay", {}), ("smd", {}), ("raycast", {})),
    "smd_raster_vertices": ({}, ("grid", {}), ("smd", {}), ("vertices", {})),
    "smd_smoothed": ({}, ("grid", {}), ("smd", {"energy": "smoothed"}), ("raycast", {})),
}


def log(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


CPU: dict[int, float] = {}  # id(frame) -> process CPU seconds of its last run_stage


def run_stage(frame: Frame, stage: str, plugin: str, params: dict) -> float:
    """Run one stage; returns wall seconds (CPU seconds of this process are left in CPU[id(frame)])."""
    t0, c0 = time.perf_counter(), time.process_time()
    get(stage, plugin)(**params)(frame)
    CPU[id(frame)] = time.process_time() - c0
    return time.perf_counter() - t0


def mesh_health(frame: Frame) -> int:
    """Vertices of the deformed meshes that are NaN or collapsed relative to the input meshes."""
    from depthkit.deformation import collapsed

    bad = 0
    for oid, mesh in frame.meshes_deformed.items():
        after = np.asarray(mesh.vertices)
        ref = frame.meshes.get(oid)
        if ref is not None and len(ref.vertices) == len(after):
            bad += int(collapsed(np.asarray(ref.vertices), after).sum())
        else:
            bad += int((~np.isfinite(after).all(axis=1) | (after[:, 2] <= 0)).sum())
    return bad


def sampleless_identical(frame: Frame) -> bool:
    """True when the mesh of every object with no sample in its mask came out bit-identical.

    An object's samples are those on pixels it owns (`project.pinhole`'s `aux["object_map"]`),
    else those on its vertices' pixels.
    """
    from depthkit.geometry import mesh_pixels

    sparse = frame.sparse.ravel()
    owner = frame.aux.get("object_map")
    with_samples = set(np.unique(owner.ravel()[sparse > 0]).tolist()) if owner is not None else None
    for oid, mesh in frame.meshes.items():
        if with_samples is not None:
            if oid in with_samples:
                continue
        else:
            pix = mesh_pixels(frame, oid, mesh)
            if np.any(sparse[pix[pix >= 0]] > 0):
                continue
        out = frame.meshes_deformed[oid]
        if not (np.array_equal(np.asarray(out.vertices), np.asarray(mesh.vertices))
                and np.array_equal(np.asarray(out.triangles), np.asarray(mesh.triangles))):
            return False
    return True


def score(depth: np.ndarray, gt: np.ndarray, boundary: np.ndarray) -> dict:
    from depthkit.metrics import compute_metrics

    m = compute_metrics(depth, gt)
    return {"mae": m["mae"], "rmse": m["rmse"], "rel": m["rel"],
            "boundary_mae": compute_metrics(depth, gt, boundary)["mae"],
            "elsewhere_mae": compute_metrics(depth, gt, ~boundary)["mae"]}


def run_variants(base: Frame, variants: dict, rows: dict, timing: dict, health: dict, boundary: np.ndarray,
                 gmd_cache: dict) -> None:
    """Run each variant on a copy of `base` (labels and prediction set) and append its scores."""
    import copy

    groups: dict[str, list[str]] = {}
    for name, (proj, tri, _, _) in variants.items():
        groups.setdefault(json.dumps([proj, tri], sort_keys=True), []).append(name)
    for key, names in groups.items():
        proj, tri = json.loads(key)
        frame = copy.copy(base)
        frame.aux, frame.log = {}, {}
        t_proj = run_stage(frame, "project", "pinhole", proj)
        c_pre = CPU[id(frame)]
        t_tri = run_stage(frame, "triangulate", tri[0], tri[1])
        c_pre += CPU[id(frame)]
        for name in names:
            dplug, dparams = variants[name][2]
            rplug, rparams = variants[name][3]
            if dplug == "gmd" and json.dumps([dparams, rparams], sort_keys=True) in gmd_cache:
                depth, secs = gmd_cache[json.dumps([dparams, rparams], sort_keys=True)]
                rows.setdefault(name, []).append(score(depth, base.gt, boundary))
                timing.setdefault(name, []).append(secs)
                continue
            f = copy.copy(frame)
            f.aux, f.log = dict(frame.aux), {}
            f.meshes_deformed, f.depth, f.object_ids = {}, None, None
            if dplug == "gmd":
                f.meshes = {}
            t_def = run_stage(f, "deform", dplug, dparams)
            c_run = CPU[id(f)]
            t_ras = run_stage(f, "rasterize", rplug, rparams)
            c_run += CPU[id(f)]
            arap = f.log.get("deform", {}).get("arap_seconds", 0.0)
            secs = {"project": t_proj, "triangulate": t_tri, "deform": t_def, "rasterize": t_ras, "arap": arap,
                    "total": (t_def + t_ras) if dplug == "gmd" else (t_proj + t_tri + t_def + t_ras),
                    "cpu": c_run if dplug == "gmd" else (c_pre + c_run)}
            if dplug == "gmd":
                gmd_cache[json.dumps([dparams, rparams], sort_keys=True)] = (f.depth, secs)
            rows.setdefault(name, []).append(score(f.depth, base.gt, boundary))
            timing.setdefault(name, []).append(secs)
            h = health.setdefault(name, {"collapsed_vertices": 0, "nan_depth_frames": 0, "sampleless_changed": 0,
                                         "components_failed": 0})
            h["collapsed_vertices"] += mesh_health(f)
            h["nan_depth_frames"] += int(not np.all(np.isfinite(f.depth)))
            h["components_failed"] += int(f.log.get("deform", {}).get("components_failed", 0))
            if dplug == "smd":
                h["sampleless_changed"] += int(not sampleless_identical(f))


def mean(rows: list[dict], key: str) -> float:
    return float(np.mean([r[key] for r in rows]))


def table(title: str, rows: dict, timing: dict) -> str:
    lines = [f"### {title}", "", "| variant | MAE | RMSE | MAE ≤3 px of a boundary | MAE elsewhere | s/frame | "
             "CPU s/frame | ARAP s/frame |", "|---|---|---|---|---|---|---|---|"]
    for name, r in rows.items():
        t = timing.get(name)
        tt = f"{np.mean([x['total'] for x in t]):.2f}" if t else "-"
        ta = f"{np.mean([x['arap'] for x in t]):.2f}" if t else "-"
        tc = f"{np.mean([x['cpu'] for x in t]):.2f}" if t else "-"
        lines.append(f"| {name} | {mean(r, 'mae'):.4f} | {mean(r, 'rmse'):.4f} | {mean(r, 'boundary_mae'):.4f} | "
                     f"{mean(r, 'elsewhere_mae'):.4f} | {tt} | {tc} | {ta} |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", default=str(REPO.parent / "shared" / "data" / "nyu_depth_v2"))
    ap.add_argument("--samples", type=int, default=200)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--limit", type=int, default=None)
    ap.add_argument("--options", action="store_true", help="also run the option study")
    ap.add_argument("--segmenter", default="felzenszwalb", help="segment plugin for the 'default segmenter' masks")
    ap.add_argument("--only", default=None, help="comma-separated option variants to run (with --options)")
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)

    import torch

    torch.set_num_threads(1)
    from depthkit.datasets import open_dataset
    from depthkit.segmentation import label_boundaries, split_components

    ds = open_dataset(args.data, protocol="auto", limit=args.limit)
    variants = dict(CORE)
    if args.options:
        chosen = None if args.only is None else set(args.only.split(","))
        variants.update({k: v for k, v in OPTIONS.items() if chosen is None or k in chosen})
    # results[predictor][masks] -> rows per variant
    results: dict = {}
    timing: dict = {}
    health: dict = {}
    t_start = time.perf_counter()
    for i, sample in enumerate(ds):
        frame0 = sample.to_frame(samples=args.samples, seed=args.seed)
        gt_objects, _ = split_components(sample.gt_labels)
        boundary = label_boundaries(gt_objects, width=3)
        seg = Frame(rgb=frame0.rgb, sparse=frame0.sparse, intrinsics=frame0.intrinsics, name=frame0.name)
        run_stage(seg, "segment", args.segmenter, {})
        masks = {"gt_components": gt_objects, args.segmenter: seg.labels}
        for pred in ("misplaced_gt", "linear"):
            base = Frame(rgb=frame0.rgb, sparse=frame0.sparse, intrinsics=frame0.intrinsics, gt=frame0.gt,
                         gt_labels=frame0.gt_labels, name=frame0.name)
            run_stage(base, "predict", pred, {})
            gmd_cache: dict = {}
            for mname, labels in masks.items():
                if pred == "linear" and mname != "gt_components":
                    continue
                vs = variants if (pred == "misplaced_gt" and mname == "gt_components") else (
                    SEGMENTER if pred == "misplaced_gt" else LINEAR)
                base.set_labels(labels)
                rows = results.setdefault(pred, {}).setdefault(mname, {})
                rows.setdefault("input", []).append(score(base.depth_pred, base.gt, boundary))
                run_variants(base, vs, rows, timing.setdefault(f"{pred}/{mname}", {}),
                             health, boundary, gmd_cache)
        done = i + 1
        el = time.perf_counter() - t_start
        log(f"smd benchmark: {done}/{len(ds)} frames, {el:.0f} s elapsed, ~{el / done * (len(ds) - done):.0f} s left")

    out_md = [f"## SMD vs GMD: {len(ds)} NYU frames, {args.samples} samples, seed {args.seed} "
              "(per-image means, metres)", ""]
    for pred, by_mask in results.items():
        for mname, rows in by_mask.items():
            out_md += [table(f"predictor {pred}, masks {mname}", rows, timing.get(f"{pred}/{mname}", {})), ""]
    mis = results["misplaced_gt"]["gt_components"]
    lin = results["linear"]["gt_components"]
    seg_rows = results["misplaced_gt"][args.segmenter]
    inp = np.array([r["mae"] for r in mis["input"]])
    lin_in = np.array([r["mae"] for r in lin["input"]])
    lin_out = np.array([r["mae"] for r in lin["smd"]])
    smd_t = timing["misplaced_gt/gt_components"]["smd"]
    summary = {
        "frames": len(ds), "samples": args.samples, "seed": args.seed,
        "input_mae": float(inp.mean()),
        "smd_mae": mean(mis["smd"], "mae"), "gmd_mae": mean(mis["gmd"], "mae"),
        "smd_mae_reduction": float(1 - mean(mis["smd"], "mae") / inp.mean()),
        "gmd_mae_reduction": float(1 - mean(mis["gmd"], "mae") / inp.mean()),
        "smd_boundary_mae": mean(mis["smd"], "boundary_mae"), "gmd_boundary_mae": mean(mis["gmd"], "boundary_mae"),
        "input_boundary_mae": mean(mis["input"], "boundary_mae"),
        "smd_field_mae_reduction": float(1 - mean(mis["smd_field"], "mae") / inp.mean()),
        "smd_field_boundary_mae": mean(mis["smd_field"], "boundary_mae"),
        "smd_prev_params": {"triangulate": PREV_TRI[1], "deform": PREV},
        "smd_prev_mae_reduction": float(1 - mean(mis["smd_prev"], "mae") / inp.mean()),
        "smd_prev_boundary_mae": mean(mis["smd_prev"], "boundary_mae"),
        "smd_elsewhere_mae": mean(mis["smd"], "elsewhere_mae"), "gmd_elsewhere_mae": mean(mis["gmd"], "elsewhere_mae"),
        f"smd_{args.segmenter}_mae_reduction": float(1 - mean(seg_rows["smd"], "mae") / inp.mean()),
        f"gmd_{args.segmenter}_mae_reduction": float(1 - mean(seg_rows["gmd"], "mae") / inp.mean()),
        f"smd_{args.segmenter}_boundary_mae": mean(seg_rows["smd"], "boundary_mae"),
        f"gmd_{args.segmenter}_boundary_mae": mean(seg_rows["gmd"], "boundary_mae"),
        "linear_worst_frame_change": float(np.max(lin_out / lin_in - 1.0)),
        "linear_field_worst_frame_change": float(np.max(np.array([r["mae"] for r in lin["smd_field"]]) / lin_in
                                                        - 1.0)),
        "linear_mean_change": float(np.mean(lin_out / lin_in - 1.0)),
        "collapsed_vertices": int(sum(h["collapsed_vertices"] for h in health.values())),
        "nan_depth_frames": int(sum(h["nan_depth_frames"] for h in health.values())),
        "sampleless_meshes_changed_frames": int(sum(h["sampleless_changed"] for h in health.values())),
        "smd_seconds_per_frame": float(np.mean([t["total"] for t in smd_t])),
        "smd_cpu_seconds_per_frame": float(np.mean([t["cpu"] for t in smd_t])),
        "smd_deform_seconds_per_frame": float(np.mean([t["deform"] for t in smd_t])),
        "arap_seconds_per_frame": float(np.mean([t["arap"] for t in smd_t])),
        "gmd_seconds_per_frame": float(np.mean([t["total"] for t in timing["misplaced_gt/gt_components"]["gmd"]])),
        "smd_prev_seconds_per_frame": float(np.mean([t["total"] for t in
                                                     timing["misplaced_gt/gt_components"]["smd_prev"]])),
        "load_average_1min": float(__import__("os").getloadavg()[0]),
        "variants": {f"{p}/{m}/{v}": {k: mean(r, k) for k in ("mae", "rmse", "boundary_mae", "elsewhere_mae")}
                     for p, bm in results.items() for m, rows in bm.items() for v, r in rows.items()},
        "health": health,
        "benchmark_seconds": time.perf_counter() - t_start,
    }
    out_md += ["### summary", "", "| key | value |", "|---|---|"]
    out_md += [f"| {k} | {v:.4f} |" if isinstance(v, float) else f"| {k} | {v} |"
               for k, v in summary.items() if not isinstance(v, dict) or k == "smd_prev_params"]
    print("\n".join(out_md))
    if args.json:
        Path(args.json).write_text(json.dumps(summary, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
