"""Output files other tools can consume, each a small function `write_outputs` calls.

- `intrinsics.json`: Open3D's `PinholeCameraIntrinsic` JSON for the image the depth belongs to
  (after any crop): `o3d.io.read_pinhole_camera_intrinsic` reads it;
- `rgb.png`: the colour image exactly as the pipeline used it (same size as the depth);
- `sparse.csv`: the samples used, `u,v,depth` (pixels, metres; float32 values round-trip exactly);
- `gt.npy` / `gt_labels.png`: the ground truth (float32 metres) and the reference label image the run
  was given, as it used them (after any crop or `--max-side`), when it had them;
- `pipeline.yaml`: the resolved pipeline (every parameter, defaults included) with `inputs`
  pointing at the files above in this folder (and a plugin's file parameters made absolute), so
  `depthkit run OUT/pipeline.yaml --out OTHER` repeats the run: the same depth, meshes and metrics;
- depth PNG scale: the dataset's convention (KITTI 256, TUM 5000, else 1000) or the one asked
  for; a depth that does not fit in uint16 at that scale is an error naming the frame; a positive depth under
  half a step is stored as 1, not as 0 (= no depth);
- colour maps: a fixed depth range (`color_max`, else per dataset: NYU 10 m, KITTI 80 m, else the
  99th percentile), colour-bar legends `depth_colorbar.png` / `error_colorbar.png`, and the
  ranges recorded in `metrics.json` (`color_maps`);
- `points/object_<id>[_<label>].ply`: optional per-object coloured point clouds of the final depth.
"""
from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from depthkit.errors import DataError, UsageError
from depthkit.frame import Frame
from depthkit.io.atomic import write_text_atomic

#: Default upper end of the depth colour map per dataset kind (metres); others use the 99th percentile.
COLOR_MAX_DEFAULTS: dict[str, float] = {"nyu": 10.0, "kitti": 80.0}
#: Default depth PNG scale (millimetres).
DEFAULT_PNG_SCALE = 1000.0
UINT16_MAX = 65535


def check_png_scale(scale: Any, option: str = "--depth-png-scale") -> float:
    """A positive, finite depth-PNG scale (stored value = metres × scale); a one-line UsageError otherwise."""
    if (isinstance(scale, bool) or not isinstance(scale, (int, float, np.floating, np.integer))
            or not np.isfinite(scale) or scale <= 0):
        raise UsageError(f"{option}: expected a positive number (stored value = metres x scale; 1000 = mm, 256 = "
                         f"KITTI, 5000 = TUM), got {scale!r}")
    return float(scale)


def depth_png_scale(frame: Frame, requested: float | None = None) -> float:
    """The PNG scale for `frame`: `requested`, else the dataset's (`frame.aux["depth_png_scale"]`), else 1000."""
    if requested is not None:
        return check_png_scale(requested)
    return float(frame.aux.get("depth_png_scale") or DEFAULT_PNG_SCALE)


def check_fits(depth: np.ndarray, scale: float, frame_name: str, what: str = "depth.png", note: str = "") -> None:
    """DataError naming the frame when `depth` (metres) × `scale` exceeds uint16; nothing is ever clipped. `note`
    ends the line (`units_note`)."""
    d = np.asarray(depth, dtype=np.float64)
    finite = d[np.isfinite(d)]
    top = float(finite.max()) if finite.size else 0.0
    if top > 0 and np.rint(top * scale) < 1:  # 0 = "no depth" at every pixel: the PNG would say nothing
        raise DataError(f"frame {frame_name}: {what}: every depth (up to {top:.3g} m) rounds to 0 = no depth at "
                        f"scale {scale:g} (a PNG step of {1 / scale:.3g} m); pass --depth-png-scale "
                        f"{fitting_scale(top)}{note}")
    if np.rint(top * scale) > UINT16_MAX:
        n = int(np.count_nonzero(np.rint(d * scale) > UINT16_MAX))
        raise DataError(f"frame {frame_name}: {what}: {n} pixel(s) up to {top:.3f} m do not fit a uint16 PNG at scale "
                        f"{scale:g} (max {UINT16_MAX / scale:.3f} m); pass --depth-png-scale {fitting_scale(top)}"
                        f"{note}")


