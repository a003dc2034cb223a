"""`depthkit.complete`: one call from an RGB image, sparse depth and a camera to dense depth and per-object meshes.

    import depthkit
    result = depthkit.complete("rgb.png", "sparse.csv", "intrinsics.json", pipeline="nyu")
    result.depth            # H×W float32 metres
    result.meshes           # {object id: open3d.geometry.TriangleMesh} (pipelines with mesh stages)
    result.save("out/")     # the same output folder `depthkit run` writes

Arguments take arrays or files alike (see `complete`); the pipeline is a shipped name
(`nyu`, `nyu-ednet`, `room`), a file, a `Pipeline` or a list of stage dicts, and keyword
overrides change it: `predict="linear"` swaps a plugin, `deform={"iterations": 20}` sets
parameters.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from depthkit.arrays import is_pil, metres_float32, plain_array, with_numpy_defaults
from depthkit.camera import Intrinsics
from depthkit.errors import DataError, DepthkitError, UsageError
from depthkit.frame import Frame, check_float_depth, check_labels


@dataclass(eq=False)  # identity: the generated == compared arrays, a ValueError for two results
class Completion:
    """What `complete` returns: the finished frame and its main results.

    `depth` H×W float32 metres (the rasterized depth, else the prediction);
    `confidence` H×W float32 metres, each pixel's expected absolute error (`depthkit.confidence`);
    `labels` H×W int32 object ids or None; `label_names` {id: name}; `meshes`
    {object id: Open3D TriangleMesh} (deformed when a deform stage ran; {} for
    pipelines without mesh stages); `frame` everything the stages produced.
    """

    frame: Frame
    pipeline: Any
    inputs: list[str] = field(default_factory=list)  # the files `complete` read: `save` never replaces their folder
    depth: np.ndarray = field(init=False)
    labels: np.ndarray | None = field(init=False)
    label_names: dict[int, str] = field(init=False)
    meshes: dict[int, Any] = field(init=False)
    confidence: np.ndarray | None = field(init=False)

    def __post_init__(self) -> None:
        from depthkit.pipeline import Pipeline

        if not isinstance(self.frame, Frame):
            raise UsageError(f"Completion: frame must be a depthkit.frame.Frame, got {type(self.frame).__name__}")
        if not isinstance(self.pipeline, Pipeline):  # save() records it: was AttributeError 'resolved_data' there
            raise UsageError(f"Completion: pipeline must be the depthkit.pipeline.Pipeline that ran, got "
                             f"{type(self.pipeline).__name__}")
        if not isinstance(self.inputs, list) or not all(isinstance(f, (str, Path)) for f in self.inputs):
            raise UsageError("Completion: inputs must be a list of the file paths the frame was read from")
        depth = self.frame.result_depth()
        if depth is None:
            raise DataError("complete: the pipeline produced no depth map (add a predict or rasterize stage)")
        self.depth = np.asarray(depth, dtype=np.float32)
        self.labels = self.frame.labels
        self.label_names = dict(self.frame.label_names)
        self.meshes = dict(self.frame.meshes_deformed or self.frame.meshes)
        self.confidence = self.frame.confidence

    @property
    def intrinsics(self) -> Intrinsics:
        return self.frame.intrinsics

    def point_cloud(self):
        """The completed depth as one coloured Open3D PointCloud (camera frame, metres)."""
        import open3d as o3d

        from depthkit.io.exports import point_clouds

        merged = o3d.geometry.PointCloud()
        for cloud in point_clouds(self.frame, self.depth).values():
            merged += cloud
        return merged

    @with_numpy_defaults
    def save(self, out_dir: str | Path, overwrite: bool = False, meshes: bool = True, **files: Any) -> list[Path]:
        """Write the output folder `depthkit run` writes (depth PNG/NPY, colour maps, PLYs, intrinsics.json, …).

        `files`: `depth_png_scale`, `color_max`, `point_clouds`, `preview` (see `depthkit.io.outputs`).
        A folder holding files depthkit did not write needs `overwrite=True`; the folder of an input
        file (or one above it) is refused even then.
        """
        from depthkit.io.outputs import write_outputs

        if not isinstance(meshes, (bool, np.bool_)):  # meshes="no" is true: the meshes were written
            raise UsageError(f"meshes: expected True or False, got {meshes!r}")
        unknown = sorted(set(files) - set(SAVE_FILES))
        if unknown:
            raise UsageError(f"save: unknown keyword argument {unknown[0]!r} (keywords: overwrite, meshes, "
                             f"{', '.join(SAVE_FILES)})")
        check_save_files(files, bool(meshes))
        check_save_meshes(files.get("simplify"), self.pipeline)
        written_at = self.pipeline.inputs.get("depth_png_scale")  # a run folder's pipeline.yaml, as `depthkit run`
        if files.get("depth_png_scale") is None and written_at is not None:  # takes it (save wrote millimetres)
            from depthkit.io.images import parse_scale

            files["depth_png_scale"] = parse_scale(written_at, option=f"{self.pipeline.source}: inputs: "
                                                                       "depth_png_scale")
        from depthkit.io.paths import check_resolvable, import_native_without_cwd

        check_resolvable(out_dir, "out_dir")
        import_native_without_cwd()
        import copy

        # simplify replaces the frame's meshes and logs it: on a copy (a second save simplified the simplified ones)
        frame = copy.copy(self.frame)
        frame.log = dict(self.frame.log)
        try:
            return write_outputs(frame, out_dir, meshes=bool(meshes), overwrite=overwrite, kind="run",
                                 inputs=self.inputs,
                                 config={"pipeline": self.pipeline.resolved_data(), "api": "depthkit.complete"},
                                 **files)
        except DepthkitError as err:  # the writers speak the CLI's options; a caller passed keywords
            raise type(err)(api_wording(str(err))) from None


def api_wording(message: str) -> str:
    """`message` with the CLI options of `Completion.save`'s keywords spelled as the keywords.

    >>> api_wording("frame f: depth.png: ... pass --depth-png-scale 256 (KITTI, up to 256 m)")
    'frame f: depth.png: ... pass depth_png_scale=256 (KITTI, up to 256 m)'
    >>> api_wording("--color-max: expected a positive number of metres, got 'a'")
    "color_max: expected a positive number of metres, got 'a'"
    >>> api_wording("segment.labels: needs a label image: give --labels (or 'labels' in the pipeline's inputs), or")
    'segment.labels: needs a label image: pass labels= (a label map or PNG path), or'
    """
    message = message.replace("pass --depth-png-scale ", "pass depth_png_scale=")
    message = message.replace("give --labels (or 'labels' in the pipeline's inputs)",
                              "pass labels= (a label map or PNG path)")  # complete
    for option, keyword in (("--depth-png-scale", "depth_png_scale"), ("--color-max", "color_max")):
        message = message.replace(option, keyword)
    return message


#: The `files` keywords of `Completion.save` (`depthkit.io.outputs.write_frame_files`'s).
SAVE_FILES = ("depth_png_scale", "color_max", "point_clouds", "preview", "simplify")
#: The keys of `Completion.save`'s `simplify` (`--simplify`, `--target-faces`, `--min-piece-faces`).
SIMPLIFY_KEYS = ("ratio", "target_faces", "min_component_faces")


def check_save_files(files: dict[str, Any], meshes: bool) -> None:
    """UsageError for a `Completion.save` keyword of the wrong kind: `point_clouds`/`preview` not True or False
    ("no" was true: the files were written), `simplify` not None or a dict of `SIMPLIFY_KEYS` with the values the
    command line takes (5 was an AttributeError, {"ratio": "0.5"} a TypeError; {"ratio": 0}, an unknown key and
    simplify with meshes=False were ignored)."""
    for key in ("point_clouds", "preview"):
        if key in files and not isinstance(files[key], (bool, np.bool_)):
            raise UsageError(f"{key}: expected True or False, got {files[key]!r}")
    simplify = files.get("simplify")
    if simplify is None:
        return
    shown = ", ".join(SIMPLIFY_KEYS)
    if not isinstance(simplify, dict):
        raise UsageError(f"simplify: expected None or a dict of {shown}, got {type(simplify).__name__}")
    unknown = sorted(map(str, set(simplify) - set(SIMPLIFY_KEYS)))
    if unknown:
        raise UsageError(f"simplify: unknown key {unknown[0]!r} (keys: {shown})")
    wanted = {"ratio": (0.0, "a fraction of the faces in (0, 1]"),
              "target_faces": (1, "a whole number of faces in 1..2147483647"),
              "min_component_faces": (0, "a whole number of faces in 0..2147483647")}
    for key, value in simplify.items():
        if value is None:
            continue
        low, want = wanted[key]
        kinds = (int, float, np.integer, np.floating) if key == "ratio" else (int, np.integer)
        if (isinstance(value, (bool, np.bool_)) or not isinstance(value, kinds) or not value >= low  # NaN too
                or value > (1 if key == "ratio" else 2**31 - 1) or (key == "ratio" and value == 0)):
            raise UsageError(f"simplify: {key!r} expected {want}, got {value!r}")
    if simplify.get("ratio") is not None and simplify.get("target_faces") is not None:
        raise UsageError("simplify: give 'ratio' or 'target_faces', not both")
    if not meshes and any(simplify.get(k) for k in SIMPLIFY_KEYS):
        raise UsageError("simplify: shapes the exported meshes, and meshes=False writes none; give one of them")


def check_save_meshes(simplify: dict[str, Any] | None, pipeline: Any) -> None:
    """UsageError for a `simplify` asked of a pipeline that makes no mesh (`--simplify` there is refused): it was
    ignored, the folder written and metrics.json said "faces_before: 0, faces_after: 0"."""
    from depthkit.io.outputs import check_meshes_made
    from depthkit.registry import get

    if simplify and any(simplify.get(k) for k in SIMPLIFY_KEYS):
        check_meshes_made([(f"{s.stage}.{s.plugin}", tuple(get(s.stage, s.plugin).provides))
                           for s in pipeline.stages], "simplify")


def _required(value: Any, name: str, expected: str) -> None:
    """A one-line UsageError for a missing (None) or non-numeric argument, before any conversion."""
    if value is None:
        raise UsageError(f"{name}: required: {expected}, got None")
    if isinstance(value, (str, Path, Intrinsics, dict, tuple, list)) or hasattr(value, "intrinsic_matrix"):
        return
    if is_pil(value):
        return
    if not isinstance(value, (np.ndarray, memoryview)) and not hasattr(value, "__array__"):
        raise UsageError(f"{name}: expected {expected}, got {type(value).__name__}")
    dtype = plain_array(value, name, expected).dtype
    if dtype.kind not in "biuf":
        raise UsageError(f"{name}: expected {expected} of numbers, got an array of dtype {dtype}")


def as_rgb(rgb: Any, max_pixels: int | None = None) -> np.ndarray:
    """H×W×3 uint8 from an array or an image path; an image of more than `max_pixels` pixels is a `DataError` before
    it is copied.

    Arrays (numpy, torch tensors, PIL images, nested lists) may be uint8 or another integer type with values 0..255,
    uint16 (0..65535, scaled by 1/257 as 16-bit files are) or float in 0..1; H×W and H×W×1 grey images are expanded
    to three channels and an alpha channel is dropped, as `read_rgb` does for files. Channels-first (3×H×W) and other
    value ranges are refused in one line.
    """
    expected = "an H×W×3 colour image array or an image path"
    _required(rgb, "rgb", expected)
    if isinstance(rgb, (str, Path)):
        from depthkit.io.images import read_rgb

        image = read_rgb(rgb)
        _check_pixels(image.shape, max_pixels)
        return image
    a = plain_array(rgb, "rgb", expected)
    if a.ndim == 3 and a.shape[0] in (1, 3, 4) and a.shape[2] not in (1, 3, 4):
        raise UsageError(f"rgb: expected channels last (H×W×3), got shape {a.shape}, channels first; pass "
                         "np.moveaxis(rgb, 0, -1) (torch: rgb.permute(1, 2, 0))")
    _check_pixels(a.shape, max_pixels)
    if a.ndim == 2 or (a.ndim == 3 and a.shape[2] in (1, 2)):  # grey (and grey + alpha), as read_rgb expands a file
        a = np.repeat((a if a.ndim == 2 else a[:, :, :1]).reshape(a.shape[0], a.shape[1], 1), 3, axis=2)
    if a.ndim == 3 and a.shape[2] == 4:
        a = a[:, :, :3]
    if a.ndim == 3 and 0 in a.shape:
        raise UsageError(f"rgb: expected a non-empty H×W×3 colour image, got shape {a.shape}")
    if a.dtype == np.bool_:
        raise DataError("rgb: expected colour values (uint8 0..255 or float 0..1), got a boolean array")
    if a.dtype.kind == "f" and a.size:
        if not np.all(np.isfinite(a)):
            raise DataError(f"rgb: holds {int(np.count_nonzero(~np.isfinite(a)))} NaN or infinite value(s)")
        lo, hi = float(a.min()), float(a.max())
        if lo < 0.0 or hi > 1.0:
            raise DataError(f"rgb: float colour values must lie in 0..1, got {lo:g}..{hi:g}; divide by 255 if they "
                            "are 0..255, or pass a uint8 array")
        a = np.round(a * 255.0).astype(np.uint8)
    elif a.dtype == np.uint16:
        a = (a // 257).astype(np.uint8)
    elif a.dtype.kind in "iu" and a.dtype != np.uint8 and a.size:
        lo, hi = int(a.min()), int(a.max())
        if lo < 0 or hi > 255:
            raise DataError(f"rgb: integer colour values must lie in 0..255 (or be a uint16 image), got {lo}..{hi}")
        a = a.astype(np.uint8)
    return np.array(a, order="C", copy=True)  # never the caller's own buffer: the frame and the result own theirs


def _check_pixels(shape: tuple[int, ...], max_pixels: int | None) -> None:
    if max_pixels is None or len(shape) < 2:
        return
    if isinstance(max_pixels, (float, np.floating)) and float(max_pixels).is_integer():
        max_pixels = int(max_pixels)  # 1e7
    if isinstance(max_pixels, bool) or not isinstance(max_pixels, (int, np.integer)) or max_pixels < 4:
        raise UsageError(f"max_pixels: expected an integer ≥ 4 or None, got {max_pixels!r}")
    h, w = int(shape[0]), int(shape[1])
    if h * w > max_pixels:
        raise DataError(f"rgb: {w}x{h} is {h * w / 1e6:.3g} megapixels, above max_pixels={max_pixels} (memory and "
                        f"time grow with the pixels); shrink the image, or pass max_pixels={h * w} to run it as it is")


def _check_max_depth(values: np.ndarray, name: str, max_depth: float | None) -> None:
    """DataError for a finite depth above `max_depth` metres (a wrong unit, usually), before any float32 cast."""
    if max_depth is None:
        return
    if isinstance(max_depth, (bool, np.bool_)) or not isinstance(max_depth, (int, float, np.integer, np.floating)) \
            or not np.isfinite(max_depth) \
            or max_depth <= 0:
        raise UsageError(f"max_depth: expected a positive number of metres or None, got {max_depth!r}")
    finite = values[np.isfinite(values)]
    if finite.size and float(finite.max()) > max_depth:
        raise DataError(f"{name}: depth {float(finite.max()):.6g} m is above max_depth={max_depth:g} m (array values "
                        "are metres); check the unit, or pass a larger max_depth")


def check_float_map(values: np.ndarray, name: str, scale: str) -> None:
    """`depthkit.frame.check_float_depth` with the API's other way out: the depth PNG file with `scale`."""
    check_float_depth(values, name, f", or its depth PNG file with {scale}")


