"""Property tests of the readers: random bytes and random structures give a valid result or one
one-line `UsageError`/`DataError`, never another exception (points CSV/JSON, intrinsics JSON,
depth PNG/NPY, pipeline YAML)."""
from __future__ import annotations

import json
import math
import tempfile
from pathlib import Path

import numpy as np
import pytest
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from depthkit.camera import Intrinsics
from depthkit.errors import DepthkitError
from depthkit.io.images import read_depth
from depthkit.io.points import read_points, read_sparse
from depthkit.pipeline import Pipeline

SETTINGS = settings(max_examples=120, deadline=None, suppress_health_check=[HealthCheck.too_slow], derandomize=True)
SHAPE = (6, 8)

numbers = st.one_of(st.integers(-10**6, 10**6), st.integers(), st.floats(allow_nan=True, allow_infinity=True))
scalars = st.one_of(st.none(), st.booleans(), numbers, st.text(max_size=8))
json_values = st.recursive(scalars,
                           lambda inner: (st.lists(inner, max_size=5)
                                          | st.dictionaries(st.text(max_size=6), inner, max_size=5)),
                           max_leaves=20)


def attempt(fn, *args, **kwargs):
    """Call a reader: a result, or a one-line depthkit error; anything else fails the test."""
    try:
        return fn(*args, **kwargs)
    except DepthkitError as err:
        msg = str(err)
        assert msg and "\n" not in msg and "Traceback" not in msg, repr(msg)
        return None


def write(name: str, data: bytes | str) -> Path:
    folder = Path(tempfile.mkdtemp(prefix="dk-prop-"))
    path = folder / name
    path.write_bytes(data.encode("utf-8", "surrogatepass") if isinstance(data, str) else data)
    return path


def check_sparse(result) -> None:
    if result is not None:
        assert result.shape == SHAPE and result.dtype == np.float32
        assert np.all(np.isfinite(result)) and np.all(result >= 0) and np.any(result > 0)


# -- points: CSV ---------------------------------------------------------------------------
cell = st.one_of(numbers.map(str),
                 st.sampled_from(["u", "v", "depth", "nan", "inf", "-0", "1e999", "", " ", '"', "#", "\x00",
                                   "\ufeff", "3,4", "2.5"]), st.text(max_size=5))
csv_text = st.lists(st.lists(cell, max_size=5).map(",".join), max_size=8).map("\n".join)


@SETTINGS
@given(st.one_of(st.binary(max_size=300), csv_text.map(lambda t: t.encode("utf-8", "surrogatepass"))),
       st.sampled_from([".csv", ".txt"]))
def test_points_csv(data: bytes, suffix: str) -> None:
    path = write("p" + suffix, data)
    pts = attempt(read_points, path)
    if pts is not None:
        assert pts.ndim == 2 and pts.shape[1] == 3
    check_sparse(attempt(read_sparse, path, SHAPE, max_depth=1000.0))


# -- points: JSON --------------------------------------------------------------------------
triples = st.lists(st.lists(numbers, min_size=3, max_size=3), max_size=6)
point_dicts = st.lists(st.fixed_dictionaries({"u": numbers, "v": numbers}, optional={"depth": scalars, "z": numbers}),
                       max_size=5)
json_points = st.one_of(json_values, triples, point_dicts, triples.map(lambda p: {"points": p}),
                        point_dicts.map(lambda p: {"points": p}))


@SETTINGS
@given(st.one_of(json_points.map(json.dumps), st.binary(max_size=200)))
def test_points_json(data) -> None:
    path = write("p.json", data)
    check_sparse(attempt(read_sparse, path, SHAPE, max_depth=1000.0))


# -- intrinsics JSON -----------------------------------------------------------------------
k_values = st.one_of(scalars, st.floats(0, 100), st.integers(0, 20))
k_dicts = st.one_of(
    st.fixed_dictionaries({}, optional={k: k_values for k in ("fx", "fy", "cx", "cy", "width", "height")}),
    st.fixed_dictionaries({"intrinsic_matrix": st.one_of(st.lists(k_values, min_size=9, max_size=9), json_values),
                           "width": k_values, "height": k_values}),
    json_values,
)


@SETTINGS
@given(st.one_of(k_dicts.map(json.dumps), st.binary(max_size=200)))
def test_intrinsics_json(data) -> None:
    k = attempt(Intrinsics.from_json, write("k.json", data))
    if k is not None:
        assert k.fx > 0 and k.fy > 0 and k.width > 0 and k.height > 0
        assert 0 <= k.cx <= k.width and 0 <= k.cy <= k.height and all(map(math.isfinite, (k.fx, k.fy, k.cx, k.cy)))