def in_model_units(frame: Frame) -> bool:
    """Whether `frame` comes from a sparse model read without a scale (`frame.aux["scale"]`): its depths, meshes and
    point clouds are in model units, not metres."""
    scale = frame.aux.get("scale")
    return isinstance(scale, dict) and scale.get("mode") == "model"


def ply_comment(frame: Frame) -> str:
    """The header comment of `frame`'s PLY files: their units (metres, or model units) and frame."""
    from depthkit.io.meshes import CAMERA_FRAME

    return CAMERA_FRAME.replace("units metres", "units model units (a sparse model without --scale)") \
        if in_model_units(frame) else CAMERA_FRAME


def units_note(frame: Frame) -> str:
    """"; those are model units, …" for a frame of a sparse model read without a scale (`frame.aux["scale"]`),
    else "": a photo model's depths (~110 model units) failed every frame of a batch "up to 111.816 m do not fit
    …; pass --depth-png-scale 256", as if they were metres."""
    if not in_model_units(frame):
        return ""
    return ("; those are model units, not metres (a sparse model without --scale): pass --scale S (metres per model "
            "unit) or --scale-from gt / poses FILE")


def fitting_scale(top: float) -> str:
    """The depth-PNG scale to suggest for depths up to `top` metres: the usual 1000 (mm) when it fits, else
    KITTI's 256, else the largest scale with one decimal that does; for depths below half a millimetre (0 in
    millimetres) a power of ten that gives the deepest one 1000 to 10000 steps.

    >>> fitting_scale(3.2), fitting_scale(100.0), fitting_scale(1000.0), fitting_scale(1e30)
    ('1000 (mm, up to 65.5 m)', '256 (KITTI, up to 256 m)', '65.5 or less', '6.5e-26 or less')
    >>> fitting_scale(0.0004)
    '1e+07 (steps of 1e-07 m)'
    """
    if top > 0 and np.rint(top * 1000) < 1:
        fine = float(10.0 ** np.ceil(np.log10(1000 / top)))
        return f"{fine:g} (steps of {1 / fine:.2g} m)"
    fit = UINT16_MAX / top if top > 0 else float("inf")
    if fit >= 1000:
        return "1000 (mm, up to 65.5 m)"
    if fit >= 256:
        return "256 (KITTI, up to 256 m)"
    if fit >= 0.1:
        return f"{np.floor(fit * 10) / 10:g} or less"
    step = 10.0 ** (np.floor(np.log10(fit)) - 1)  # two significant digits, rounded down: never "0 or less"
    return f"{np.floor(fit / step) * step:.2g} or less"


def _positive(depth: np.ndarray) -> np.ndarray:
    """The finite depths above 0 (metres, float64) of a map: those depth.png must hold."""
    d = np.asarray(depth, dtype=np.float64)
    return d[np.isfinite(d) & (d > 0)]


def _all_zero(where: str, scale: float, top: float, what: str) -> str | None:
    """The message when every depth up to `top` metres rounds to 0 (= no depth) in depth.png at `scale`, else None."""
    if not (top > 0 and np.rint(top * scale) < 1):
        return None
    return (f"{where}: depth.png would hold 0 (no depth) at every pixel: a PNG step is {1 / scale:.3g} m and {what} "
            f"reach {top:.3g} m; pass --depth-png-scale {fitting_scale(top)}")