def as_intrinsics(intrinsics: Any, size: tuple[int, int], distortion: list | None = None) -> Intrinsics:
    """`Intrinsics` from itself, an Open3D PinholeCameraIntrinsic, a JSON path, a dict, or a 3×3 K (with `size` =
    (W, H)). A JSON file's or a dict's lens distortion: see `Intrinsics.from_dict` (`distortion`)."""
    _required(intrinsics, "intrinsics",
              "an Intrinsics, an Open3D PinholeCameraIntrinsic, a JSON path, a dict or a 3x3 K")
    if isinstance(intrinsics, Intrinsics):
        return intrinsics
    if isinstance(intrinsics, (str, Path)):
        return Intrinsics.from_json(intrinsics, distortion=distortion)
    if isinstance(intrinsics, dict):
        data = {"width": size[0], "height": size[1], **intrinsics}
        return Intrinsics.from_dict(data, source="intrinsics", distortion=distortion)
    if hasattr(intrinsics, "intrinsic_matrix") and hasattr(intrinsics, "width"):
        return Intrinsics.from_open3d(intrinsics)
    if (isinstance(intrinsics, tuple) and len(intrinsics) == 2
            and np.shape(plain_array(intrinsics[0], "intrinsics", "a 3x3 K")) == (3, 3)):
        intrinsics, size = intrinsics[0], intrinsics[1]
        if (not isinstance(size, (tuple, list)) or len(size) != 2
                or any(isinstance(x, bool) or not isinstance(x, (int, np.integer)) for x in size)):
            raise UsageError(f"intrinsics: the image size of (K, size) must be (width, height) in whole pixels, got "
                             f"{size!r}")
    try:
        k = np.asarray(plain_array(intrinsics, "intrinsics", "a 3x3 K"), dtype=float)
    except (TypeError, ValueError):
        raise UsageError(f"intrinsics: a 3x3 K must hold numbers, got {type(intrinsics).__name__}") from None
    if k.shape != (3, 3):
        raise UsageError(f"intrinsics: expected an Intrinsics, an Open3D PinholeCameraIntrinsic, a JSON path, "
                         f"or a 3x3 K (with the image size), got {type(intrinsics).__name__} of shape {k.shape}")
    if np.all(np.isfinite(k)) and (k[1, 0] != 0 or not np.allclose(k[2], [0.0, 0.0, 1.0])):
        raise DataError(f"intrinsics: a 3x3 K must be [[fx, 0, cx], [0, fy, cy], [0, 0, 1]], got the last row "
                        f"({k[2, 0]:g}, {k[2, 1]:g}, {k[2, 2]:g}) and K[1, 0] = {k[1, 0]:g} (a transposed K?)")
    return Intrinsics(float(k[0, 0]), float(k[1, 1]), float(k[0, 2]), float(k[1, 2]), int(size[0]), int(size[1]))


