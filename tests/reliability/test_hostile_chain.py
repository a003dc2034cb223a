"""Hostile command-line chains and third-party plugins (in process): one line naming the plugin or option, no output.

Before: a third-party plugin that wrote NaN, negative or all-zero depth was exported as if it were a result (exit
0); one that wrote a map of the wrong size or dtype, raised, or declared a Param with a bad default was an
"internal error"; `sys.exit` in a plugin module ended any command silently; a third-party plugin named like a
built-in hid the built-in; a folder called `nyu` hid the shipped pipeline `nyu`; `depthkit plugins` printed its
help as an error; `-p k=1 -p k=2` and `--simplify nan` were taken silently.
"""
from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from depthkit import registry
from depthkit.cli.main import main
from depthkit.plugin import Param, Plugin
from depthkit.registry import REGISTRIES, Registry

sys.path.insert(0, str(Path(__file__).parent))
from cases import write_frame  # noqa: E402


@pytest.fixture(scope="module")
def frame(tmp_path_factory) -> Path:
    folder = tmp_path_factory.mktemp("hostile-chain") / "in"
    write_frame(folder)
    return folder


def inputs(frame: Path) -> list[str]:
    return ["--rgb", str(frame / "rgb.png"), "--sparse", str(frame / "sparse.csv"),
            "--intrinsics", str(frame / "k.json")]


def invoke(args: list[str]):
    return CliRunner().invoke(main, ["-q", *args])


def one_line(result, code: int, *needles: str) -> None:
    lines = [line for line in result.stderr.splitlines() if line.strip()]
    assert result.exit_code == code and len(lines) == 1, (result.exit_code, result.stderr)
    assert lines[0].startswith("depthkit: error:"), lines[0]
    for needle in needles:
        assert needle in lines[0], (needle, lines[0])


# -- a third-party plugin's garbage ---------------------------------------------------------------------------------
WRITES = {  # plugin name -> (what its run() does to the frame, the needle of the one line)
    "nan": (lambda f: setattr(f, "depth_pred", np.full(f.shape, np.nan, np.float32)), "NaN or infinite"),
    "negative": (lambda f: setattr(f, "depth_pred", np.full(f.shape, -1.0, np.float32)), "negative depth"),
    "zeros": (lambda f: setattr(f, "depth_pred", np.zeros(f.shape, np.float32)), "every pixel is 0"),
    "small": (lambda f: setattr(f, "depth_pred", np.ones((5, 5), np.float32)), "does not match the image size"),
    "complex": (lambda f: setattr(f, "depth_pred", np.ones(f.shape, np.complex64)), "expected numeric depth"),
    "nothing": (lambda f: None, "depth_pred: not written"),
    "raises": (lambda f: {}["x"], "run failed (KeyError: 'x')"),
    "exits": (lambda f: sys.exit(0), "run failed (SystemExit(0))"),
}


@pytest.fixture(scope="module")
def garbage_plugins():
    """Third-party-like predict plugins (their module is this test file, not depthkit's), registered for the module."""
    made = []
    for key, (action, _) in WRITES.items():
        cls = type(f"Garbage_{key}", (Plugin,), {"name": f"garbage-{key}", "requires": ("sparse",),
                                                  "provides": ("depth_pred",), "run": lambda self, f, a=action: a(f),
                                                  "__module__": __name__})
        made.append(REGISTRIES["predict"].register(cls))
    yield
    for cls in made:
        REGISTRIES["predict"]._plugins.pop(cls.name)


@pytest.mark.parametrize("key", list(WRITES))
def test_a_plugin_writing_garbage_is_one_line_naming_it(frame, tmp_path, garbage_plugins, key) -> None:
    out = tmp_path / "out"
    result = invoke(["load", *inputs(frame), "predict", "--plugin", f"garbage-{key}", "export", "--out", str(out)])
    one_line(result, 1, f"predict.garbage-{key} ({__name__})", WRITES[key][1])
    assert not out.exists()


def test_wrong_labels_from_a_plugin_are_refused_and_a_boolean_mask_accepted(frame, tmp_path) -> None:
    class FloatLabels(Plugin):
        name, provides = "float-labels", ("labels",)

        def run(self, f):
            f.labels = np.full(f.shape, 1.5)

    class MaskLabels(Plugin):
        name, provides = "mask-labels", ("labels",)

        def run(self, f):
            f.labels = np.ones(f.shape, bool)

    for cls in (FloatLabels, MaskLabels):
        REGISTRIES["segment"].register(cls)
    try:
        chain = ["load", *inputs(frame), "segment", "--plugin", "float-labels", "predict", "--plugin", "linear",
                 "export", "--out", str(tmp_path / "o1")]
        one_line(invoke(chain), 1, "segment.float-labels", "expected integer labels")
        chain[chain.index("float-labels")] = "mask-labels"
        chain[-1] = str(tmp_path / "o2")
        assert invoke(chain).exit_code == 0
    finally:
        for cls in (FloatLabels, MaskLabels):
            REGISTRIES["segment"]._plugins.pop(cls.name)