def check_scale_before_run(frame: Frame, requested: float | None = None) -> None:
    """Before the pipeline runs: the frame's samples (which the completed depth passes through) must fit
    `depth.png` at its scale; a `--depth-png-scale` that cannot hold them is a UsageError naming it."""
    scale = depth_png_scale(frame, requested)
    valid = _positive(frame.sparse)
    top = float(valid.max()) if valid.size else 0.0
    where = (f"--depth-png-scale {scale:g}" if requested is not None
             else f"frame {frame.name}: depth PNG scale {scale:g}")
    error = UsageError if requested is not None else DataError
    noise = (frame.aux.get("sampling") or {}).get("noise")  # the samples as --noise left them: say so
    samples = f"the samples (after --noise {noise})" if noise else "the samples"
    zero = _all_zero(where, scale, top, samples)
    if zero:
        raise error(zero)
    if np.rint(top * scale) > UINT16_MAX:
        raise error(f"{where}: depth.png holds at most {UINT16_MAX / scale:.4g} m at this scale, but {samples} "
                    f"reach {top:.3f} m; pass --depth-png-scale {fitting_scale(top)}")


def check_scale_for_dataset(sample: Any, requested: float | None) -> None:
    """Before `batch`/`evaluate` run: a `--depth-png-scale` at which the first frame's depths (its sparse input,
    else its ground truth, metres) would all be 0 in depth.png, or none would fit it, is a UsageError (any other
    frame that does not fit is that frame's failure, see `check_fits`)."""
    if requested is None:
        return
    reference = sample.sparse if getattr(sample, "sparse", None) is not None else getattr(sample, "gt", None)
    if reference is None:
        return
    scale = check_png_scale(requested)
    valid = _positive(reference)
    top = float(valid.max()) if valid.size else 0.0
    zero = _all_zero(f"--depth-png-scale {scale:g}", scale, top, "the depths")
    if zero:
        raise UsageError(zero)
    if valid.size and np.rint(valid.min() * scale) > UINT16_MAX:  # even the nearest depth does not fit
        raise UsageError(f"--depth-png-scale {scale:g}: depth.png holds at most {UINT16_MAX / scale:.4g} m at this "
                         f"scale, but even the nearest depth is {valid.min():.3g} m; pass --depth-png-scale "
                         f"{fitting_scale(top)}")


#: The shortest colour range (metres) taken: 1 µm, the floor of the error map's range (an exact prediction).
COLOR_MAX_MIN = 1e-6


#: The longest colour range (metres) taken: 1000 km, a thousand times the deepest depth taken by default
#: (`--max-depth` 1000 m); 1e300 was taken and painted every depth the first colour (exit 0).
COLOR_MAX_MAX = 1e6


def check_color_max(color_max: float) -> None:
    """UsageError for a `--color-max` under 1 µm or over 1000 km: 1e-300 m (or 1e300) was taken and made every
    depth map one colour (exit 0)."""
    if color_max < COLOR_MAX_MIN:
        raise UsageError(f"--color-max: expected at least {COLOR_MAX_MIN:g} m (1 µm), got {color_max:g}; the "
                         "colour maps span 0..M metres, so a smaller M paints every depth the same colour")
    if color_max > COLOR_MAX_MAX:
        raise UsageError(f"--color-max: expected at most {COLOR_MAX_MAX:g} m (1000 km), got {color_max:g}; the "
                         "colour maps span 0..M metres, so a larger M paints every depth the same colour")


def color_range(frame: Frame, depth: np.ndarray, color_max: float | None = None) -> tuple[float, str]:
    """(upper end of the depth colour map in metres, where it came from)."""
    if color_max is not None:
        if (isinstance(color_max, (bool, np.bool_)) or not isinstance(color_max, (int, float, np.integer, np.floating))
                or not np.isfinite(color_max) or color_max <= 0):
            raise UsageError(f"--color-max: expected a positive number of metres, got {color_max!r}")
        check_color_max(float(color_max))
        return float(color_max), "--color-max"
    kind = str(frame.aux.get("dataset") or "")
    if kind in COLOR_MAX_DEFAULTS:
        return COLOR_MAX_DEFAULTS[kind], f"{kind} default"
    valid = depth[np.isfinite(depth) & (depth > 0)]
    if valid.size == 0:
        return 1.0, "no valid depth"
    return max(robust_top(valid), 1e-3), "99th percentile of the depth"