def as_sparse(sparse: Any, shape: tuple[int, int], scale: float | str | None = None,
              max_depth: float | None = None, points: list | None = None) -> np.ndarray:
    """H×W float32 metres from an H×W array, an N×3 (u, v, depth) array, or a file (PNG at `scale`, .npy, CSV/JSON);
    a depth above `max_depth` metres is a `DataError`. With a `points` list, the sub-pixel N×3 points of an
    array or point-list file are appended to it (see `depthkit.io.points.read_sparse`)."""
    _required(sparse, "sparse", "an H×W map of metres, an N×3 (u, v, depth) array or a file")
    if isinstance(sparse, (str, Path)):
        from depthkit.io.points import read_sparse

        out = read_sparse(sparse, shape, scale, points=points)
        _check_max_depth(out, "sparse", max_depth)
        return out
    expected = f"an H×W map of {shape[1]}x{shape[0]} metres, an N×3 (u, v, depth) array or a file"
    masked = isinstance(sparse, np.ma.MaskedArray)
    if masked and sparse.ndim == 2 and sparse.shape[1] == 3 and sparse.shape != tuple(shape):
        sparse = sparse[~np.ma.getmaskarray(sparse).any(axis=1)]  # a masked point is no point
    plain = plain_array(sparse, "sparse", expected, fill=0.0)  # a masked pixel is no sample
    if plain.dtype.kind not in "iuf":
        raise UsageError(f"sparse: expected {expected} (numbers), got an array of dtype {plain.dtype}")
    a = plain.astype(np.float64)
    if a.ndim == 2 and a.shape == tuple(shape):
        check_float_map(plain, "sparse", "sparse_scale")
        _check_max_depth(a, "sparse", max_depth)
        return metres_float32(a, "sparse")
    if a.ndim == 2 and a.shape[1] == 3:
        _check_max_depth(a[:, 2], "sparse", max_depth)
        from depthkit.io.points import points_to_sparse

        out = points_to_sparse(a, shape, source="sparse")
        if points is not None:
            points.append(a)
        return out
    raise UsageError(f"sparse: expected an H×W map of {shape[1]}x{shape[0]} metres, an N×3 (u, v, depth) array or a "
                     f"file, got shape {a.shape}")


