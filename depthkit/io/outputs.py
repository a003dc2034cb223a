"""Write a finished frame to an output folder.

Files (each written atomically):
- `depth.png` (uint16, millimetres), `depth.npy` (float32 metres), `depth_color.png` (turbo; invalid black);
- `depth_pred.png` / `depth_pred_color.png` when a prediction exists beside a final depth;
- `error.png` (absolute error, inferno) when ground truth is given;
- `labels.png` (uint16 object ids) when a segmentation exists;
- `objects/object_<id>[_<label>].ply`: one binary PLY per object (deformed when a deform stage ran),
  `objects_original/…` the meshes before deformation, `scene.ply` all final meshes in one;
- `metrics.json`: metrics against ground truth (when given), per-stage seconds, plugin logs.
"""
from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from depthkit.errors import DataError
from depthkit.frame import Frame
from depthkit.io.atomic import write_text_atomic
from depthkit.io.images import colorize_depth, colorize_error, write_depth_png, write_npy, write_png
from depthkit.io.meshes import merge_meshes, object_filename, write_mesh
from depthkit.metrics import compute_metrics


def _jsonable(value: Any) -> Any:
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    if isinstance(value, (np.floating, np.integer)):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist() if value.size <= 64 else f"<array {value.shape}>"
    if isinstance(value, (str, int, float, bool)) or value is None:
        return value
    return str(value)


def frame_metrics(frame: Frame) -> dict[str, Any]:
    """Metrics of the final depth (and of the prediction, when both exist) against `frame.gt`."""
    out: dict[str, Any] = {}
    if frame.gt is None or not np.any(frame.gt > 0):
        return out
    final = frame.result_depth()
    if final is not None:
        out["final"] = compute_metrics(final, frame.gt)
    if frame.depth is not None and frame.depth_pred is not None:
        out["prediction"] = compute_metrics(frame.depth_pred, frame.gt)
    return out


def simplify_final_meshes(frame: Frame, simplify: dict[str, Any]) -> dict[str, Any]:
    """Clean/decimate the exported meshes with pymeshlab (see `depthkit.io.meshclean`); returns the report.

    `simplify` holds any of `ratio`, `target_faces`, `min_component_faces`. The
    frame's final meshes (`meshes_deformed`, else `meshes`) are replaced.
    """
    from depthkit.io.meshclean import simplify_meshes

    field = "meshes_deformed" if frame.meshes_deformed else "meshes"
    meshes, reports = simplify_meshes(getattr(frame, field), simplify.get("target_faces"), simplify.get("ratio"),
                                      int(simplify.get("min_component_faces") or 0))
    setattr(frame, field, meshes)
    before = sum(r["faces_before"] for r in reports.values())
    after = sum(r["faces_after"] for r in reports.values())
    h = [r["hausdorff_max"] for r in reports.values() if np.isfinite(r["hausdorff_max"])]
    summary = {"faces_before": before, "faces_after": after, "hausdorff_max": max(h) if h else 0.0, "objects": reports}
    frame.log["mesh_simplification"] = summary
    return summary


def write_outputs(frame: Frame, out_dir: str | Path, meshes: bool = True, simplify: dict[str, Any] | None = None) -> list[Path]:
    """Write every output of `frame` under `out_dir`; returns the paths written.

    Everything is first written to a hidden staging folder beside `out_dir` and
    moved into place only when all files succeeded, so a failure leaves no partial
    output.
    """
    import os
    import shutil
    import tempfile

    out = Path(out_dir)
    if meshes and simplify and any(v for v in simplify.values()):
        simplify_final_meshes(frame, simplify)
    out.parent.mkdir(parents=True, exist_ok=True)
    staging = Path(tempfile.mkdtemp(prefix=f".{out.name}.staging-", dir=out.parent))
    created = not out.exists()
    try:
        staged = _write_all(frame, staging, meshes)
        out.mkdir(parents=True, exist_ok=True)
        final_paths = []
        for path in staged:
            target = out / path.relative_to(staging)
            target.parent.mkdir(parents=True, exist_ok=True)
            os.replace(path, target)
            final_paths.append(target)
        return final_paths
    except BaseException:
        if created and out.exists():
            shutil.rmtree(out, ignore_errors=True)
        raise
    finally:
        shutil.rmtree(staging, ignore_errors=True)


def _write_all(frame: Frame, out: Path, meshes: bool) -> list[Path]:
    final = frame.result_depth()
    if final is None:
        raise DataError("output: the pipeline produced no depth map (add a predict or rasterize stage)")
    written: list[Path] = []
    out.mkdir(parents=True, exist_ok=True)
    written.append(write_depth_png(out / "depth.png", final))
    written.append(write_npy(out / "depth.npy", final.astype(np.float32)))
    valid_all = final[final > 0]
    lo, hi = (float(np.percentile(valid_all, 1)), float(np.percentile(valid_all, 99))) if valid_all.size else (None, None)
    written.append(write_png(out / "depth_color.png", colorize_depth(final, lo, hi)))
    if frame.depth is not None and frame.depth_pred is not None:
        written.append(write_depth_png(out / "depth_pred.png", frame.depth_pred))
        written.append(write_png(out / "depth_pred_color.png", colorize_depth(frame.depth_pred, lo, hi)))
    if frame.gt is not None:
        valid = frame.gt > 0
        written.append(write_png(out / "error.png", colorize_error(final - frame.gt, valid)))
    if frame.labels is not None:
        written.append(write_png(out / "labels.png", np.clip(frame.labels, 0, 65535).astype(np.uint16)))
    if meshes:
        final_meshes = frame.meshes_deformed or frame.meshes
        for oid, mesh in sorted(final_meshes.items()):
            name = object_filename(oid, frame.label_names.get(oid))
            written.append(write_mesh(out / "objects" / name, mesh))
        if frame.meshes_deformed and frame.meshes:
            for oid, mesh in sorted(frame.meshes.items()):
                name = object_filename(oid, frame.label_names.get(oid))
                written.append(write_mesh(out / "objects_original" / name, mesh))
        if final_meshes:
            written.append(write_mesh(out / "scene.ply", merge_meshes(final_meshes[k] for k in sorted(final_meshes))))
    report = {
        "frame": frame.name,
        "size": {"width": frame.shape[1], "height": frame.shape[0]},
        "samples": int(np.count_nonzero(frame.sparse > 0)),
        "objects": len(frame.meshes_deformed or frame.meshes),
        "metrics": frame_metrics(frame),
        "seconds": frame.log.get("seconds", {}),
        "log": {k: v for k, v in frame.log.items() if k != "seconds"},
    }
    written.append(write_text_atomic(out / "metrics.json", json.dumps(_jsonable(report), indent=2) + "\n"))
    return written
