"""Write a finished frame to an output folder.

Files:
- `depth.png` (uint16, metres × `depth_png_scale`: the dataset's convention, KITTI 256, TUM 5000, else
  1000 = mm; a depth that does not fit is an error naming the frame, never clipped), `depth.npy`
  (float32 metres), `depth_color.png` (turbo over a fixed 0..`color_max` m range; invalid black) and its
  legend `depth_colorbar.png`;
- `depth_pred.png` / `depth_pred_color.png` when a prediction exists beside a final depth;
- `error.png` (absolute error, inferno, 0..99th percentile) and `error_colorbar.png` when ground truth is given;
- `confidence.npy` (float32: each pixel's expected absolute error in metres, `depthkit.confidence`),
  `confidence.png` (inferno, over error.png's range when there is one) and `confidence_colorbar.png`;
- `intrinsics.json` (Open3D format, for this image), `rgb.png` (as used), `sparse.csv` (the samples used),
  `pipeline.yaml` (resolved), see `depthkit.io.exports`; `points/…ply` with `point_clouds`;
  `preview.png` (a software render of the meshes from a turned viewpoint) with `preview`;
- `labels.png` (uint16 object ids) and `labels.json` ({"id": name} of the named ones) when a segmentation exists;
- `objects/object_<id>[_<label>].ply`: one binary PLY per object (metres, camera frame, as its header comment
  says; deformed when a deform stage ran),
  `objects_original/…` the meshes before deformation, `scene.ply` all final meshes in one;
- `metrics.json`: metrics against ground truth (when given), `object_list` (per object: id, name, pixels,
  samples, vertices, faces) and plugin logs, no timing;
  `depth_png_scale`, `color_maps` (each map's range and where it came from), `sampling`;
- `timings.json`: every seconds value (per stage, total, plugin details), the only file two
  identical runs write differently;
- `manifest.json` (written by `depthkit.io.outfolder` when the folder is swapped in).
"""
from __future__ import annotations

from collections.abc import Iterable
from pathlib import Path
from typing import Any

import numpy as np

from depthkit.errors import DataError
from depthkit.frame import Frame
from depthkit.io.atomic import write_json
from depthkit.io.images import write_labels, write_npy, write_png
from depthkit.io.meshes import merge_meshes, object_filename, write_mesh
from depthkit.metrics import compute_metrics

#: Most objects a frame writes per-object PLY files for (objects/, objects_original/, points/): each file costs
#: about a millisecond and a few KiB, so a segmentation of 4×4-pixel segments (250,000 objects at 4 megapixels)
#: wrote half a million files for ten minutes; above this a frame is refused before any file is written.
MAX_OBJECT_FILES = 10_000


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


def scored_pixels(frame: Frame) -> int:
    """How many pixels `frame_metrics` scores: those with a finite ground truth > 0 (0 without ground truth)."""
    if frame.gt is None:
        return 0
    gt = np.asarray(frame.gt, dtype=np.float64)
    return int(np.count_nonzero(np.isfinite(gt) & (gt > 0)))


def label_names_json(frame: Frame) -> dict[str, str]:
    """`labels.json`: {"id": name} of the named objects present in `frame.labels` (ids as strings, sorted)."""
    if frame.labels is None:
        return {}
    present = set(np.unique(frame.labels).tolist())
    return {str(k): str(v) for k, v in sorted(frame.label_names.items()) if k in present}


def object_list(frame: Frame, meshes: bool = True) -> list[dict[str, Any]]:
    """One entry per object (label id > 0, or a final mesh): id, name, pixels, samples, vertices, faces.

    `name` is the segmenter's (`frame.label_names`) or null; `pixels` and `samples` count the
    object's pixels and sparse samples in `frame.labels`; `vertices`/`faces` those of its final
    mesh (0 without one, or when meshes are not written).
    """
    final = (frame.meshes_deformed or frame.meshes) if meshes else {}
    ids: set[int] = {int(k) for k in final}
    pixels = samples = np.zeros(1, dtype=np.int64)
    if frame.labels is not None:
        lab = frame.labels.ravel().astype(np.int64)
        pixels = np.bincount(lab)
        samples = np.bincount(lab, (frame.sparse.ravel() > 0).astype(np.int64), len(pixels)).astype(np.int64)
        ids |= {int(i) for i in np.flatnonzero(pixels) if i > 0}
    out = []
    for oid in sorted(ids):
        mesh = final.get(oid)
        out.append({
            "id": oid, "name": frame.label_names.get(oid),
            "pixels": int(pixels[oid]) if oid < len(pixels) else 0,
            "samples": int(samples[oid]) if oid < len(samples) else 0,
            "vertices": 0 if mesh is None else len(mesh.vertices),
            "faces": 0 if mesh is None else len(mesh.triangles),
        })
    return out