def as_pipeline(pipeline: Any, overrides: dict[str, Any]):
    """A `Pipeline` from a name/path, a `Pipeline` (copied) or a list of stage dicts, with `overrides` applied."""
    import copy

    from depthkit.pipeline import Pipeline

    if isinstance(pipeline, Pipeline):
        pipe = copy.deepcopy(pipeline)
    elif isinstance(pipeline, (str, Path, bytes)):
        pipe = Pipeline.from_file(pipeline)
    else:
        pipe = Pipeline.from_data(pipeline, source="pipeline")
    from depthkit.registry import STAGES

    texts = []
    keywords: dict[str, str] = {}  # each --set text -> the keyword argument it came from, for messages
    for stage, value in overrides.items():
        if stage not in STAGES:
            import difflib

            close = difflib.get_close_matches(stage, [*COMPLETE_KEYWORDS, *STAGES], n=1)
            hint = f"; did you mean {close[0]!r}?" if close else ""
            raise UsageError(f"complete: unknown keyword argument {stage!r}{hint} (keywords: "
                             f"{', '.join(COMPLETE_KEYWORDS)}; a stage name overrides that stage: {', '.join(STAGES)})")
        if isinstance(value, dict):
            import json

            def plain(o: Any, stage: str = stage) -> Any:
                if isinstance(o, (np.generic, np.ndarray)):  # numpy scalars and arrays as Python numbers and lists
                    return o.tolist()
                raise UsageError(f"{stage}=: parameter values must be numbers, text, true/false, lists or mappings, "
                                 f"got {type(o).__name__}")

            for k, v in value.items():
                try:
                    texts.append(f"{stage}.{k}={json.dumps(v, default=plain)}")
                except ValueError:  # a list or dict that contains itself
                    raise UsageError(f"{stage}=: parameter {k!r} holds a value that contains itself") from None
                keywords[texts[-1]] = f"{stage}={{{k!r}: ...}}"
        elif isinstance(value, str):
            texts.append(f"{stage}={value}")
            keywords[texts[-1]] = f"{stage}={value!r}"
        else:
            raise UsageError(f"{stage}=: expected a plugin name (str) or a dict of parameters, got "
                             f"{type(value).__name__}")
    try:
        pipe.apply_overrides(texts)
    except UsageError as err:  # the keyword arguments, not the command line's --set texts built from them
        message = str(err)
        for text, keyword in keywords.items():
            message = message.replace(f"--set {text!r}", keyword)
        raise UsageError(message) from None
    return pipe