def robust_top(values: np.ndarray) -> float:
    """The 99th percentile of `values` taken as one of them (numpy's "lower" method): in a frame of fewer than
    100 pixels the interpolated percentile lies most of the way to the largest value, so one extreme pixel
    would set the whole colour range and leave every other pixel one colour.

    >>> robust_top(np.array([2.0] * 24 + [900.0])), round(float(np.percentile([2.0] * 24 + [900.0], 99)), 2)
    (2.0, 684.48)
    """
    return float(np.percentile(values, 99, method="lower"))


def tidy_range(value: float) -> float:
    """A colour-map end rounded to 4 significant digits (for a stable metrics.json), never to 0.

    >>> tidy_range(2.0999999), tidy_range(1e-05), tidy_range(1e-06), tidy_range(80.0)
    (2.1, 1e-05, 1e-06, 80.0)
    """
    return float(f"{value:.4g}")


def error_range(error: np.ndarray, valid: np.ndarray) -> float:
    """Upper end of the error colour map (metres): the 99th percentile of |error| over `valid` (`robust_top`)."""
    e = np.abs(error[valid])
    return max(robust_top(e), 1e-6) if e.size else 1e-6


def write_intrinsics_json(out: Path, frame: Frame) -> Path:
    """`intrinsics.json` in Open3D's format (width, height, column-major intrinsic_matrix) plus fx, fy, cx, cy."""
    from depthkit.io.atomic import write_json

    k = frame.intrinsics
    data = {**k.to_open3d_json(), "fx": k.fx, "fy": k.fy, "cx": k.cx, "cy": k.cy}
    return write_json(out / "intrinsics.json", data, indent=1)


def write_rgb(out: Path, frame: Frame) -> Path:
    """`rgb.png`: the colour image as the pipeline used it."""
    from depthkit.io.images import write_png

    return write_png(out / "rgb.png", frame.rgb)


def write_sparse_csv(out: Path, frame: Frame) -> Path:
    """`sparse.csv`: `u,v,depth` of every sample used (pixels, metres with 9 significant digits, so that
    reading the file back gives the same float32 values)."""
    v, u = np.nonzero(frame.sparse > 0)
    d = frame.sparse[v, u].astype(np.float32)
    lines = ["u,v,depth"] + [f"{a},{b},{c:.9g}" for a, b, c in zip(u.tolist(), v.tolist(), d.tolist(), strict=True)]
    return write_text_atomic(out / "sparse.csv", "\n".join(lines) + "\n")


def write_reference_inputs(out: Path, frame: Frame) -> list[Path]:
    """`gt.npy` (float32 metres) and `gt_labels.png` (uint16; `gt_labels.npy` int32 for ids above 65535): the
    ground truth and reference labels, as used."""
    from depthkit.io.images import write_labels, write_npy

    written = []
    if frame.gt is not None:
        written.append(write_npy(out / "gt.npy", np.asarray(frame.gt, dtype=np.float32)))
    if frame.gt_labels is not None:
        written.append(write_labels(out, "gt_labels", frame.gt_labels))
    return written


def rerun_inputs(frame: Frame, png_scale: float | None = None) -> dict[str, Any]:
    """The `inputs` of an output folder's `pipeline.yaml`: this folder's files, and the depth-PNG convention.

    `depth_png_scale` carries the scale `depth.png` was written at (`png_scale`, else the frame's convention), the
    default of the rerun's `--depth-png-scale`: the files here are metres (`.npy`, CSV), which no `sparse_scale` or
    `gt_scale` applies to (refused). A `--depth-png-scale 256` run's rerun wrote millimetres. `original_size`: the
    image size before `--max-side` (the rerun shrinks a stage's file of that size, as this run did: it was refused).
    """
    from depthkit.io.images import PNG_LABEL_MAX

    inputs: dict[str, Any] = {"rgb": "rgb.png", "sparse": "sparse.csv", "intrinsics": "intrinsics.json"}
    if frame.gt is not None:
        inputs["gt"] = "gt.npy"
    if frame.gt_labels is not None:
        inputs["labels"] = "gt_labels.png" if int(frame.gt_labels.max(initial=0)) <= PNG_LABEL_MAX else "gt_labels.npy"
    scale = png_scale if png_scale is not None else frame.aux.get("depth_png_scale")
    if scale and float(scale) != DEFAULT_PNG_SCALE:
        inputs["depth_png_scale"] = float(scale)
    if frame.log.get("resized"):  # a stage's file of the size before --max-side (predict.file) is shrunk again
        inputs["original_size"] = [int(n) for n in frame.log["resized"]["from"]]
    return inputs


