"""Hostile third-party plugins (defined here, so their module is not depthkit's) that break the stage contract.

Before: a torch tensor with grad as a prediction was an internal error (torch's "Can't call numpy() on Tensor that
requires grad"); a float64/float16/int map, an np.matrix or a masked array stayed in the frame as written (the
matrix and the masked array then crashed `save`); a mesh with NaN vertices was written to the PLYs with exit 0, one
whose triangles index past its vertices was an IndexError in rasterize, an empty one failed half way through `save`;
a predict plugin that also wrote an undeclared NaN `depth` had it exported as the result, exit 0; one that changed
`rgb`, `sparse`, `gt` or `gt_labels` in place went unnoticed (`gt_labels` was the caller's own `labels` array);
`np.seterr(all='raise')` stayed set for every later stage and frame, `os.chdir` moved the process; a plugin's print
went into `batch`'s stdout; GeneratorExit, a bare BaseException and an exception whose `str()` raises were internal
errors; a 1 MB message was a 1 MB line.
"""
from __future__ import annotations

import csv
import os

import numpy as np
import open3d as o3d
import pytest
import torch
from cli_result import one_line
from click.testing import CliRunner
from tiny_inputs import write_gradient_frames

import depthkit
from depthkit.camera import Intrinsics
from depthkit.cli.main import main
from depthkit.errors import DataError
from depthkit.plugin import Plugin
from depthkit.registry import REGISTRIES

H, W = 12, 16
K = Intrinsics(20.0, 20.0, 7.5, 5.5, W, H)
_V, _U = np.mgrid[0:H, 0:W]
GT = (2.0 + 0.02 * _U + 0.01 * _V).astype(np.float32)
RGB = np.dstack([_U * 8, _V * 10, np.full_like(_U, 90)]).astype(np.uint8)
SP = np.zeros((H, W), np.float32)
SP[::3, ::4] = GT[::3, ::4]
MESH_TAIL = [{"stage": "project", "plugin": "pinhole"}, {"stage": "triangulate", "plugin": "grid"},
             {"stage": "deform", "plugin": "none"}, {"stage": "rasterize", "plugin": "raycast"}]


@pytest.fixture
def plugin():
    """`plugin(stage, run, provides, requires=())`: a third-party plugin named `mine`, registered for the test."""
    made = []

    def make(stage: str, run, provides: tuple[str, ...], requires: tuple[str, ...] = ()) -> str:
        cls = type("Mine", (Plugin,), {"name": "mine", "provides": provides, "requires": requires,
                                       "run": lambda self, f: run(f), "__module__": __name__})
        made.append(REGISTRIES[stage].register(cls))
        return "mine"

    yield make
    for cls in made:
        REGISTRIES[cls.stage]._plugins.pop(cls.name)


def complete(stages, **kw):
    return depthkit.complete(RGB, SP, K, stages, **kw)


def refused(stages, *needles, **kw) -> str:
    with pytest.raises(DataError) as info:
        complete(stages, **kw)
    for needle in needles:
        assert needle in str(info.value), (needle, str(info.value))
    return str(info.value)


def predicts(value):
    return lambda f: setattr(f, "depth_pred", value() if callable(value) else value)


# -- a prediction of the wrong kind ---------------------------------------------------------------------------------
def _mmap_of_a_deleted_file(tmp_path):
    np.save(tmp_path / "m.npy", np.full((H, W), 2.0, np.float32))
    a = np.load(tmp_path / "m.npy", mmap_mode="r")
    (tmp_path / "m.npy").unlink()
    return a


def _read_only():
    a = np.full((H, W), 2.0, np.float32)
    a.flags.writeable = False
    return a


ACCEPTED = {  # name -> a prediction of 2 m everywhere, as a plugin may return it
    "float16": lambda _: np.full((H, W), 2.0, np.float16), "int64": lambda _: np.full((H, W), 2, np.int64),
    "float64": lambda _: np.full((H, W), 2.0), "list": lambda _: np.full((H, W), 2.0).tolist(),
    "tensor": lambda _: torch.full((H, W), 2.0), "tensor-grad": lambda _: torch.full((H, W), 2.0, requires_grad=True),
    "read-only": lambda _: _read_only(), "non-contiguous": lambda _: np.full((W, H), 2.0, np.float32).T,
    "matrix": lambda _: np.asmatrix(np.full((H, W), 2.0)), "deleted-mmap": _mmap_of_a_deleted_file,
}