def test_a_plugin_writing_something_else_than_meshes_is_one_line(frame, tmp_path) -> None:
    class NotMeshes(Plugin):
        name, requires, provides = "not-meshes", ("clouds",), ("meshes",)

        def run(self, f):
            f.meshes = {1: "a mesh"}

    REGISTRIES["triangulate"].register(NotMeshes)
    try:
        chain = ["load", *inputs(frame), "segment", "--plugin", "felzenszwalb", "predict", "--plugin", "linear",
                 "project", "--plugin", "pinhole", "triangulate", "--plugin", "not-meshes", "deform", "--plugin",
                 "none", "export", "--out", str(tmp_path / "o")]
        one_line(invoke(chain), 1, "triangulate.not-meshes", "object 1 is a str, expected an Open3D TriangleMesh")
    finally:
        REGISTRIES["triangulate"]._plugins.pop("not-meshes")


def test_registration_refuses_bad_declarations() -> None:
    reg = Registry("predict")
    bad = {
        "a.b": ({"name": "a.b"}, "must be letters, digits"),
        "int-name": ({"name": 42}, "must be letters, digits"),
        "requires-str": ({"name": "r", "requires": "sparse"}, "`requires` must be a tuple"),
        "param-str": ({"name": "p", "params": ("gain",)}, "must hold depthkit.plugin.Param"),
        "param-type": ({"name": "t", "params": (Param("gain", "float", 1.0, "g"),)}, "must be a Python type"),
        "param-default": ({"name": "d", "params": (Param("gain", float, "abc", "g"),)},
                          "the default of parameter 'gain' is refused: must be a float, got 'abc'"),
    }
    for attrs, needle in bad.values():
        with pytest.raises(TypeError, match=needle):
            reg.register(type("P", (Plugin,), attrs))
    reg.register(type("Ok", (Plugin,), {"name": "ok-1_x", "params": (Param("s", float, None, "auto", optional=True),)}))


def test_builtins_load_first_and_a_broken_module_is_one_warning(monkeypatch, capsys) -> None:
    loaded: list[str] = []

    class Point:
        def __init__(self, name: str, value: str, error: BaseException | None = None, chatter: str = "") -> None:
            self.name, self.value, self.error, self.chatter = name, value, error, chatter

        def load(self):
            loaded.append(self.value)
            print(self.chatter, end="")
            if self.error is not None:
                raise self.error

    points = [Point("mine", "mine_plugin", chatter="hello\n"), Point("exits", "exits_plugin", SystemExit(3)),
              Point("broken", "broken_plugin", ImportError("needs libfoo")),
              Point("predict", "depthkit.plugins.predict")]
    monkeypatch.setattr(registry.metadata, "entry_points", lambda group: points)
    monkeypatch.setattr(registry, "FAILED", {})
    registry.load_plugins(force=True)
    captured = capsys.readouterr()
    assert loaded[0] == "depthkit.plugins.predict"  # a third-party plugin named like a built-in cannot hide it
    assert captured.out == ""  # what a module prints while it is imported is not a command's output
    warnings = [line for line in captured.err.splitlines() if line.startswith("depthkit: warning")]
    assert len(warnings) == 1 and "2 plugin modules failed to import" in warnings[0], captured.err
    assert "sys.exit(3)" in warnings[0] and "needs libfoo" in warnings[0]
    registry.load_plugins(force=True, warn=False)  # a pool worker: its driver has warned already
    assert "warning" not in capsys.readouterr().err and len(registry.FAILED) == 2


# -- the chain and the listing commands -----------------------------------------------------------------------------
@pytest.mark.parametrize("args,code,needles", [
    (["predict", "--plugin", "linear", "-p", "robust=true", "-p", "robust=false"], 2, ("given twice",)),
    (["predict", "--plugin", "linear", "-p", "=1"], 2, ("the KEY is empty",)),
    (["segment", "--plugin", "linear", "predict", "--plugin", "linear"], 2, ("'linear' is a predict plugin",)),
    (["predict", "--plugin", "linear", "export", "--simplify", "nan"], 2, ("--simplify",)),
    (["predict", "--plugin", "linear", "--plugin", "nearest"], 2, ("--plugin given 2 times",)),
    (["predict", "--plugin", "file", "-p", "path=010"], 2, ("file 010 not found",)),  # YAML would read 8
    (["predict", "--plugin", "file", "-p", "path={nam}.npy"], 2, ("the only template in a path is {name}",)),
])
def test_chain_mistakes(frame, tmp_path, args, code, needles) -> None:
    out = tmp_path / "out"
    chain = ["load", *inputs(frame), *args]
    chain += ["--out", str(out)] if "export" in args else ["export", "--out", str(out)]
    one_line(invoke(chain), code, *needles)
    assert not out.exists()


def test_set_twice_with_different_values_is_refused(frame) -> None:
    pipe = str(frame / "linear.yaml")
    one_line(invoke(["validate", pipe, "--set", "predict.robust=true", "--set", "predict.robust=false"]), 2,
             "set the same parameter to different values")
    assert invoke(["validate", pipe, "--set", "predict.robust=true", "--set", "predict=nearest", "--set",
                   "predict.robust=false"]).exit_code == 0