def check_api_scales(sparse: Any, sparse_scale: float | str | None, gt: Any, gt_scale: float | str | None,
                     origin: str = "") -> None:
    """UsageError for a depth scale given with a `sparse` / `gt` it does not apply to (an array, a point list, a float
    .npy: metres): it was ignored. `origin`: where the scales came from, when not the keyword arguments."""
    from depthkit.io.frames import check_scales_apply

    try:
        for scale, arg, value, given in (("sparse_scale", "sparse", sparse, sparse_scale),
                                         ("gt_scale", "gt", gt, gt_scale)):
            if given is not None and value is not None and not isinstance(value, (str, Path)):
                raise UsageError(f"{scale}: only applies to a depth PNG file; {arg} is an array, whose values are read "
                                 f"as metres (divide it by the scale first), got {scale}={given!r}")  # was ignored
        check_scales_apply(sparse, sparse_scale, gt, gt_scale, flags=("sparse_scale", "gt_scale"))
    except UsageError as err:
        if not origin:
            raise
        raise UsageError(f"{err} ({origin})") from None


def pipeline_scales(pipe: Any, sparse: Any, sparse_scale: float | str | None, gt: Any,
                    gt_scale: float | str | None) -> tuple[float | str | None, float | str | None]:
    """`sparse_scale` and `gt_scale` of `complete`: the keyword, else the pipeline file's `inputs` (which `depthkit run`
    applies to its --sparse and --gt; `complete` ignored them: a TUM depth PNG read as millimetres)."""
    taken = {key: pipe.inputs.get(key) if given is None and value is not None else None
             for key, value, given in (("sparse_scale", sparse, sparse_scale), ("gt_scale", gt, gt_scale))}
    check_api_scales(sparse, taken["sparse_scale"], gt, taken["gt_scale"], origin=f"given in {pipe.source}'s inputs")
    return (sparse_scale if taken["sparse_scale"] is None else taken["sparse_scale"],
            gt_scale if taken["gt_scale"] is None else taken["gt_scale"])