#: The frame fields that hold meshes (`--simplify`, `--target-faces` and `--min-piece-faces` shape them).
MESH_FIELDS = frozenset({"meshes", "meshes_deformed"})


def makes_meshes(provides: Iterable[Iterable[str]]) -> bool:
    """Whether a pipeline whose stages provide these fields (one iterable per stage) makes meshes to export."""
    return any(MESH_FIELDS & set(fields) for fields in provides)


def check_meshes_made(stages: list[tuple[str, tuple[str, ...]]], what: str) -> None:
    """A UsageError naming `what` (an option that shapes the exported meshes) when no stage makes meshes
    (`stages`: each stage's qualified name and the fields it provides): it would be ignored."""
    if makes_meshes(provides for _, provides in stages):
        return
    from depthkit.errors import UsageError

    raise UsageError(f"{what}: shapes the exported meshes, and no stage of the pipeline makes any (stages: "
                     f"{', '.join(name for name, _ in stages)}); drop {what}, or add triangulate and deform stages")


def simplify_final_meshes(frame: Frame, simplify: dict[str, Any]) -> dict[str, Any]:
    """Clean/decimate the exported meshes with pymeshlab (see `depthkit.io.meshclean`); returns the report.

    `simplify` holds any of `ratio`, `target_faces`, `min_component_faces`. The
    frame's final meshes (`meshes_deformed`, else `meshes`) are replaced.
    """
    from depthkit.io.meshclean import simplify_meshes

    field = "meshes_deformed" if frame.meshes_deformed else "meshes"
    min_faces = int(simplify.get("min_component_faces") or 0)
    meshes, reports = simplify_meshes(getattr(frame, field), simplify.get("target_faces"), simplify.get("ratio"),
                                      min_faces)
    emptied = sorted(oid for oid, mesh in meshes.items() if len(mesh.triangles) == 0 and reports[oid]["faces_before"])
    if emptied and len(emptied) == len(meshes):
        from depthkit.errors import UsageError

        largest = max(r["faces_before"] for r in reports.values())
        raise UsageError(f"--min-piece-faces {min_faces}: removes every piece of every mesh (the largest mesh has "
                         f"{largest} faces); lower it, or pass --no-meshes")
    if emptied:  # an object all of whose pieces are small has no mesh left: no PLY for it, said once
        import logging

        logging.getLogger("depthkit").warning(
            f"--min-piece-faces {min_faces}: removed every piece of {len(emptied)} object(s) "
            f"({', '.join(map(str, emptied[:10]))}{', …' if len(emptied) > 10 else ''}); they get no PLY")
        meshes = {oid: mesh for oid, mesh in meshes.items() if oid not in emptied}
    target = simplify.get("target_faces")
    above = [r["faces_after"] for oid, r in reports.items() if oid in meshes and target is not None
             and r["faces_after"] > target]
    if above:  # quadric collapse keeps each mesh's boundary: --target-faces 1 stopped at about 200 without a word
        import logging

        logging.getLogger("depthkit").warning(
            f"--target-faces {target}: {len(above)} of {len(meshes)} mesh(es) kept more faces (up to {max(above)}): "
            f"the decimation keeps each object's outline")
    setattr(frame, field, meshes)
    before = sum(r["faces_before"] for r in reports.values())
    after = sum(r["faces_after"] for r in reports.values())
    h = [r["hausdorff_max"] for r in reports.values() if np.isfinite(r["hausdorff_max"])]
    summary = {"faces_before": before, "faces_after": after, "hausdorff_max": max(h) if h else 0.0, "objects": reports}
    frame.log["mesh_simplification"] = summary
    return summary


def split_timings(log: dict[str, Any]) -> tuple[dict[str, Any], dict[str, Any]]:
    """Split a frame log into (log without timing, timing values).

    A key is timing when it is `seconds`, starts with `seconds_` or ends with
    `_seconds` (at any depth); nested ones come back under dotted names, e.g.
    `deform.arap_seconds`.
    """
    timings: dict[str, Any] = {}

    def is_timing(key: str) -> bool:
        return key == "seconds" or key.startswith("seconds_") or key.endswith("_seconds")

    def walk(d: dict[str, Any], prefix: str) -> dict[str, Any]:
        kept: dict[str, Any] = {}
        for k, v in d.items():
            key = str(k)
            if is_timing(key):
                timings[prefix + key] = v
            elif isinstance(v, dict):
                kept[k] = walk(v, f"{prefix}{key}.")
            else:
                kept[k] = v
        return kept

    return walk(log, ""), timings


