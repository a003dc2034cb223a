"""Hostile third-party plugins swapped into pipelines (round 43): each case was a defect before; a plugin's bug is
now one line naming the plugin and its module (`stage.name (module)`), never an internal error or a silent result.

- a plugin overriding `reads` that raised (or returned None): an internal error (ZeroDivisionError / "'NoneType'
  object is not iterable") in `Pipeline.build`, so `validate`, `run` and `complete` all crashed; now "reads failed
  (...)" / "reads() returned None, expected a tuple of frame field names", naming the plugin;
- `uses = "sparse"` (a text, not a tuple): an internal TypeError at build; `uses = ("bogus",)` (a typo): taken,
  the field never read, without a word; `uses` and `either_order` are now checked at registration like `requires`
  and `provides` (a module registering such a class fails to import, with one warning);
- a plugin raising its own `DataError("bad checkpoint")` or `UsageError` in `run`: the one line named no plugin
  ("depthkit: error: bad checkpoint"); it is prefixed with the plugin now (same exit code);
- a deform plugin returning meshes under object id -1: blamed on `rasterize.raycast` ("object_ids: labels must be
  ≥ 0"); under id 2**40: taken (wrapped round in the int32 object ids); both refused naming the plugin and field;
- a deform plugin moving the `meshes` it reads in place (`mesh.translate`): unnoticed (only arrays were compared);
  now "changed meshes in place, which it does not declare in `provides`";
- a `Param` with `minimum=nan` (every bound check false: nothing refused) or `minimum > maximum`: registered;
  refused at registration now;
- `plugins list` with a plugin whose `summary()` raised: an internal error that cut the listing short; `plugins
  show` of a plugin whose `__doc__` is no text (5): an internal error; the listing shows the plugin's failure in
  its row, and `show` shows no doc;
- a plugin that provides an input field: `intrinsics` None or a dict, a float or resized `rgb`, were internal
  errors (AttributeError, IndexError) in the next stage; `intrinsics` of another image size a broadcast
  ValueError; NaN `sparse` and negative `gt` were taken without a word. Each is checked as the input is now;
- a `list` / `dict` parameter default was the class's own object in every instance: a plugin appending to it in
  one frame changed the next frame's value and the declared default; each instance gets a copy now;
- a `check_frame` that changed `rgb` in place or replaced `sparse`: every stage got the change, without a word;
  refused naming the plugin;
- an entry point naming a plugin class (`fill = my_fill:Fill`) that no `@register` registered: the plugin was
  missing from every list without a word; the import warning names the entry point and the fix;
- a plugin setting `frame.aux["provenance"]` or `frame.log` to None: an internal TypeError when depthkit wrote the
  stage's record; a segment plugin writing bad `label_names` next to its `labels`: taken unchecked. Both refused.
"""
from __future__ import annotations

import os
import subprocess
import sys

import numpy as np
import open3d as o3d
import pytest
from cli_result import one_line
from click.testing import CliRunner

import depthkit
from depthkit.camera import Intrinsics
from depthkit.cli.main import main
from depthkit.errors import DataError, UsageError
from depthkit.plugin import Param, Plugin
from depthkit.registry import REGISTRIES

H, W = 12, 16
K = Intrinsics(20.0, 20.0, 7.5, 5.5, W, H)
_V, _U = np.mgrid[0:H, 0:W]
RGB = np.dstack([_U * 8, _V * 10, np.full_like(_U, 90)]).astype(np.uint8)
SP = np.zeros((H, W), np.float32)
SP[::3, ::4] = (2.0 + 0.02 * _U + 0.01 * _V)[::3, ::4]
LINEAR = {"stage": "predict", "plugin": "linear"}
MESH = [{"stage": "project", "plugin": "pinhole"}, {"stage": "triangulate", "plugin": "grid"}]
RASTER = {"stage": "rasterize", "plugin": "raycast"}
WHO = f"mine ({__name__})"


@pytest.fixture
def plugin():
    """`plugin(stage, provides, **attrs)`: a third-party plugin class named `mine`, registered for the test."""
    made = []

    def make(stage: str, provides: tuple[str, ...], **attrs) -> str:
        cls = type("Mine", (Plugin,), {"name": "mine", "provides": provides, "__module__": __name__, **attrs})
        made.append(REGISTRIES[stage].register(cls))
        return "mine"

    yield make
    for cls in made:
        REGISTRIES[cls.stage]._plugins.pop(cls.name, None)