def absolute_file_params(stages: list[dict[str, Any]], name: str) -> list[dict[str, Any]]:
    """`stages` with every parameter naming an existing file made absolute (the rerun may start elsewhere);
    a `{name}` template that names an existing file for frame `name` becomes that file (the rerun's frame is
    named after its folder)."""
    import os

    def file_of(value: Any) -> Any:
        if not isinstance(value, str) or not value:
            return value
        path = value.replace("{name}", name)
        return os.path.abspath(path) if os.path.isfile(path) else value

    return [{**stage, "params": {k: file_of(v) for k, v in stage.get("params", {}).items()}} for stage in stages]


def write_pipeline_yaml(out: Path, frame: Frame, png_scale: float | None = None) -> Path | None:
    """`pipeline.yaml`: the resolved pipeline `Pipeline.run` left in `frame.aux["pipeline"]`, inputs = this folder's
    files (and `png_scale`, the scale depth.png was written at: see `rerun_inputs`)."""
    import yaml

    stages = frame.aux.get("pipeline")
    if not stages:
        return None
    inputs = rerun_inputs(frame, png_scale)
    data = {"inputs": inputs, "stages": absolute_file_params(stages, frame.name)}
    names = ", ".join(v for v in inputs.values() if isinstance(v, str))
    head = (f"# depthkit: the resolved pipeline of frame {frame.name} (every parameter, defaults included).\n"
            f"# Inputs are this folder's {names}: depthkit run pipeline.yaml --out OTHER repeats the run\n")
    return write_text_atomic(out / "pipeline.yaml", head + yaml.safe_dump(data, sort_keys=False, allow_unicode=True))


def colorbar_image(vmin: float, vmax: float, colormap: str, label: str, height: int = 256) -> np.ndarray:
    """H×W×3 uint8 vertical colour-bar legend (near = bottom) with five labelled ticks, drawn with OpenCV."""
    import cv2

    cmap = {"turbo": cv2.COLORMAP_TURBO, "inferno": cv2.COLORMAP_INFERNO}[colormap]
    top, bottom, bar_w, width = 24, 10, 22, 120
    img = np.full((height + top + bottom, width, 3), 255, np.uint8)
    ramp = np.linspace(255, 0, height).astype(np.uint8)[:, None].repeat(bar_w, axis=1)
    img[top:top + height, 8:8 + bar_w] = cv2.applyColorMap(ramp, cmap)[:, :, ::-1]
    cv2.rectangle(img, (8, top), (8 + bar_w - 1, top + height - 1), (0, 0, 0), 1)
    cv2.putText(img, label, (4, 15), cv2.FONT_HERSHEY_SIMPLEX, 0.42, (0, 0, 0), 1, cv2.LINE_AA)
    for i in range(5):
        value = vmin + (vmax - vmin) * i / 4.0
        y = top + int(round((height - 1) * (1 - i / 4.0)))
        cv2.line(img, (8 + bar_w, y), (8 + bar_w + 4, y), (0, 0, 0), 1)
        text = f"{value:.3g}" if abs(value) < 1000 else f"{value:.0f}"
        cv2.putText(img, text, (8 + bar_w + 8, y + 4), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (0, 0, 0), 1, cv2.LINE_AA)
    return img