#: The keyword arguments of `complete` other than stage overrides (named in the message for a mistyped one).
COMPLETE_KEYWORDS = ("pipeline", "gt", "labels", "sparse_scale", "gt_scale", "name", "noise", "seed", "progress",
                     "max_depth", "max_pixels")


@with_numpy_defaults
def complete(rgb: Any, sparse: Any, intrinsics: Any, pipeline: Any = "nyu", *, gt: Any = None, labels: Any = None,
             sparse_scale: float | str | None = None, gt_scale: float | str | None = None, name: str = "frame",
             noise: str | None = None, seed: int | None = None, progress: bool = False,
             max_depth: float | None = 1000.0, max_pixels: int | None = 4_000_000, **overrides: Any) -> Completion:
    """Complete one frame: dense metric depth (and per-object meshes) from RGB + sparse depth + a camera.

    - `rgb`: H×W×3 uint8 array or an image path; float 0..1, other integers 0..255, uint16, grey H×W,
      RGBA, torch tensors (channels last) and PIL images are accepted (see `as_rgb`);
    - `sparse`: H×W float array in metres (0 = no sample; an integer map, of no unit, is refused), an N×3
      `(u, v, depth)` array, or a path (depth PNG at `sparse_scale`, `.npy` metres, CSV/JSON points);
    - `intrinsics`: `Intrinsics`, an Open3D `PinholeCameraIntrinsic`, a 3×3 K (the size is taken
      from `rgb`; or pass `(K, (width, height))`), a dict, or a JSON path;
    - `pipeline`: a shipped name (`nyu`, `nyu-ednet`, `room`), a file, a `Pipeline` or a list of stages;
    - `overrides`: `STAGE="plugin"` swaps a plugin, `STAGE={"param": value}` sets parameters;
    - `gt`, `labels`: optional ground truth (metrics in `result.frame`) and reference labels (for `segment.labels`);
    - `noise`: `depthkit.noise` models applied to the samples first, seeded by `seed` (default 0; e.g.
      `"outliers:0.05"`; `parallax` needs `gt`), as `--noise` does; a `seed` without noise seeds nothing and is
      a UsageError, as `run --seed` without --noise is;
    - `max_depth` (metres) and `max_pixels`: as `--max-depth` and `--max-pixels`, a deeper sample or
      ground-truth value (a wrong unit, usually) and a larger image are refused before any work (None: no limit).

    Returns a `Completion` with `depth`, `confidence` (expected absolute error, metres), `labels`,
    `meshes` and `save(dir)`. A keyword that is
    neither an argument above nor a stage name is a UsageError (before any file is read).
    """
    if seed is not None and (isinstance(seed, bool) or not isinstance(seed, (int, np.integer))):
        raise UsageError(f"seed: expected an integer, got {seed!r}")
    if seed is not None and seed < 0:  # -1 was taken (--seed refuses it; numpy's generators take no negative seed)
        raise UsageError(f"seed: expected an integer ≥ 0, got {seed!r}")
    from depthkit.noise import parse_noise

    if seed is not None and not parse_noise(noise):  # seed=7 alone was taken and changed nothing
        raise UsageError(f"seed={seed!r}: seeds the noise models only, and no noise was given (the sparse samples "
                         "are used as given); drop seed, or pass noise='relative:0.05' (for example)")
    seed = 0 if seed is None else int(seed)
    if not isinstance(progress, (bool, np.bool_)):  # progress="no" is true: it printed every stage
        raise UsageError(f"progress: expected True or False, got {progress!r}")
    if not isinstance(name, str) or not name.strip():
        raise UsageError(f"name: expected the frame's name (a non-empty text), got {name!r}")
    check_api_scales(sparse, sparse_scale, gt, gt_scale)
    from depthkit.io.frames import check_gt_depth, warn_scale_disagreement
    from depthkit.io.paths import check_resolvable, import_native_without_cwd

    import_native_without_cwd()  # the current folder removed: Open3D's and torch's MKL would end the process
    for arg, value in (("rgb", rgb), ("sparse", sparse), ("intrinsics", intrinsics), ("gt", gt), ("labels", labels)):
        check_resolvable(value, arg)  # the current folder removed: not "rgb.png: RGB image file not found"
    pipe = as_pipeline(pipeline, overrides)
    sparse_scale, gt_scale = pipeline_scales(pipe, sparse, sparse_scale, gt, gt_scale)
    image = as_rgb(rgb, max_pixels)
    if image.ndim != 3:
        raise UsageError(f"rgb: expected an H×W×3 colour image or a path, got shape {image.shape}")
    h, w = image.shape[:2]
    lens: list = []  # a lens distortion the intrinsics file or dict gives: undone below, as `depthkit run` does
    k = as_intrinsics(intrinsics, (w, h), distortion=lens)
    subpixel: list = []  # the sub-pixel points of a point list, undistorted before rounding
    sp = as_sparse(sparse, (h, w), sparse_scale, max_depth, points=subpixel if lens else None)
    gt_arr = None
    if gt is not None:
        if isinstance(gt, (str, Path)):
            from depthkit.io.images import read_depth

            gt_arr = read_depth(gt, gt_scale, what="ground-truth depth", scale_flag="gt_scale")
        else:
            _required(gt, "gt", "an H×W depth map of metres or a file")
            try:
                gt_plain = plain_array(gt, "gt", "an H×W depth map of metres or a file", fill=0.0)
                if gt_plain.dtype == np.bool_:
                    raise UsageError("gt: expected an H×W depth map of metres or a file, got a boolean array")
                check_float_map(gt_plain, "gt", "gt_scale")
                gt64 = gt_plain.astype(np.float64)
            except (TypeError, ValueError):
                raise UsageError(f"gt: expected an H×W depth map of metres or a file, got "
                                 f"{type(gt).__name__}") from None
            _check_max_depth(gt64, "gt", max_depth)
            gt_arr = metres_float32(gt64, "gt")
        _check_max_depth(gt_arr, "gt", max_depth)
        check_gt_depth(gt_arr, str(gt) if isinstance(gt, (str, Path)) else "gt")  # was taken: no metrics, no word
    lab = None
    if labels is not None:
        if isinstance(labels, (str, Path)):
            from depthkit.io.images import read_labels

            lab = read_labels(labels)
        else:
            _required(labels, "labels", "an H×W integer label map or a PNG path")
            lab = plain_array(labels, "labels", "an H×W integer label map or a PNG path", fill=0)
            if lab.dtype == np.bool_:  # a mask: object 1 where True
                lab = lab.astype(np.int32)
        # named as the caller's argument, not the frame's field; a copy: a stage never writes into the caller's array
        lab = check_labels(lab, "labels", (h, w)).copy()
    undistorted = None
    if lens:
        from depthkit.io.frames import undistort_inputs

        source = str(intrinsics) if isinstance(intrinsics, (str, Path)) else "intrinsics"
        Frame(rgb=image, sparse=sp, intrinsics=k, gt=gt_arr, gt_labels=lab, name=name)  # sizes checked before remap
        image, sp, gt_arr, lab, undistorted = undistort_inputs(image, sp, gt_arr, lab, k, lens[0], source, "sparse",
                                                               points=subpixel[0] if subpixel else None)
    scale_ratio = None
    if gt_arr is not None:  # as `depthkit run` warns: metrics of a ground truth read at the wrong scale mean nothing
        paths = [str(v) if isinstance(v, (str, Path)) else None for v in (sparse, gt)]  # None: an array
        scale_ratio = warn_scale_disagreement(sp, gt_arr, paths[0], paths[1], sparse_scale, gt_scale,
                                              flags=("sparse_scale", "gt_scale"))
    if noise is not None:
        from depthkit.noise import apply_noise

        spec = parse_noise(noise)
        if spec:
            sp = apply_noise(sp, spec, seed=seed, gt=gt_arr, intrinsics=k)
            if not np.any(sp > 0):  # a parallax sensor that sees none of the sample pixels
                raise DataError(f"noise={spec.text!r}: no sample is left")
    frame = Frame(rgb=image, sparse=sp, intrinsics=k, gt=gt_arr, gt_labels=lab, name=name)
    if undistorted is not None:
        frame.log["undistorted"] = undistorted
    from depthkit.io.frames import note_original_size

    note_original_size(frame.log, pipe.inputs.get("original_size"), (w, h))  # as `depthkit run` reads it
    if scale_ratio is not None:
        frame.log["scale_disagreement"] = round(scale_ratio, 4)
    if noise is not None and parse_noise(noise):
        frame.aux["sampling"] = {"sampler": "dataset", "samples": None, "seed": seed,
                                 "noise": parse_noise(noise).text}
    try:
        pipe.run(frame, progress=bool(progress))
    except UsageError as err:  # a stage's line that names the command line's --labels: the keyword here
        worded = api_wording(str(err))
        if worded == str(err):
            raise
        raise UsageError(worded) from None
    from depthkit.io.outfolder import physical
    from depthkit.pipeline import stage_files

    files = [str(v) for v in (rgb, sparse, intrinsics, gt, labels, pipe.source) if isinstance(v, (str, Path))]
    files += [path for _, _, path in stage_files(pipe.resolved_data(), frame.name)]  # a prediction, a checkpoint
    # absolute now: after an os.chdir a relative input named another folder, and save(its folder, overwrite=True)
    # replaced the inputs
    return Completion(frame, pipe, inputs=[str(physical(f)) for f in files if Path(f).is_file()])