def _linear(self, f) -> None:
    f.set_depth_pred(np.full(f.shape, 2.0, np.float32))


def _refused(stages, needle: str, kind: type = DataError) -> None:
    with pytest.raises(kind) as info:
        depthkit.complete(RGB, SP, K, stages)
    assert type(info.value) is kind and str(info.value).startswith(needle), str(info.value)


def _divide(*_):
    return 1 / 0


@pytest.mark.parametrize(("reads", "needle"), [
    (_divide, "reads failed (ZeroDivisionError: division by zero); the plugin is not part of depthkit"),
    (lambda cls, p, a: None, "reads() returned None, expected a tuple of frame field names"),
    (lambda cls, p, a: ("sparse", "bogus"), "reads() returned ('sparse', 'bogus'), expected a tuple of frame field"),
])
def test_a_reads_override_that_fails_is_the_plugins_error(plugin, reads, needle) -> None:
    name = plugin("predict", ("depth_pred",), run=_linear, reads=classmethod(reads))
    _refused([{"stage": "predict", "plugin": name}], f"predict.{WHO}: {needle}")


@pytest.mark.parametrize(("attr", "value", "needle"), [
    ("uses", "sparse", "`uses` must be a tuple of frame field names, got 'sparse'"),
    ("uses", ("bogus",), "unknown frame field(s) bogus in requires/provides/uses/either_order"),
    ("either_order", ("depth_pred", "bogus"), "unknown frame field(s) bogus"),
])
def test_uses_and_either_order_are_checked_at_registration(plugin, attr, value, needle) -> None:
    with pytest.raises(TypeError, match=f"^Mine: {needle}".replace("(", r"\(").replace(")", r"\)")):
        plugin("predict", ("depth_pred",), run=_linear, **{attr: value})


@pytest.mark.parametrize("kind", [DataError, UsageError])
def test_a_plugins_own_depthkit_error_names_the_plugin(plugin, kind) -> None:
    def run(self, f):
        raise kind("weights: checkpoint.pt is truncated")

    name = plugin("predict", ("depth_pred",), run=run)
    _refused([{"stage": "predict", "plugin": name}], f"predict.{WHO}: weights: checkpoint.pt is truncated", kind)


def test_a_message_naming_the_plugin_already_is_not_named_twice(plugin) -> None:
    def run(self, f):
        raise DataError("predict.mine: no GPU")

    _refused([{"stage": "predict", "plugin": plugin("predict", ("depth_pred",), run=run)}], "predict.mine: no GPU")


def _triangle() -> o3d.geometry.TriangleMesh:
    return o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(np.array([[0, 0, 2.0], [1, 0, 2], [0, 1, 2]])),
                                     o3d.utility.Vector3iVector(np.array([[0, 1, 2]])))


@pytest.mark.parametrize("key", [-1, 2**40])
def test_a_mesh_under_an_object_id_no_label_holds_is_the_deform_plugins_error(plugin, key) -> None:
    name = plugin("deform", ("meshes_deformed",), run=lambda self, f: setattr(f, "meshes_deformed", {key: _triangle()}))
    _refused([LINEAR, *MESH, {"stage": "deform", "plugin": name}, RASTER],
             f"deform.{WHO}: meshes_deformed: object id {key} is outside 0..2147483647 (object ids are int32 labels)")


def test_a_deform_plugin_moving_the_meshes_it_reads_in_place_is_refused(plugin) -> None:
    def run(self, f):
        for mesh in f.meshes.values():
            mesh.translate((0.0, 0.0, 1.0))
        f.meshes_deformed = {k: o3d.geometry.TriangleMesh(m) for k, m in f.meshes.items()}

    name = plugin("deform", ("meshes_deformed",), run=run)
    _refused([LINEAR, *MESH, {"stage": "deform", "plugin": name}, RASTER],
             f"deform.{WHO}: changed meshes in place, which it does not declare in `provides`")