def object_map(frame: Frame) -> np.ndarray:
    """H×W int32 object id per pixel: the segment `labels`, else the rasterizer's `object_ids`, else 0.

    The labels come first: `object_ids` says which mesh a pixel's ray hit, 0 for a miss, so the pixels of an object
    that got no mesh (one pixel, a one-pixel-wide line) went to a `points/object_0.ply` of no such object, and a
    pixel whose ray hit a neighbour's mesh to the neighbour's cloud.
    """
    if frame.labels is not None:
        return np.asarray(frame.labels, np.int32)
    if frame.object_ids is not None:
        return np.asarray(frame.object_ids, np.int32)
    return np.zeros(frame.shape, np.int32)


def point_clouds(frame: Frame, depth: np.ndarray) -> dict[int, Any]:
    """{object id: Open3D PointCloud} of the final depth back-projected per object, coloured by the RGB image."""
    import open3d as o3d

    from depthkit.camera import backproject

    ids = object_map(frame)
    pts = backproject(depth, frame.intrinsics)
    valid = np.isfinite(depth) & (depth > 0)
    # one stable sort groups the pixels by object (row-major within each): a mask per object was a pass over the
    # whole image each, quadratic in the object count (22,500 small segments: minutes)
    ids, xyz, rgb = ids[valid], pts[valid], frame.rgb[valid]
    order = np.argsort(ids, kind="stable")
    found, starts = np.unique(ids[order], return_index=True)
    clouds: dict[int, Any] = {}
    for oid, rows in zip(found.tolist(), np.split(order, starts[1:]) if found.size else [], strict=True):
        pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(xyz[rows]))
        pc.colors = o3d.utility.Vector3dVector(rgb[rows].astype(np.float64) / 255.0)
        clouds[int(oid)] = pc
    return clouds


def write_point_clouds(out: Path, frame: Frame, depth: np.ndarray) -> list[Path]:
    """`points/object_<id>[_<label>].ply` (binary, coloured) for every object of the final depth."""
    from depthkit.io.meshes import object_filename, write_point_cloud

    return [write_point_cloud(out / "points" / object_filename(oid, frame.label_names.get(oid)), pc, ply_comment(frame))
            for oid, pc in sorted(point_clouds(frame, depth).items())]


def map_images(frame: Frame, depth: np.ndarray, png_scale: float | None = None, color_max: float | None = None,
               prediction: bool = True, overlay: bool = False) -> tuple[dict[str, np.ndarray], dict[str, Any], float]:
    """The picture files of one frame as arrays, their colour ranges (for metrics.json) and the PNG scale.

    Names: `depth.png` (uint16), `depth_color.png` + `depth_colorbar.png`, with
    `prediction` `depth_pred.png` + `depth_pred_color.png` when a prediction sits beside
    the final depth, `error.png` + `error_colorbar.png` with ground truth, and with
    `overlay` `overlay.png` (the RGB image half-blended with the depth colours), and
    `confidence.png` + `confidence_colorbar.png` (expected absolute error) when the frame has one.
    A depth that does not fit the PNG scale is a DataError naming the frame.
    """
    from depthkit.io.images import colorize_depth, colorize_error

    scale = depth_png_scale(frame, png_scale)
    with_pred = prediction and frame.depth is not None and frame.depth_pred is not None
    check_fits(depth, scale, frame.name, "depth.png", units_note(frame))
    if with_pred and frame.depth_pred is not None:
        check_fits(frame.depth_pred, scale, frame.name, "depth_pred.png", units_note(frame))
    images: dict[str, np.ndarray] = {"depth.png": depth_png_array(depth, scale)}
    hi, source = color_range(frame, depth, color_max)
    hi = tidy_range(hi)
    colored = colorize_depth(depth, 0.0, hi)
    images["depth_color.png"] = colored
    images["depth_colorbar.png"] = colorbar_image(0.0, hi, "turbo", "depth (m)")
    maps: dict[str, Any] = {"depth_color.png": {"colormap": "turbo", "min_m": 0.0, "max_m": hi, "range": source,
                                                "legend": "depth_colorbar.png"}}
    if with_pred and frame.depth_pred is not None:
        images["depth_pred.png"] = depth_png_array(frame.depth_pred, scale)
        images["depth_pred_color.png"] = colorize_depth(frame.depth_pred, 0.0, hi)
        maps["depth_pred_color.png"] = dict(maps["depth_color.png"])
    if frame.gt is not None and np.any(frame.gt > 0):
        valid = frame.gt > 0
        emax = tidy_range(error_range(depth - frame.gt, valid))
        images["error.png"] = colorize_error(depth - frame.gt, valid, emax)
        images["error_colorbar.png"] = colorbar_image(0.0, emax, "inferno", "|error| (m)")
        maps["error.png"] = {"colormap": "inferno", "min_m": 0.0, "max_m": emax, "range": "99th percentile of |error|",
                             "legend": "error_colorbar.png"}
    if frame.confidence is not None:
        conf = frame.confidence
        if "error.png" in maps:  # the same scale as the error map, so the two can be compared by eye
            cmax, how = maps["error.png"]["max_m"], "error.png's range (99th percentile of |error|)"
        else:
            cmax, how = tidy_range(error_range(conf, np.ones(conf.shape, dtype=bool))), "99th percentile"
        images["confidence.png"] = colorize_error(conf, np.ones(conf.shape, dtype=bool), cmax)
        images["confidence_colorbar.png"] = colorbar_image(0.0, cmax, "inferno", "expected |error| (m)")
        maps["confidence.png"] = {"colormap": "inferno", "min_m": 0.0, "max_m": cmax, "range": how,
                                  "legend": "confidence_colorbar.png"}
    if overlay:
        has = (np.isfinite(depth) & (depth > 0))[..., None]
        blend = (0.5 * frame.rgb.astype(np.float32) + 0.5 * colored.astype(np.float32)).astype(np.uint8)
        images["overlay.png"] = np.where(has, blend, frame.rgb)
        maps["overlay.png"] = dict(maps["depth_color.png"])
    return images, maps, scale


