"""The `Frame`: everything one image carries through the stages.

Fields (H×W is the image size, depths in metres, 0 = no value):

| field             | type                                  | written by          |
|-------------------|---------------------------------------|---------------------|
| `rgb`             | H×W×3 uint8                           | input               |
| `sparse`          | H×W float32, 0 = no sample            | input               |
| `intrinsics`      | `Intrinsics`                          | input               |
| `gt`              | H×W float32 ground truth (optional)   | input               |
| `gt_labels`       | H×W int32 reference labels (optional) | input (datasets)    |
| `sample_weight`   | H×W float32 sample reliability, 0..1  | predict (robust)    |
| `labels`          | H×W int32, 0 = no object              | segment             |
| `label_names`     | {label id: class name}                | segment             |
| `edges`           | H×W bool semantic edges               | edge                |
| `depth_pred`      | H×W float32 dense prediction          | predict             |
| `confidence`      | H×W float32 expected abs. error, m    | pipeline (end)      |
| `clouds`          | {object id: o3d PointCloud}           | project             |
| `meshes`          | {object id: o3d TriangleMesh}         | triangulate         |
| `meshes_deformed` | {object id: o3d TriangleMesh}         | deform              |
| `depth`           | H×W float32 final depth               | rasterize           |
| `object_ids`      | H×W int32 object hit per pixel, 0 none| rasterize           |

`aux` holds what plugins pass along that has no field of its own (for example
each object's pixel indices or its sample anchors); `log` holds timing and
statistics that end up in `metrics.json`.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from depthkit.camera import Intrinsics
from depthkit.errors import DataError, UsageError

#: Names a plugin may list in `requires` / `provides`.
FRAME_FIELDS: tuple[str, ...] = (
    "rgb", "sparse", "intrinsics", "gt", "gt_labels", "labels", "label_names", "edges", "sample_weight",
    "depth_pred", "confidence", "clouds", "meshes", "meshes_deformed", "depth", "object_ids",
)


def check_depth(array: Any, field_name: str, shape: tuple[int, int] | None = None,
                allow_zero: bool = True) -> np.ndarray:
    """Validate a depth map (metres): 2-D, finite, non-negative; returns float32 H×W.

    >>> check_depth(np.ones((2, 3)), "sparse").dtype
    dtype('float32')
    """
    a = np.asarray(array)
    if a.ndim != 2:
        raise DataError(f"{field_name}: expected an H×W depth map, got shape {a.shape}")
    if not np.issubdtype(a.dtype, np.number) or np.issubdtype(a.dtype, np.complexfloating):
        raise DataError(f"{field_name}: expected numeric depth, got dtype {a.dtype}")
    if shape is not None and a.shape != tuple(shape):
        raise DataError(f"{field_name}: size {a.shape[1]}x{a.shape[0]} does not match the image size "
                        f"{shape[1]}x{shape[0]}")
    a = a.astype(np.float32, copy=False)
    if not np.all(np.isfinite(a)):
        raise DataError(f"{field_name}: contains {int(np.count_nonzero(~np.isfinite(a)))} NaN or infinite value(s)")
    if np.any(a < 0):
        raise DataError(f"{field_name}: contains {int(np.count_nonzero(a < 0))} negative depth value(s)")
    if not allow_zero and np.any(a == 0):
        raise DataError(f"{field_name}: contains zero (invalid) depth where a value is required")
    return a


def check_float_depth(values: np.ndarray, name: str, other_way: str = "") -> None:
    """DataError for an H×W depth map of integers: its unit is unknown (a uint16 sensor map is millimetres or
    1/5000 m), and depth maps are read as metres, so 600 mm became 600 m without a word. `other_way`: more of the
    line (", or ...")."""
    if values.dtype.kind in "iu":
        raise DataError(f"{name}: an H×W map of integers ({values.dtype}) has no unit, and array values are read "
                        f"as metres; pass it as float metres (e.g. {name} / 1000.0 for millimetres){other_way}")


def check_rgb(array: Any, field_name: str = "rgb") -> np.ndarray:
    """Validate an RGB image: H×W×3 uint8."""
    a = np.asarray(array)
    if a.ndim != 3 or a.shape[2] != 3:
        raise DataError(f"{field_name}: expected an H×W×3 colour image, got shape {a.shape}")
    if a.dtype != np.uint8:
        raise DataError(f"{field_name}: expected uint8 colour values, got dtype {a.dtype}")
    return a


def check_labels(array: Any, field_name: str, shape: tuple[int, int]) -> np.ndarray:
    """Validate a label image: H×W integers ≥ 0; returns int32."""
    a = np.asarray(array)
    if a.ndim != 2:
        raise DataError(f"{field_name}: expected an H×W label image, got shape {a.shape}")
    if not np.issubdtype(a.dtype, np.integer):
        raise DataError(f"{field_name}: expected integer labels, got dtype {a.dtype}")
    if a.shape != tuple(shape):
        raise DataError(f"{field_name}: size {a.shape[1]}x{a.shape[0]} does not match the image size "
                        f"{shape[1]}x{shape[0]}")
    if a.size and a.min() < 0:
        raise DataError(f"{field_name}: labels must be ≥ 0 (0 = no object)")
    if a.size and int(a.max()) > np.iinfo(np.int32).max:  # int64/uint64 ids would wrap round in int32
        raise DataError(f"{field_name}: label {int(a.max())} is above {np.iinfo(np.int32).max} (labels are int32 "
                        "object ids)")
    return a.astype(np.int32, copy=False)


@dataclass(eq=False)  # identity: the generated == compared arrays, a ValueError for two frames
class Frame:
    """One RGB image with its sparse depth and everything the stages derive from it."""

    rgb: np.ndarray
    sparse: np.ndarray
    intrinsics: Intrinsics
    gt: np.ndarray | None = None
    gt_labels: np.ndarray | None = None
    name: str = "frame"
    labels: np.ndarray | None = None
    label_names: dict[int, str] = field(default_factory=dict)
    edges: np.ndarray | None = None
    sample_weight: np.ndarray | None = None
    depth_pred: np.ndarray | None = None
    confidence: np.ndarray | None = None
    clouds: dict[int, Any] = field(default_factory=dict)
    meshes: dict[int, Any] = field(default_factory=dict)
    meshes_deformed: dict[int, Any] = field(default_factory=dict)
    depth: np.ndarray | None = None
    object_ids: np.ndarray | None = None
    aux: dict[str, Any] = field(default_factory=dict)
    log: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.rgb = check_rgb(self.rgb)
        shape = self.rgb.shape[:2]
        if not isinstance(self.intrinsics, Intrinsics):
            raise DataError("intrinsics: expected a depthkit.camera.Intrinsics")
        if (self.intrinsics.height, self.intrinsics.width) != shape:
            raise DataError(
                f"intrinsics: image size {self.intrinsics.width}x{self.intrinsics.height} does not match "
                f"the RGB image {shape[1]}x{shape[0]}"
            )
        for name in ("sparse", "gt"):  # read as metres: 600 (a uint16 millimetre map) was 600 m without a word
            if getattr(self, name) is not None:
                check_float_depth(np.asarray(getattr(self, name)), name)
        self.sparse = check_depth(self.sparse, "sparse", shape)
        if not np.any(self.sparse > 0):
            raise DataError("sparse: no depth samples (every pixel is 0)")
        if self.gt is not None:
            self.gt = check_depth(self.gt, "gt", shape)
        if self.gt_labels is not None:
            self.gt_labels = check_labels(self.gt_labels, "gt_labels", shape)
        if self.labels is not None:
            self.labels = check_labels(self.labels, "labels", shape)

    @property
    def shape(self) -> tuple[int, int]:
        """(height, width) in pixels."""
        return self.rgb.shape[0], self.rgb.shape[1]

    @property
    def sample_pixels(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(u, v, depth) of the sparse samples, each N-long, in row-major pixel order."""
        v, u = np.nonzero(self.sparse > 0)
        return u, v, self.sparse[v, u]

    @property
    def trusted_pixels(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(u, v, depth) of the samples whose `sample_weight` is ≥ 0.5 (all samples when none is set)."""
        u, v, z = self.sample_pixels
        if self.sample_weight is None:
            return u, v, z
        keep = self.sample_weight[v, u] >= 0.5
        return u[keep], v[keep], z[keep]

    @property
    def trusted_sparse(self) -> np.ndarray:
        """H×W float32: `sparse` with the untrusted samples (`sample_weight` < 0.5) set to 0."""
        if self.sample_weight is None:
            return self.sparse
        return np.where(self.sample_weight >= 0.5, self.sparse, 0.0).astype(np.float32)

    def set_sample_weight(self, weight: np.ndarray) -> None:
        """Store per-sample reliabilities (H×W in [0, 1]; only sample pixels count) after checking them."""
        w = np.asarray(weight, dtype=np.float32)
        if w.shape != self.shape:
            raise DataError(f"sample_weight: size {w.shape[1]}x{w.shape[0]} does not match the image size "
                            f"{self.shape[1]}x{self.shape[0]}")
        if not np.all(np.isfinite(w)) or w.min() < 0 or w.max() > 1:
            raise DataError("sample_weight: expected values in [0, 1]")
        self.sample_weight = np.where(self.sparse > 0, w, 0.0).astype(np.float32)

    def set_confidence(self, expected_error: np.ndarray) -> None:
        """Store the per-pixel expected absolute error (H×W metres, finite, ≥ 0) of the prediction."""
        self.confidence = check_depth(expected_error, "confidence", self.shape)

    def has(self, name: str) -> bool:
        """True when field `name` holds a value (a non-empty dict for the mesh fields)."""
        if not isinstance(name, str):
            raise UsageError(f"field: expected a frame field name (text) such as 'depth_pred', got {name!r}")
        value = getattr(self, name, None)
        if isinstance(value, dict):
            return len(value) > 0
        return value is not None

    def available(self) -> set[str]:
        """Names of the fields that currently hold a value."""
        return {name for name in FRAME_FIELDS if self.has(name)} | {"rgb", "sparse", "intrinsics"}

    def result_depth(self) -> np.ndarray | None:
        """The most finished depth map: `depth`, else `depth_pred`."""
        return self.depth if self.depth is not None else self.depth_pred

    def set_depth_pred(self, depth: np.ndarray) -> None:
        """Store a prediction after checking it (H×W, finite, ≥ 0)."""
        self.depth_pred = check_depth(depth, "depth_pred", self.shape)

    def set_labels(self, labels: np.ndarray, names: dict[int, str] | None = None) -> None:
        """Store a segmentation after checking it (H×W integers, 0 = no object)."""
        self.labels = check_labels(labels, "labels", self.shape)
        self.label_names = dict(names or {})


#: Fields a stage that declares it provides them must leave holding a value.
REQUIRED_OUTPUTS: frozenset[str] = frozenset({"labels", "edges", "depth_pred", "depth", "rgb", "sparse",
                                              "intrinsics"})
_DEPTH_OUTPUTS = ("depth_pred", "depth", "confidence")
_MESH_OUTPUTS = ("clouds", "meshes", "meshes_deformed")


def check_outputs(frame: Frame, fields: tuple[str, ...]) -> None:
    """After a stage ran: each field it declares in `provides` holds a valid value, so a plugin's garbage (NaN or
    negative depth, a map of the wrong size or dtype, an all-zero prediction, float labels) is one line naming the
    field here, not a crash or a silent garbage map later; so are a mesh or cloud with no vertices, NaN vertices or
    triangles past its vertices. Lists and torch tensors become arrays, depth maps float32 (a read-only one copied)
    and boolean masks int32 labels. Raises `DataError` naming the field.
    """
    shape = frame.shape
    with_names = ("label_names",) if "labels" in fields and "label_names" not in fields else ()  # set_labels writes it
    for name in (*fields, *with_names):
        value = getattr(frame, name, None)
        if value is None:
            if name in REQUIRED_OUTPUTS:
                raise DataError(f"{name}: not written, though the stage declares that it provides it")
            continue
        if name in _DEPTH_OUTPUTS:
            if isinstance(value, (list, tuple)):
                value = np.asarray(value, dtype=np.float32)
            a = check_depth(_plain(value, name), name, shape)  # float32, as the table above promises
            setattr(frame, name, a if a.flags.writeable else a.copy())  # a read-only map broke in-place writers
            if name != "confidence" and not np.any(a > 0):
                raise DataError(f"{name}: every pixel is 0 (no depth anywhere)")
        elif name in ("labels", "object_ids", "gt_labels"):
            a = _plain(value, name)
            if a.dtype == np.bool_:
                a = a.astype(np.int32)
            setattr(frame, name, check_labels(a, name, shape))
        elif name in ("edges", "sample_weight"):
            a = _plain(value, name)
            if a.ndim != 2 or a.shape != shape:
                raise DataError(f"{name}: expected an H×W map of the image size {shape[1]}x{shape[0]}, got shape "
                                f"{a.shape}")
            if not (a.dtype == np.bool_ or np.issubdtype(a.dtype, np.integer) or np.issubdtype(a.dtype, np.floating)):
                raise DataError(f"{name}: expected a boolean or numeric map, got dtype {a.dtype}")
            if name == "sample_weight":
                frame.set_sample_weight(a)
            else:
                frame.edges = a
        elif name == "label_names":
            if not isinstance(value, dict) or not all(
                    isinstance(k, (int, np.integer)) and not isinstance(k, bool) and isinstance(v, str)
                    for k, v in value.items()):
                raise DataError(f"label_names: expected a mapping of label id (int) to class name (text), got "
                                f"{type(value).__name__}")
        elif name in _MESH_OUTPUTS:
            _check_geometries(name, value)
        else:
            _check_input_output(frame, name, value)


def _check_input_output(frame: Frame, name: str, value: Any) -> None:
    """A stage that provides one of the inputs (`rgb`, `sparse`, `gt`, `intrinsics`): the same checks as the input
    (a float or resized `rgb`, or `intrinsics` None, were internal errors in the next stage; NaN `sparse` and
    negative `gt` were taken)."""
    size = frame.sparse.shape if name == "rgb" else frame.shape
    if name == "rgb":
        a = check_rgb(_plain(value, name), name)
        if a.shape[:2] != size:
            raise DataError(f"rgb: size {a.shape[1]}x{a.shape[0]} does not match the frame size {size[1]}x{size[0]}")
        frame.rgb = a
    elif name in ("sparse", "gt"):
        a = check_depth(_plain(value, name), name, size)
        setattr(frame, name, a if a.flags.writeable else a.copy())
    elif name == "intrinsics":
        if not isinstance(value, Intrinsics):
            raise DataError(f"intrinsics: expected a depthkit.camera.Intrinsics, got {type(value).__name__}")
        if (value.height, value.width) != size:
            raise DataError(f"intrinsics: size {value.width}x{value.height} does not match the image size "
                            f"{size[1]}x{size[0]}")


def _plain(value: Any, name: str) -> np.ndarray:
    """A stage's output map as a plain ndarray: a torch tensor detached (with grad or not), a masked array's masked
    pixels 0 (no value), a subclass such as np.matrix or a memory map as its base ndarray (copied when it is read-only
    and not float32 already, by the checks)."""
    from depthkit.arrays import plain_array

    a = plain_array(value, name, "an H×W map of the image size", fill=0)
    return np.asarray(a)


class FieldSnapshot:
    """What a stage must leave as it found it: every field it does not provide (`provides`), taken before its run.

    `check` after the run raises `DataError` for a field the stage replaced (a NaN `depth` written by a predict
    plugin that declares only `depth_pred` was the result, unchecked) or changed in place (the caller's arrays, and
    what the next stage reads). `label_names` goes with `labels` (`Frame.set_labels` writes both).
    """

    def __init__(self, frame: Frame, provides: tuple[str, ...]) -> None:
        free = set(provides) | ({"label_names"} if "labels" in provides else set())
        self.values: dict[str, Any] = {}
        self.copies: dict[str, Any] = {}
        for name in FRAME_FIELDS:
            if name in free:
                continue
            value = getattr(frame, name)
            self.values[name] = value
            if isinstance(value, np.ndarray):
                self.copies[name] = value.copy()
            elif isinstance(value, dict):
                self.copies[name] = _dict_print(value)

    def changed(self, frame: Frame) -> str:
        """'wrote NAME' / 'changed NAME in place' for the first field the stage replaced or changed, '' for none."""
        for name, value in self.values.items():
            now = getattr(frame, name)
            if now is not value:
                return f"wrote {name}"
            copy = self.copies.get(name)
            if copy is None:
                continue
            same = (np.array_equal(now, copy, equal_nan=now.dtype.kind in "fc") if isinstance(now, np.ndarray)
                    else _same_prints(_dict_print(now), copy))
            if not same:
                return f"changed {name} in place"
        return ""

    def check(self, frame: Frame) -> None:
        what = self.changed(frame)
        if what:
            raise DataError(f"{what}, which it does not declare in `provides`; a stage leaves the fields it does not "
                            "provide as they are")


def _dict_print(value: dict) -> list[tuple[Any, int, list[np.ndarray]]]:
    """Each entry's key, identity and, for an Open3D mesh or cloud, a copy of its points and triangles: a deform
    plugin that moved the `meshes` it read in place went unnoticed."""
    return [(k, id(v), [np.asarray(getattr(v, a)).copy() for a in ("vertices", "triangles", "points") if hasattr(v, a)])
            for k, v in value.items()]


def _same_prints(now: list[tuple[Any, int, list[np.ndarray]]], before: list[tuple[Any, int, list[np.ndarray]]]) -> bool:
    """True where `_dict_print` of a mapping is as it was: the same keys and objects, their points unmoved."""
    if [(k, i, len(a)) for k, i, a in now] != [(k, i, len(a)) for k, i, a in before]:
        return False
    pairs = [(x, y) for (_, _, arrays), (_, _, was) in zip(now, before, strict=True)
             for x, y in zip(arrays, was, strict=True)]
    return all(np.array_equal(x, y, equal_nan=True) for x, y in pairs)


def _check_placement(name: str, key: Any, geometry: Any, points: np.ndarray) -> None:
    """A DataError for an object wholly behind the camera (z ≤ 0 everywhere: every ray missed it, and its PLY lay
    behind the camera, exit 0) or coloured outside 0..1 (Open3D clamped the PLY's colours with a warning per
    file, or wrote NaN as 0)."""
    noun = "points" if name == "clouds" else "vertices"
    if np.all(points[:, 2] <= 0):
        raise DataError(f"{name}: object {key} lies wholly behind the camera (z ≤ 0 at all {len(points)} {noun}); "
                        "depthkit's camera frame is x right, y down, z forward (an OpenGL-style geometry looks "
                        "down −z: flip its y and z)")
    colours = np.asarray(geometry.colors if name == "clouds" else geometry.vertex_colors)
    if len(colours):
        with np.errstate(invalid="ignore"):
            bad = int(np.count_nonzero(~np.all((colours >= 0) & (colours <= 1), axis=1)))
        if bad:
            raise DataError(f"{name}: object {key} has colours outside 0..1 (or NaN) at {bad} of its {len(points)} "
                            f"{noun}; Open3D colours are floats from 0 to 1 (divide 8-bit colours by 255)")


def _check_geometries(name: str, value: Any) -> None:
    """`clouds` / `meshes` / `meshes_deformed`: a mapping of object id (int) to an Open3D point cloud / mesh."""
    kind = "PointCloud" if name == "clouds" else "TriangleMesh"
    if not isinstance(value, dict) or not all(isinstance(k, (int, np.integer)) and not isinstance(k, bool)
                                              for k in value):
        raise DataError(f"{name}: expected a mapping of object id (int) to an Open3D {kind}, got "
                        f"{type(value).__name__}")
    if not value:
        return
    worst = min(value) if min(value) < 0 else max(value)
    if worst < 0 or worst > np.iinfo(np.int32).max:  # -1 was blamed on rasterize (object_ids), 2**40 wrapped round
        raise DataError(f"{name}: object id {int(worst)} is outside 0..{np.iinfo(np.int32).max} (object ids are "
                        "int32 labels)")
    import open3d as o3d

    expected = o3d.geometry.PointCloud if name == "clouds" else o3d.geometry.TriangleMesh
    for key, geometry in value.items():
        if not isinstance(geometry, expected):
            raise DataError(f"{name}: object {key} is a {type(geometry).__name__}, expected an Open3D {kind}")
        points = np.asarray(geometry.points if name == "clouds" else geometry.vertices)
        if not len(points):
            raise DataError(f"{name}: object {key} has no {'points' if name == 'clouds' else 'vertices'} (leave an "
                            "object out rather than give it an empty one)")
        if not np.all(np.isfinite(points)):
            bad = int(np.count_nonzero(~np.isfinite(points).all(axis=1)))
            raise DataError(f"{name}: object {key} has NaN or infinite coordinates at {bad} of its {len(points)} "
                            f"{'points' if name == 'clouds' else 'vertices'}")
        _check_placement(name, key, geometry, points)
        if name != "clouds" and len(geometry.triangles):
            tri = np.asarray(geometry.triangles)
            worst = int(tri.min()) if tri.min() < 0 else int(tri.max())
            if worst < 0 or worst >= len(points):
                raise DataError(f"{name}: object {key} has a triangle indexing vertex {worst}, outside its "
                                f"{len(points)} vertices")