def test_a_deform_plugin_copying_the_meshes_is_taken(plugin) -> None:
    def run(self, f):
        f.meshes_deformed = {k: o3d.geometry.TriangleMesh(m).translate((0.0, 0.0, 0.0)) for k, m in f.meshes.items()}

    name = plugin("deform", ("meshes_deformed",), run=run)
    r = depthkit.complete(RGB, SP, K, [LINEAR, *MESH, {"stage": "deform", "plugin": name}, RASTER])
    assert r.meshes and np.all(np.isfinite(r.depth))


@pytest.mark.parametrize(("param", "needle"), [
    (Param("k", float, 1.0, "gain", minimum=float("nan")), "minimum nan and maximum None must be finite numbers"),
    (Param("k", float, 2.0, "gain", minimum=3.0, maximum=1.0), "minimum 3.0 and maximum 1.0 must be finite"),
])
def test_a_param_with_bounds_that_refuse_nothing_or_everything_is_refused(plugin, param, needle) -> None:
    with pytest.raises(TypeError, match=f"^Mine \\(predict.mine\\): parameter 'k': {needle}"):
        plugin("predict", ("depth_pred",), run=_linear, params=(param,))


def test_plugins_list_and_show_survive_a_broken_summary_or_docstring(plugin) -> None:
    plugin("predict", ("depth_pred",), run=_linear, summary=classmethod(_divide), __doc__=5)
    listed = CliRunner().invoke(main, ["plugins", "list", "predict.*"])
    assert listed.exit_code == 0 and "internal error" not in listed.output, listed.output
    row = next(line for line in listed.stdout.splitlines() if line.startswith("predict.mine "))
    assert f"(predict.{WHO}: summary failed (ZeroDivisionError: division by zero)" in row
    assert "predict.linear" in listed.stdout
    shown = CliRunner().invoke(main, ["plugins", "show", "predict.mine"])
    assert shown.exit_code == 0 and "provides: depth_pred" in shown.stdout, shown.output


def test_validate_names_the_plugin_whose_reads_fails(plugin, tmp_path) -> None:
    plugin("predict", ("depth_pred",), run=_linear, reads=classmethod(_divide))
    (tmp_path / "p.yaml").write_text("- {stage: predict, plugin: mine}\n")
    one_line(CliRunner().invoke(main, ["-q", "validate", str(tmp_path / "p.yaml")]), 1,
             f"predict.{WHO}: reads failed (ZeroDivisionError: division by zero)")


@pytest.mark.parametrize(("field", "value", "needle"), [
    ("intrinsics", None, "intrinsics: not written, though the stage declares that it provides it"),
    ("intrinsics", {"fx": 20.0}, "intrinsics: expected a depthkit.camera.Intrinsics, got dict"),
    ("intrinsics", Intrinsics(20.0, 20.0, 15.5, 11.5, 2 * W, 2 * H),
     "intrinsics: size 32x24 does not match the image size 16x12"),
    ("rgb", np.zeros((H, W, 3), np.float32), "rgb: expected uint8 colour values, got dtype float32"),
    ("rgb", np.zeros((2 * H, 2 * W, 3), np.uint8), "rgb: size 32x24 does not match the frame size 16x12"),
    ("sparse", np.full((H, W), np.nan, np.float32), "sparse: contains 192 NaN or infinite value(s)"),
    ("gt", np.full((H, W), -1.0, np.float32), "gt: contains 192 negative depth value(s)"),
])
def test_a_plugin_providing_an_input_field_is_checked_like_the_input(plugin, field, value, needle) -> None:
    def run(self, f):
        setattr(f, field, value)
        _linear(self, f)

    name = plugin("predict", ("depth_pred", field), run=run)
    _refused([{"stage": "predict", "plugin": name}, *MESH, {"stage": "deform", "plugin": "none"}, RASTER],
             f"predict.{WHO}: {needle}")


def test_a_plugin_providing_valid_inputs_is_taken(plugin) -> None:
    def run(self, f):
        f.rgb, f.sparse = f.rgb[::-1].copy(), f.sparse * 1.0
        _linear(self, f)

    name = plugin("predict", ("depth_pred", "rgb", "sparse", "intrinsics"), run=run)
    assert np.allclose(depthkit.complete(RGB, SP, K, [{"stage": "predict", "plugin": name}]).depth, 2.0, atol=1e-4)