@pytest.mark.filterwarnings("ignore:the matrix subclass:PendingDeprecationWarning")
@pytest.mark.parametrize("kind", list(ACCEPTED))
def test_a_prediction_of_another_dtype_or_array_kind_is_stored_as_plain_float32(plugin, tmp_path, kind) -> None:
    value = ACCEPTED[kind](tmp_path)
    r = complete([{"stage": "predict", "plugin": plugin("predict", predicts(value), ("depth_pred",))}, *MESH_TAIL])
    pred = r.frame.depth_pred
    assert type(pred) is np.ndarray and pred.dtype == np.float32 and pred.flags.writeable
    assert np.array_equal(pred, np.full((H, W), 2.0, np.float32)) and np.allclose(r.depth, 2.0, atol=1e-4)
    r.save(tmp_path / "o")  # the matrix crashed here (TypeError)
    assert np.array_equal(np.load(tmp_path / "o" / "depth.npy"), r.depth)


@pytest.mark.parametrize(("value", "needle"), [
    (np.full((W, H), 2.0, np.float32), "depth_pred: size 12x16 does not match the image size 16x12"),
    (np.full((H, W, 1), 2.0, np.float32), "depth_pred: expected an H×W depth map, got shape (12, 16, 1)"),
    (np.full((H - 1, W), 2.0, np.float32), "depth_pred: size 16x11 does not match the image size 16x12"),
    (np.full((H, W), 2.0, object), "depth_pred: expected numeric depth, got dtype object"),
    (np.ones((H, W), bool), "depth_pred: expected numeric depth, got dtype bool"),
    (np.full((H, W), np.inf, np.float32), "depth_pred: contains 192 NaN or infinite value(s)"),
    (np.zeros((H, W), np.float32), "depth_pred: every pixel is 0 (no depth anywhere)"),
    (np.ma.masked_all((H, W)), "depth_pred: every pixel is 0 (no depth anywhere)"),  # masked = no value
    (None, "depth_pred: not written, though the stage declares that it provides it"),
])
def test_a_prediction_that_is_no_depth_map_is_refused_naming_the_plugin(plugin, value, needle) -> None:
    name = plugin("predict", predicts(value), ("depth_pred",))
    refused([{"stage": "predict", "plugin": name}], f"predict.mine ({__name__}): {needle}")


# -- labels ---------------------------------------------------------------------------------------------------------
@pytest.mark.parametrize(("value", "needle"), [
    (np.ones((W, H), np.int32), "labels: size 12x16 does not match the image size 16x12"),
    (np.ones((H, W), np.float32), "labels: expected integer labels, got dtype float32"),
    (-np.ones((H, W), np.int32), "labels: labels must be ≥ 0 (0 = no object)"),
    (np.full((H, W), 2**40), "labels: label 1099511627776 is above 2147483647 (labels are int32 object ids)"),
    (torch.ones((H, W), requires_grad=True), "labels: expected integer labels, got dtype float32"),
])
def test_wrong_labels_are_refused(plugin, value, needle) -> None:
    name = plugin("segment", lambda f: setattr(f, "labels", value), ("labels",))
    refused([{"stage": "segment", "plugin": name}, {"stage": "predict", "plugin": "linear"}],
            f"segment.mine ({__name__}): {needle}")


def test_one_label_per_pixel_is_one_object_each(plugin) -> None:
    ids = np.arange(1, H * W + 1, dtype=np.int64).reshape(H, W)
    name = plugin("segment", lambda f: setattr(f, "labels", ids), ("labels",))
    r = complete([{"stage": "segment", "plugin": name}, {"stage": "predict", "plugin": "linear"}, *MESH_TAIL])
    assert r.labels.dtype == np.int32 and np.array_equal(r.labels, ids) and np.all(np.isfinite(r.depth))


# -- what a stage must leave as it found it --------------------------------------------------------------------------
def _linear(f):
    f.set_depth_pred(np.full(f.shape, 2.0, np.float32))


@pytest.mark.parametrize("field", ["rgb", "sparse", "gt", "gt_labels"])
def test_a_plugin_changing_an_input_in_place_is_refused_and_the_callers_arrays_stay(plugin, field) -> None:
    def run(f):
        getattr(f, field)[0, 0] = 7
        _linear(f)

    rgb, sp, gt, labels = RGB.copy(), SP.copy(), GT.copy(), np.ones((H, W), np.int32)
    stages = [{"stage": "predict", "plugin": plugin("predict", run, ("depth_pred",))}]
    with pytest.raises(DataError, match=f"^predict.mine \\({__name__}\\): changed {field} in place, which it does not "
                                        "declare in `provides`"):
        depthkit.complete(rgb, sp, K, stages, gt=gt, labels=labels)
    assert np.array_equal(rgb, RGB) and np.array_equal(sp, SP) and np.array_equal(gt, GT)
    assert np.array_equal(labels, np.ones((H, W), np.int32))  # gt_labels was the caller's own labels array