# -- depth PNG / NPY -----------------------------------------------------------------------
scales = st.one_of(st.none(), st.sampled_from(["nyu", "tum", "kitti", "mm", "x", "", "nan", "-1", "0"]),
                   st.floats(allow_nan=True, allow_infinity=True), st.integers(-5, 10**6))


@st.composite
def png_bytes(draw) -> bytes:
    import cv2

    dtype = draw(st.sampled_from([np.uint8, np.uint16]))
    shape = draw(st.tuples(st.integers(1, 5), st.integers(1, 5)))
    channels = draw(st.sampled_from([None, 3, 4]))
    full = shape if channels is None else (*shape, channels)
    arr = np.asarray(draw(st.lists(st.integers(0, np.iinfo(dtype).max), min_size=int(np.prod(full)),
                                   max_size=int(np.prod(full)))), dtype=dtype).reshape(full)
    ok, buf = cv2.imencode(".png", arr)
    data = buf.tobytes()
    cut = draw(st.one_of(st.none(), st.integers(0, len(data))))
    return data if cut is None else data[:cut]


@SETTINGS
@given(st.one_of(png_bytes(), st.binary(max_size=200)), scales, st.sampled_from([None, 1.0, 1000.0]))
def test_depth_png(data: bytes, scale, max_depth) -> None:
    d = attempt(read_depth, write("d.png", data), scale, max_depth=max_depth)
    if d is not None:
        assert d.ndim == 2 and d.dtype == np.float32 and np.all(d >= 0)
        if max_depth is not None:
            assert np.all(d <= max_depth)


@st.composite
def npy_bytes(draw) -> bytes:
    import io

    dtype = draw(st.sampled_from(["f2", "f4", "f8", "i1", "i2", "i4", "i8", "u1", "u2", "u8", "?", "c8", "U3"]))
    shape = draw(st.lists(st.integers(0, 4), max_size=3).map(tuple))
    n = int(np.prod(shape)) if shape else 1
    raw = draw(st.binary(min_size=n * np.dtype(dtype).itemsize, max_size=n * np.dtype(dtype).itemsize))
    arr = np.frombuffer(raw, dtype=dtype).reshape(shape) if n else np.zeros(shape, dtype)
    buf = io.BytesIO()
    np.save(buf, arr)
    data = buf.getvalue()
    cut = draw(st.one_of(st.none(), st.integers(0, len(data))))
    return data if cut is None else data[:cut]


@SETTINGS
@given(st.one_of(npy_bytes(), st.binary(max_size=200)), scales, st.sampled_from([None, 1000.0]))
def test_depth_npy(data: bytes, scale, max_depth) -> None:
    d = attempt(read_depth, write("d.npy", data), scale, max_depth=max_depth)
    if d is not None:
        assert d.ndim == 2 and d.dtype == np.float32 and np.all(np.isfinite(d)) and np.all(d >= 0)


# -- pipeline YAML -------------------------------------------------------------------------
names = st.sampled_from(["segment", "edge", "predict", "project", "triangulate", "deform", "rasterize", "linear",
                         "guided", "labels", "canny", "felzenszwalb", "smd", "grid", "pinhole", "raycast", "nope",
                         "predict.linear", ""])
param_names = st.sampled_from(["spacing", "scale", "iterations", "path", "x", "sigma"])
stage_entries = st.fixed_dictionaries({}, optional={"stage": names, "plugin": names, "type": names,
                                                   "params": st.dictionaries(param_names, scalars, max_size=3)})
pipelines = st.one_of(st.lists(stage_entries, max_size=4),
                      st.fixed_dictionaries({"stages": st.lists(stage_entries, max_size=3)},
                                           optional={"inputs": json_values, "name": scalars}),
                      json_values)


def _yaml(data) -> str:
    return yaml.safe_dump(data, allow_unicode=True)


@SETTINGS
@given(st.one_of(pipelines.map(_yaml), st.binary(max_size=200), st.text(max_size=80)),
       st.sampled_from([".yaml", ".json"]))
def test_pipeline_file(data, suffix: str) -> None:
    path = write("p" + suffix, data)
    pipe = attempt(Pipeline.from_file, path)
    if pipe is not None:
        plugins = attempt(pipe.build, {"rgb", "sparse", "intrinsics", "gt", "gt_labels"})
        if plugins is not None:
            assert len(plugins) == len(pipe.stages) and attempt(pipe.resolved_data) is not None


@pytest.mark.parametrize("text", ["\ufeff- {stage: predict, plugin: linear}\n", "- {type: predict.linear}\n"])
def test_pipeline_with_and_without_bom(text: str) -> None:
    assert len(Pipeline.from_file(write("p.yaml", text)).build()) == 1