def timings_report(frame: Frame) -> dict[str, Any]:
    """`timings.json` of one frame: per-stage seconds, the total, and every other timing value of the log."""
    _, found = split_timings(frame.log)
    stages = found.pop("seconds", {})
    total = found.pop("seconds_total", None)
    return {"frame": frame.name, "stages": stages, "total_seconds": total, "other": dict(sorted(found.items()))}


def write_outputs(frame: Frame, out_dir: str | Path, meshes: bool = True, simplify: dict[str, Any] | None = None,
                  overwrite: bool = False, kind: str = "frame",
                  inputs: list[Any] | tuple[Any, ...] | dict[str, Any] = (),
                  config: dict[str, Any] | None = None, **files: Any) -> list[Path]:
    """Write every output of `frame` to the folder `out_dir` as a whole; returns the paths written.

    The files are staged beside `out_dir` and swapped in together with a
    `manifest.json` (see `depthkit.io.outfolder`): a failure leaves `out_dir` as it
    was. A non-empty `out_dir` that depthkit did not write is refused unless
    `overwrite`, and so is one that is or holds the folder of an input file (`inputs`).
    `files`: `write_frame_files`'s depth_png_scale, color_max,
    point_clouds and preview.
    """
    from depthkit.io.outfolder import StagedFolder, check_output_folder

    given = inputs.keys() if isinstance(inputs, dict) else inputs
    input_paths = [str(v) for v in given if isinstance(v, (str, Path))]
    out = check_output_folder(out_dir, inputs=input_paths, overwrite=overwrite, option="output folder")
    with StagedFolder(out, kind=kind, inputs=inputs, config=config) as staged:
        written = write_frame_files(frame, staged.path, meshes=meshes, simplify=simplify, **files)
    return [staged.target / p.relative_to(staged.path) for p in written]


def write_frame_files(frame: Frame, folder: str | Path, meshes: bool = True, simplify: dict[str, Any] | None = None,
                      depth_png_scale: float | None = None, color_max: float | None = None, point_clouds: bool = False,
                      preview: bool = False) -> list[Path]:
    """Write every output of `frame` into `folder` (an existing staging folder); returns the paths.

    Timing goes to `timings.json` only; the other files are byte-identical between
    two runs of the same command. `depth_png_scale` overrides the dataset's PNG
    convention, `color_max` (metres) the depth colour range; `point_clouds` adds
    per-object PLY point clouds, `preview` a `preview.png` of the meshes.
    """
    if meshes and simplify and any(v for v in simplify.values()):
        simplify_final_meshes(frame, simplify)
    check_object_files(frame, meshes, point_clouds)
    folder = Path(folder)
    written = _write_all(frame, folder, meshes, depth_png_scale, color_max, point_clouds, preview)
    written.append(write_json(folder / "timings.json", _jsonable(timings_report(frame))))
    return written


def check_object_files(frame: Frame, meshes: bool, point_clouds: bool) -> None:
    """DataError when `frame` would write per-object PLY files for more than `MAX_OBJECT_FILES` objects."""
    from depthkit.io.exports import object_map

    what, count, fix = "", 0, ""
    if meshes and len(frame.meshes_deformed or frame.meshes) > MAX_OBJECT_FILES:
        what, count, fix = "meshes", len(frame.meshes_deformed or frame.meshes), "pass --no-meshes"
    elif point_clouds:
        what, count, fix = "point clouds", int(np.unique(object_map(frame)).size), "leave out --point-clouds"
    if count > MAX_OBJECT_FILES:
        raise DataError(f"{frame.name}: {count:,} objects have {what}, above the {MAX_OBJECT_FILES:,} a frame writes "
                        f"one PLY file each for; merge the small segments (e.g. a larger segment min_size), or {fix}")