def test_a_plugin_changing_its_list_default_changes_no_later_frame(plugin) -> None:
    """`Param("k", list, [1])`: every instance got the class's own list, so `self["k"].append(9)` in one frame gave
    the next frame (and the declared default) [1, 9]."""
    seen = []

    def run(self, f):
        seen.append(list(self["k"]))
        self["k"].append(9)
        _linear(self, f)

    name = plugin("predict", ("depth_pred",), run=run, params=(Param("k", list, [1], "ids"),))
    for _ in range(2):
        depthkit.complete(RGB, SP, K, [{"stage": "predict", "plugin": name}])
    assert seen == [[1], [1]] and REGISTRIES["predict"]._plugins[name].params[0].default == [1]


@pytest.mark.parametrize(("change", "needle"), [
    (lambda f: f.rgb.__setitem__((0, 0), 0), "check_frame changed rgb in place"),
    (lambda f: setattr(f, "sparse", f.sparse * 2), "check_frame wrote sparse"),
])
def test_a_check_frame_that_changes_the_frame_is_refused(plugin, change, needle) -> None:
    """`check_frame` runs before any stage; one that changed `rgb` or replaced `sparse` fed every stage the change,
    without a word."""
    name = plugin("predict", ("depth_pred",), run=_linear, check_frame=lambda self, f: change(f))
    _refused([{"stage": "predict", "plugin": name}],
             f"predict.{WHO}: {needle}; check_frame reads the frame and changes nothing")


def test_an_entry_point_naming_an_unregistered_plugin_class_is_reported(tmp_path) -> None:
    """`mine = "my_fill:Fill"` (a class, without `@register`): `plugins list` left it out, and `--set predict=fill`
    said "unknown predict plugin" with no word on why; the import warning names the entry point and the fix."""
    (tmp_path / "my_fill.py").write_text("from depthkit.plugin import Plugin\n\nclass Fill(Plugin):\n"
                                         "    name = 'fill'\n    provides = ('depth_pred',)\n")
    info = tmp_path / "my_fill-1.0.dist-info"
    info.mkdir()
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: my-fill\nVersion: 1.0\n")
    (info / "entry_points.txt").write_text("[depthkit.plugins]\nfill = my_fill:Fill\n")
    done = subprocess.run([sys.executable, "-m", "depthkit.cli.main", "plugins", "list", "predict.*"],
                          capture_output=True, text=True, timeout=120, cwd=tmp_path,
                          env={**os.environ, "PYTHONPATH": str(tmp_path)})
    assert done.returncode == 0 and "predict.linear" in done.stdout, done.stderr
    assert ("depthkit: warning: plugin module fill (my_fill:Fill) failed to import: it names the class Fill, which "
            'is not registered: decorate it with @register("<stage>") (depthkit.registry)') in done.stderr


def _labels_and(extra):
    def run(self, f):
        f.labels = np.ones(f.shape, np.int32)
        extra(f)
    return run


@pytest.mark.parametrize(("extra", "needle"), [
    (lambda f: f.aux.__setitem__("provenance", None), "replaced frame.aux or frame.log, or depthkit's entries"),
    (lambda f: setattr(f, "log", None), "replaced frame.aux or frame.log, or depthkit's entries"),
    (lambda f: setattr(f, "label_names", {1: 5}), "label_names: expected a mapping of label id (int) to class name"),
])
def test_a_segment_plugin_breaking_the_frames_records_is_refused(plugin, extra, needle) -> None:
    """`frame.aux["provenance"] = None` or `frame.log = None`: an internal TypeError when the stage's record was
    written; `label_names = {1: 5}` next to `labels` (which `set_labels` writes with them) was taken unchecked."""
    name = plugin("segment", ("labels",), run=_labels_and(extra))
    _refused([{"stage": "segment", "plugin": name}, LINEAR], f"segment.{WHO}: {needle}")


def test_a_plugin_adding_its_own_aux_and_log_entries_is_taken(plugin) -> None:
    name = plugin("segment", ("labels",), run=_labels_and(lambda f: (f.aux.update(mine=1), f.log.update(mine=2))))
    r = depthkit.complete(RGB, SP, K, [{"stage": "segment", "plugin": name}, LINEAR])
    assert r.frame.aux["mine"] == 1 and r.frame.log["mine"] == 2