def test_a_nan_in_a_float_map_a_stage_left_alone_is_not_taken_for_a_change(plugin) -> None:
    """NaN is not equal to itself: a float edges map holding NaN made every later third-party stage 'change edges in
    place'."""
    edges = np.zeros((H, W), np.float32)
    edges[0, 0] = np.nan
    stages = [{"stage": "edge", "plugin": plugin("edge", lambda f: setattr(f, "edges", edges.copy()), ("edges",))},
              {"stage": "predict", "plugin": plugin("predict", _linear, ("depth_pred",))}]
    assert np.allclose(complete(stages).depth, 2.0, atol=1e-4)


@pytest.mark.parametrize(("field", "value"), [("depth", np.full((H, W), np.nan, np.float32)),
                                              ("sparse", np.full((H, W), -1.0, np.float32))])
def test_a_plugin_writing_a_field_it_does_not_declare_is_refused(plugin, field, value) -> None:
    """The NaN `depth` was the result (exit 0); the negative sparse was blamed on the next stage."""
    def run(f):
        setattr(f, field, value)
        _linear(f)

    name = plugin("predict", run, ("depth_pred",))
    refused([{"stage": "predict", "plugin": name}, {"stage": "predict", "plugin": "linear"}],
            f"predict.mine ({__name__}): wrote {field}, which it does not declare in `provides`")


def test_a_field_declared_but_not_written_and_label_names_with_labels(plugin) -> None:
    name = plugin("segment", lambda f: f.set_labels(np.ones(f.shape, np.int32), {1: "wall"}), ("labels", "edges"))
    refused([{"stage": "segment", "plugin": name}, {"stage": "predict", "plugin": "linear"}],
            "edges: not written, though the stage declares that it provides it")
    REGISTRIES["segment"]._plugins["mine"].provides = ("labels",)  # set_labels writes label_names with labels
    assert complete([{"stage": "segment", "plugin": name}, {"stage": "predict", "plugin": "linear"}]).label_names == {
        1: "wall"}


def test_np_seterr_in_a_plugin_is_undone(plugin) -> None:
    before = np.geterr()
    name = plugin("predict", lambda f: (np.seterr(all="raise"), _linear(f)), ("depth_pred",))
    complete([{"stage": "predict", "plugin": name}, *MESH_TAIL])
    assert np.geterr() == before


def test_os_chdir_in_a_plugin_is_refused_and_undone(plugin, tmp_path) -> None:
    here = os.getcwd()
    name = plugin("predict", lambda f: (os.chdir(tmp_path), _linear(f)), ("depth_pred",))
    refused([{"stage": "predict", "plugin": name}], f"predict.mine ({__name__}): changed the working folder (to "
                                                   f"{tmp_path}); a stage must leave it as it is")
    assert os.getcwd() == here


# -- meshes ---------------------------------------------------------------------------------------------------------
def _mesh(vertices, triangles):
    mesh = o3d.geometry.TriangleMesh()
    mesh.vertices = o3d.utility.Vector3dVector(np.asarray(vertices, float))
    mesh.triangles = o3d.utility.Vector3iVector(np.asarray(triangles, np.int32).reshape(-1, 3))
    return mesh


CORNERS = [[0, 0, 2.0], [1, 0, 2.0], [0, 1, 2.0]]
MESHES = {
    "nan": (lambda: _mesh([[np.nan, 0, 2.0], *CORNERS[1:]], [[0, 1, 2]]),
            "object 0 has NaN or infinite coordinates at 1 of its 3 vertices"),
    "past": (lambda: _mesh(CORNERS, [[0, 1, 5]]), "object 0 has a triangle indexing vertex 5, outside its 3 vertices"),
    "negative": (lambda: _mesh(CORNERS, [[0, 1, -1]]),
                 "object 0 has a triangle indexing vertex -1, outside its 3 vertices"),
    "empty": (lambda: o3d.geometry.TriangleMesh(), "object 0 has no vertices"),
    "cloud": (lambda: o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(CORNERS))),
              "object 0 is a PointCloud, expected an Open3D TriangleMesh"),
}


@pytest.mark.parametrize("stage", ["triangulate", "deform"])
@pytest.mark.parametrize("kind", list(MESHES))
def test_a_broken_mesh_is_refused(plugin, stage, kind) -> None:
    field = "meshes" if stage == "triangulate" else "meshes_deformed"
    make, needle = MESHES[kind]
    name = plugin(stage, lambda f: setattr(f, field, {0: make()}), (field,))
    stages = [dict(s, plugin=name) if s["stage"] == stage else s
              for s in [{"stage": "predict", "plugin": "linear"}, *MESH_TAIL]]
    refused(stages, f"{stage}.mine ({__name__}): {field}: {needle}")