def test_listing_commands_without_a_subcommand(tmp_path) -> None:
    assert "predict.linear" in invoke(["plugins"]).stdout
    assert invoke(["plugins", "linear"]).stdout.startswith("predict.linear")
    assert "room" in invoke(["pipelines"]).stdout
    one_line(invoke(["plugins", "lineer"]), 2, "unknown plugin 'lineer'")


def test_a_local_folder_does_not_hide_a_shipped_pipeline(tmp_path, monkeypatch) -> None:
    monkeypatch.chdir(tmp_path)
    (tmp_path / "nyu").mkdir()
    (tmp_path / "room").write_text("just notes\n")
    result = invoke(["validate", "nyu"])
    assert result.exit_code == 0, result.stderr
    one_line(invoke(["validate", "./nyu"]), 2, "is a folder")
    one_line(invoke(["validate", "room"]), 2, "this local file hides the shipped pipeline 'room'")


def test_a_pipeline_of_thousands_of_stages_is_refused_before_any_work() -> None:
    from depthkit.errors import UsageError
    from depthkit.pipeline import MAX_STAGES, Pipeline

    pipe = Pipeline.from_data([{"stage": "predict", "plugin": "nearest"}] * (MAX_STAGES + 1), source="p.yaml")
    with pytest.raises(UsageError, match=f"p.yaml: {MAX_STAGES + 1} stages; a pipeline has at most {MAX_STAGES}"):
        pipe.validate()


def test_bare_depthkit_prints_its_help() -> None:
    result = CliRunner().invoke(main, [])
    assert result.exit_code == 0 and result.stdout.startswith("Usage: ") and "Commands:" in result.stdout
    assert result.stderr == ""


def test_export_options_that_would_leave_nothing(frame, tmp_path) -> None:
    base = ["load", *inputs(frame), "predict", "--plugin", "linear", "export", "--out", str(tmp_path / "o")]
    one_line(invoke(base + ["--depth-png-scale", "1e-300"]), 2, "depth.png would hold 0 (no depth) at every pixel")
    assert not (tmp_path / "o").exists()


def test_min_piece_faces_drops_emptied_objects_and_refuses_emptying_all(caplog) -> None:
    import open3d as o3d

    from depthkit.camera import Intrinsics
    from depthkit.errors import UsageError
    from depthkit.frame import Frame
    from depthkit.io.outputs import simplify_final_meshes

    def strip(n: int):
        """A connected strip of n triangles."""
        v = [[i // 2, i % 2, 1.0] for i in range(n + 2)]
        return o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(np.array(v, float)),
                                         o3d.utility.Vector3iVector(np.array([[i, i + 1, i + 2] for i in range(n)])))

    def make() -> Frame:
        sparse = np.zeros((4, 4), np.float32)
        sparse[1, 1] = 2.0
        f = Frame(np.zeros((4, 4, 3), np.uint8), sparse, Intrinsics(4.0, 4.0, 1.5, 1.5, 4, 4))
        f.meshes = {1: strip(20), 2: strip(2)}
        return f

    f = make()
    simplify_final_meshes(f, {"min_component_faces": 5})
    assert list(f.meshes) == [1] and "removed every piece of 1 object(s) (2)" in caplog.text
    with pytest.raises(UsageError, match="--min-piece-faces 100: removes every piece of every mesh"):
        simplify_final_meshes(make(), {"min_component_faces": 100})


def test_shipped_names_across_run_and_train(tmp_path) -> None:
    from depthkit.training.config import load_config

    one_line(invoke(["validate", "nyu-ednet-train"]), 2, "is a shipped training config, not a pipeline: depthkit train")
    assert load_config("nyu-ednet-train").model["name"] == "ednet"  # as `depthkit pipelines list --all` offers it
    one_line(invoke(["train", "nyu", "--out", str(tmp_path / "r")]), 2, "nyu is a shipped pipeline: depthkit run nyu")
    assert not (tmp_path / "r").exists()


def test_a_pipeline_files_relative_file_parameter_is_found_beside_it(tmp_path, monkeypatch) -> None:
    from depthkit.pipeline import Pipeline

    folder = tmp_path / "exp"
    folder.mkdir()
    np.save(folder / "pred.npy", np.full((4, 4), 2.0, np.float32))
    (folder / "p.yaml").write_text("- {stage: predict, plugin: file, params: {path: pred.npy}}\n")
    monkeypatch.chdir(tmp_path)  # before: "predict.file: parameter 'path': file pred.npy not found"
    assert Pipeline.from_file("exp/p.yaml").stages[0].params["path"] == str((folder / "pred.npy").resolve())
    assert invoke(["validate", "exp/p.yaml"]).exit_code == 0
    (tmp_path / "pred.npy").write_bytes(b"")  # one in the current folder wins, as before
    assert Pipeline.from_file("exp/p.yaml").stages[0].params["path"] == "pred.npy"