def depth_png_array(depth: np.ndarray, scale: float) -> np.ndarray:
    """H×W uint16 of `depth` (metres) × `scale`, rounded; invalid (≤ 0, NaN) → 0. Callers check the range first.

    A positive depth under half a PNG step is stored as 1 (the nearest depth the PNG can hold), never 0: 0 means
    "no depth", and samples from 1 mm to 10 km at scale 7 left 43 valid pixels of depth.npy invalid in depth.png.

    >>> depth_png_array(np.array([0.0004, 0.0, -1.0, np.nan, 0.0016]), 1000.0).tolist()
    [1, 0, 0, 0, 2]
    """
    d = np.nan_to_num(np.asarray(depth, dtype=np.float64), nan=0.0, posinf=0.0, neginf=0.0)
    stored = np.round(np.maximum(d, 0.0) * scale)
    return np.where((d > 0) & (stored < 1), 1.0, stored).astype(np.uint16)


def png_bytes(image: np.ndarray) -> bytes:
    """PNG encoding of a uint8/uint16 image (RGB order for 3 channels)."""
    import cv2

    img = cv2.cvtColor(image, cv2.COLOR_RGB2BGR) if image.ndim == 3 and image.shape[2] == 3 else image
    ok, buf = cv2.imencode(".png", img)
    if not ok:
        raise DataError("output: OpenCV could not encode a PNG")
    return buf.tobytes()


def evaluation_images(frame: Frame, png_scale: float | None = None,
                      color_max: float | None = None) -> tuple[dict[str, bytes], dict[str, Any]]:
    """`evaluate --save-images`: the frame's depth, colour depth, error and RGB+depth overlay as PNG bytes,
    and their ranges (`{"depth_png_scale": s, "color_maps": {...}}`, kept in the frame's record.json)."""
    depth = frame.result_depth()
    if depth is None:
        raise DataError("output: the pipeline produced no depth map (add a predict or rasterize stage)")
    images, maps, scale = map_images(frame, depth, png_scale, color_max, prediction=False, overlay=True)
    return {name: png_bytes(img) for name, img in images.items()}, {"depth_png_scale": scale, "color_maps": maps}