def test_a_mesh_without_triangles_is_a_mesh(plugin, tmp_path) -> None:
    name = plugin("deform", lambda f: setattr(f, "meshes_deformed", {0: _mesh(CORNERS, [])}), ("meshes_deformed",))
    r = complete([{"stage": "predict", "plugin": "linear"}, *MESH_TAIL[:2], {"stage": "deform", "plugin": name},
                  MESH_TAIL[3]])
    r.save(tmp_path / "o")
    assert np.all(np.isfinite(r.depth)) and (tmp_path / "o" / "depth.npy").is_file()


# -- exceptions -----------------------------------------------------------------------------------------------------
class Unprintable(Exception):
    def __str__(self):
        raise ValueError("no text")


class Own(BaseException):
    pass


def _raise(err):
    def run(_):
        raise err
    return run


@pytest.mark.parametrize(("err", "cause"), [
    (GeneratorExit("x"), "GeneratorExit: x"), (Own("odd"), "Own: odd"),
    (Unprintable(), "Unprintable, whose message cannot be shown (ValueError in its __str__)"),
    (RecursionError("maximum recursion depth exceeded"), "RecursionError: maximum recursion depth exceeded"),
    (ValueError("x" * 1_000_000), "ValueError: " + "x" * 287 + "…"),
])
def test_a_plugin_raising_odd_exceptions_is_one_line(plugin, err, cause) -> None:
    message = refused([{"stage": "predict", "plugin": plugin("predict", _raise(err), ("depth_pred",))}])
    assert message == (f"predict.mine ({__name__}): run failed ({cause}); the plugin is not part of depthkit: report "
                       "it to its authors")


# -- at the command line --------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    root = tmp_path_factory.mktemp("plugins")
    write_gradient_frames(root / "ds", 2, W, H)
    (root / "p.yaml").write_text("- {stage: predict, plugin: mine}\n")
    return root


def test_run_refuses_a_nan_mesh_in_one_line_with_no_out(plugin, dataset) -> None:
    plugin("deform", lambda f: setattr(f, "meshes_deformed", {0: _mesh([[np.nan, 0, 1.0], *CORNERS[1:]], [[0, 1, 2]])}),
           ("meshes_deformed",))
    (dataset / "mesh.yaml").write_text("- {type: predict.linear}\n- {type: project.pinhole}\n"
                                       "- {type: triangulate.grid}\n- {type: deform.mine}\n"
                                       "- {type: rasterize.raycast}\n")
    ds, out = dataset / "ds", dataset / "out-run"
    result = CliRunner().invoke(main, ["-q", "run", str(dataset / "mesh.yaml"), "--rgb", str(ds / "rgb" / "0000.png"),
                                       "--gt", str(ds / "depth" / "0000.png"), "--samples", "20", "--intrinsics",
                                       str(ds / "intrinsics.json"), "--out", str(out)])
    one_line(result, 1, f"deform.mine ({__name__}): meshes_deformed: object 0 has NaN or infinite coordinates")
    assert not out.exists()


def test_batch_keeps_stdout_clean_and_records_a_broken_plugin_per_frame(plugin, dataset) -> None:
    def run(f):
        print("hello from a plugin")
        f.depth = np.full(f.shape, np.nan, np.float32)
        _linear(f)

    plugin("predict", run, ("depth_pred",), ("sparse",))
    out = dataset / "out-batch"
    result = CliRunner().invoke(main, ["-q", "batch", str(dataset / "p.yaml"), "--dataset", str(dataset / "ds"),
                                       "--samples", "20", "--out", str(out)])
    assert result.stdout == f"{out}\n"  # the plugin's print went to stdout, before the folder batch prints
    lines = [line for line in result.stderr.splitlines() if line.strip()]
    assert result.exit_code == 1 and lines == ["hello from a plugin"] * 2 + [
        "depthkit: error: no frame succeeded: all 2 frames failed (0000, 0001), all at predict.mine: predict.mine "
        f"({__name__}): wrote depth, which it does not declare in `provides`; a stage leaves the fields it does not "
        f"provide as they are; see {out / 'failures.csv'}"], result.stderr
    with open(out / "failures.csv") as fh:
        rows = list(csv.DictReader(fh))
    assert [r["frame"] for r in rows] == ["0000", "0001"]
    assert all(r["reason"] == f"predict.mine ({__name__}): wrote depth, which it does not declare in `provides`; a "
               "stage leaves the fields it does not provide as they are" for r in rows)