def check_object_count(frame: Frame, meshes: bool, simplify: dict[str, Any] | None = None) -> None:
    """`check_object_files`' refusal of too many meshes as soon as a stage has made them (`Pipeline.run`'s
    `after_stage`): triangulation gives each object its mesh, so more than `MAX_OBJECT_FILES` of them is refused
    there, before deform, rasterize and confidence worked on every one (about half a 22,500-segment frame's time).
    The count is exact by then; only --min-piece-faces (`min_component_faces`) can still drop objects, so with it
    the check waits for the export."""
    if meshes and not (simplify or {}).get("min_component_faces") and (frame.meshes_deformed or frame.meshes):
        check_object_files(frame, True, False)


def _write_all(frame: Frame, out: Path, meshes: bool, png_scale: float | None = None, color_max: float | None = None,
               point_clouds: bool = False, preview: bool = False) -> list[Path]:
    from depthkit.io import exports

    final = frame.result_depth()
    if final is None:
        raise DataError("output: the pipeline produced no depth map (add a predict or rasterize stage)")
    images, color_maps, scale = exports.map_images(frame, final, png_scale, color_max)
    written: list[Path] = []
    out.mkdir(parents=True, exist_ok=True)
    written.append(write_png(out / "depth.png", images.pop("depth.png")))
    written.append(write_npy(out / "depth.npy", final.astype(np.float32)))
    if frame.confidence is not None:
        written.append(write_npy(out / "confidence.npy", frame.confidence.astype(np.float32)))
    for name, image in images.items():
        written.append(write_png(out / name, image))
    if frame.labels is not None:
        written.append(write_labels(out, "labels", frame.labels))
        written.append(write_json(out / "labels.json", label_names_json(frame), indent=1))
    written.append(exports.write_intrinsics_json(out, frame))
    written.append(exports.write_rgb(out, frame))
    written.append(exports.write_sparse_csv(out, frame))
    written.extend(exports.write_reference_inputs(out, frame))
    pipeline_yaml = exports.write_pipeline_yaml(out, frame, scale)
    if pipeline_yaml is not None:
        written.append(pipeline_yaml)
    if point_clouds:
        written.extend(exports.write_point_clouds(out, frame, final))
    final_meshes = frame.meshes_deformed or frame.meshes
    if meshes:
        units = exports.ply_comment(frame)
        for oid, mesh in sorted(final_meshes.items()):
            name = object_filename(oid, frame.label_names.get(oid))
            written.append(write_mesh(out / "objects" / name, mesh, units))
        if frame.meshes_deformed and frame.meshes:
            for oid, mesh in sorted(frame.meshes.items()):
                name = object_filename(oid, frame.label_names.get(oid))
                written.append(write_mesh(out / "objects_original" / name, mesh, units))
        if final_meshes:
            scene = merge_meshes(final_meshes[k] for k in sorted(final_meshes))
            written.append(write_mesh(out / "scene.ply", scene, units))
    if preview:
        written.append(write_preview(out / "preview.png", frame, final))
    report = {
        "frame": frame.name,
        "size": {"width": frame.shape[1], "height": frame.shape[0]},
        "samples": int(np.count_nonzero(frame.sparse > 0)),
        "samples_rejected": sample_counts(frame)["rejected"],
        "objects": len(frame.meshes_deformed or frame.meshes),
        "object_list": object_list(frame, meshes),
        "metrics": frame_metrics(frame),
        "gt_pixels": scored_pixels(frame),
        "depth_png_scale": scale,
        "color_maps": color_maps,
        "log": split_timings(frame.log)[0],
    }
    if "sampling" in frame.aux:
        report["sampling"] = frame.aux["sampling"]
    if "scale" in frame.aux:  # a sparse model's units (depthkit.scale)
        report["scale"] = frame.aux["scale"]
    written.append(write_json(out / "metrics.json", _jsonable(report)))
    return written


def sample_counts(frame: Frame) -> dict[str, int]:
    """{"samples", "rejected"}: the frame's samples and how many `frame.sample_weight` does not trust (< 0.5)."""
    n = int(np.count_nonzero(frame.sparse > 0))
    u, _, _ = frame.trusted_pixels
    return {"samples": n, "rejected": n - int(u.size)}


def write_preview(path: Path, frame: Frame, depth: np.ndarray) -> Path:
    """`preview.png`: the final meshes (or, without meshes, the depth as a grid mesh) from a turned viewpoint."""
    from depthkit.render import grid_mesh, preview_image

    meshes = list((frame.meshes_deformed or frame.meshes).values())
    if not meshes:
        meshes = [grid_mesh(depth, frame.rgb, frame.intrinsics, step=max(1, frame.shape[1] // 320))]
    return write_png(path, preview_image(meshes, frame.intrinsics))
