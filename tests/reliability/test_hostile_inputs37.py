"""Hostile single-frame inputs, pipeline files, output options and Python API arguments (round 37): each case was a
defect before.

- a JSON point list with a key given twice (`{"u": 1, "u": 40, ...}`, or `"points"` twice) was read with the last
  value, exit 0;
- a CSV point list of numbers separated by semicolons, tabs or spaces: "header must be u,v,depth, got '1;2;3'";
- an N×3 .npy of (u, v, depth) points as --sparse: only "sparse depth size 3xN does not match the RGB image";
- a bfloat16 / float8 or sparse-layout torch tensor given to `depthkit.complete`: torch's "TypeError: Got
  unsupported ScalarType BFloat16" ("can't convert Sparse layout tensor to numpy");
- --simplify, --target-faces or --min-piece-faces on a pipeline that makes no meshes: ignored, exit 0 ("meshes 0 ->
  0 faces");
- a tab in a YAML pipeline file: "not valid YAML at line 2", not saying what was wrong there;
- more than 10,000 meshes in a frame: refused only after deform, rasterize and confidence had run (now right after
  the stage that made the meshes).

A refusal is one line naming the file, option or argument, nothing is left at --out and the inputs are unchanged.
"""
from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np
import pytest
from api_frame import LIN, RGB, SP, H, K, W
from cli_result import one_line
from click.testing import CliRunner

import depthkit
from depthkit.cli.main import main
from depthkit.errors import DataError, UsageError
from depthkit.io import outputs
from depthkit.io.images import write_depth_png, write_labels, write_png

MESH = ("- {stage: segment, plugin: labels}\n- {stage: predict, plugin: linear}\n- {stage: project, plugin: pinhole}\n"
        "- {stage: triangulate, plugin: grid}\n- {stage: deform, plugin: smd, params: {iterations: 2}}\n"
        "- {stage: rasterize, plugin: raycast}\n")


def frame(tmp_path: Path) -> Path:
    """tmp_path/in: rgb.png, sparse.png, k.json, labels.png (two halves), lin.yaml and mesh.yaml."""
    inp = tmp_path / "in"
    inp.mkdir()
    write_png(inp / "rgb.png", RGB)
    write_depth_png(inp / "sparse.png", SP)
    write_labels(inp, "labels", np.where(np.mgrid[0:H, 0:W][1] < W // 2, 1, 2).astype(np.int32))
    (inp / "k.json").write_text(json.dumps({"fx": K.fx, "fy": K.fy, "cx": K.cx, "cy": K.cy, "width": W, "height": H}))
    (inp / "lin.yaml").write_text("- {stage: predict, plugin: linear}\n")
    (inp / "mesh.yaml").write_text(MESH)
    return inp


def hashes(folder: Path) -> dict[str, str]:
    return {str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest() if p.is_file() else "dir"
            for p in sorted(folder.rglob("*"))}


def refused(tmp_path: Path, args: list[str], code: int, *needles: str) -> str:
    """`depthkit -q ARGS --out tmp_path/out` refused in one line; nothing written, the inputs unchanged."""
    before = hashes(tmp_path)
    line = one_line(CliRunner().invoke(main, ["-q", *args, "--out", str(tmp_path / "out")]), code, *needles)
    assert not (tmp_path / "out").exists()
    assert hashes(tmp_path) == before
    return line


def run_args(inp: Path, sparse: str = "sparse.png", pipeline: str = "lin.yaml") -> list[str]:
    return ["run", str(inp / pipeline), "--rgb", str(inp / "rgb.png"), "--sparse", str(inp / sparse),
            "--intrinsics", str(inp / "k.json")]


@pytest.mark.parametrize("text, key", [
    ('{"points": [{"u": 1, "u": 30, "v": 2, "depth": 3}]}', "'u'"),
    ('{"points": [[1, 2, 3]], "points": [[4, 5, 6]]}', "'points'"),
])
def test_a_json_point_list_with_a_key_given_twice_is_refused(tmp_path, text, key):
    inp = frame(tmp_path)
    (inp / "p.json").write_text(text)
    refused(tmp_path, run_args(inp, "p.json"), 1, f"{inp / 'p.json'}: duplicate key {key}")


@pytest.mark.parametrize("name, text, separator", [
    ("p.csv", "1;2;3\n4;5;6\n", "semicolons"),
    ("p.csv", "1\t2\t3\n", "tabs"),
    ("p.txt", "1 2 3\n4 5 6\n", "spaces"),
])
def test_a_point_list_separated_otherwise_than_by_commas_says_so(tmp_path, name, text, separator):
    inp = frame(tmp_path)
    (inp / name).write_text(text)
    line = refused(tmp_path, run_args(inp, name), 1,
                   f"{inp / name}: line 1 holds numbers separated by {separator}, not commas", "u,v,depth")
    assert "header" not in line


def test_a_header_that_is_no_header_is_still_named_as_one(tmp_path):
    inp = frame(tmp_path)
    (inp / "p.csv").write_text("u;v;depth\n1;2;3\n")
    refused(tmp_path, run_args(inp, "p.csv"), 1, "header must be u,v,depth, got 'u;v;depth'")


def test_an_npy_of_points_says_it_is_no_depth_map(tmp_path):
    inp = frame(tmp_path)
    np.save(inp / "p.npy", np.array([[1.0, 2.0, 3.0], [4.0, 5.0, 2.5]]))
    refused(tmp_path, run_args(inp, "p.npy"), 1, "sparse depth size 3x2 does not match the RGB image 32x24",
            "N×3 .npy of (u, v, depth) points is no depth map", "CSV")


def test_torch_tensors_numpy_cannot_hold_are_read_or_refused_naming_the_argument():
    torch = pytest.importorskip("torch")
    ref = depthkit.complete(RGB, SP, K, LIN).depth
    bf16 = depthkit.complete(RGB, torch.from_numpy(SP).bfloat16(), K, LIN).depth  # 2.0..2.9 m: bfloat16 rounds them
    assert np.allclose(bf16, depthkit.complete(RGB, torch.from_numpy(SP).bfloat16().float().numpy(), K, LIN).depth)
    for dense in (torch.from_numpy(SP).to_sparse(), torch.from_numpy(SP).to_sparse_csr()):
        assert np.array_equal(depthkit.complete(RGB, dense, K, LIN).depth, ref)
    rgb = torch.from_numpy(RGB).float().div(255).bfloat16()
    assert depthkit.complete(rgb, SP, K, LIN).depth.shape == (H, W)
    with pytest.raises(UsageError, match=r"^sparse: .*a torch tensor on the meta device \(it holds no values\)$"):
        depthkit.complete(RGB, torch.ones(H, W, device="meta"), K, LIN)
    with pytest.raises(UsageError, match=r"^sparse: .*a torch tensor of dtype torch.complex32, which numpy cannot"):
        depthkit.complete(RGB, torch.from_numpy(SP).to(torch.complex32), K, LIN)
    labels = torch.from_numpy(np.ones((H, W), np.int32))
    assert depthkit.complete(RGB, SP, K, LIN, labels=labels).frame.gt_labels.max() == 1  # a plain dtype: as before


@pytest.mark.parametrize("option", [["--simplify", "0.5"], ["--target-faces", "10"], ["--min-piece-faces", "3"]])
def test_mesh_options_on_a_pipeline_without_meshes_are_refused(tmp_path, option):
    inp = frame(tmp_path)
    refused(tmp_path, [*run_args(inp), *option], 2,
            f"{option[0]}: shapes the exported meshes, and no stage of the pipeline makes any (stages: predict.linear)")
    chain = ["load", "--rgb", str(inp / "rgb.png"), "--sparse", str(inp / "sparse.png"), "--intrinsics",
             str(inp / "k.json"), "predict", "--plugin", "linear", "export", *option]
    refused(tmp_path, chain, 2, f"{option[0]}: shapes the exported meshes, and no stage")


def test_mesh_options_on_a_mesh_pipeline_still_shape_the_meshes(tmp_path):
    inp = frame(tmp_path)
    args = [*run_args(inp, pipeline="mesh.yaml"), "--labels", str(inp / "labels.png"), "--no-preview",
            "--simplify", "0.5", "--out", str(tmp_path / "out")]
    done = CliRunner().invoke(main, ["-q", *args])
    assert done.exit_code == 0, done.output
    assert sorted(p.name for p in (tmp_path / "out" / "objects").iterdir()) == ["object_1.ply", "object_2.ply"]


@pytest.mark.parametrize("text, where", [
    ("stages:\n\t- {stage: predict, plugin: linear}\n", "line 2, column 1"),
    ("- {stage: predict,\tplugin: linear}\n", "line 1, column 19"),
])
def test_a_tab_in_a_pipeline_file_is_named(tmp_path, text, where):
    inp = frame(tmp_path)
    (inp / "tab.yaml").write_text(text)
    refused(tmp_path, [*run_args(inp, pipeline="tab.yaml")], 2,
            f"{inp / 'tab.yaml'}: not valid YAML at {where}: a tab character where YAML takes only spaces")
    one_line(CliRunner().invoke(main, ["validate", str(inp / "tab.yaml")]), 2, "a tab character")


def test_a_second_yaml_document_is_named(tmp_path):
    inp = frame(tmp_path)
    (inp / "two.yaml").write_text("- {stage: predict, plugin: linear}\n---\n- {stage: predict, plugin: nearest}\n")
    one_line(CliRunner().invoke(main, ["validate", str(inp / "two.yaml")]), 2,
             "not valid YAML at line 2: a second document after '---'")


def test_too_many_meshes_are_refused_right_after_triangulation(tmp_path, monkeypatch):
    """4×4-pixel segments (48 meshes) above a limit of 40: the refusal came after deform and rasterize had run on
    every mesh (a 22,500-segment 600×600 frame: refused after 17 s, now after 6); the same line, nothing written."""
    inp = frame(tmp_path)
    v, u = np.mgrid[0:H, 0:W]
    write_labels(inp, "labels", ((v // 4) * (W // 4) + u // 4 + 1).astype(np.int32))
    monkeypatch.setattr(outputs, "MAX_OBJECT_FILES", 40)
    ran: list[str] = []
    from depthkit.registry import get

    for stage in ("deform", "rasterize"):
        cls = get(stage, {"deform": "smd", "rasterize": "raycast"}[stage])
        monkeypatch.setattr(cls, "run", lambda self, f, _orig=cls.run: (ran.append(self.stage), _orig(self, f))[1])
    args = [*run_args(inp, pipeline="mesh.yaml"), "--labels", str(inp / "labels.png")]
    refused(tmp_path, args, 1, "48 objects have meshes, above the 40 a frame writes one PLY file each for",
            "--no-meshes")
    assert ran == []  # neither later stage ran
    # --min-piece-faces can still drop objects: the count waits for the export, as before
    refused(tmp_path, [*args, "--min-piece-faces", "1"], 1, "48 objects have meshes, above the 40")
    assert ran == ["deform", "rasterize"]
    done = CliRunner().invoke(main, ["-q", *args, "--no-meshes", "--out", str(tmp_path / "out")])
    assert done.exit_code == 0, done.output  # the depth alone is written
    assert not (tmp_path / "out" / "objects").exists()


def test_after_stage_is_called_after_each_stage_and_checked():
    from depthkit.pipeline import Pipeline

    pipe = Pipeline.from_data(LIN, source="p")
    from depthkit.frame import Frame

    seen: list[bool] = []
    pipe.run(Frame(rgb=RGB, sparse=SP, intrinsics=K), after_stage=lambda f: seen.append(f.result_depth() is not None))
    assert seen == [True]
    with pytest.raises(UsageError, match="^after_stage: expected a function of the frame or None, got int$"):
        pipe.run(Frame(rgb=RGB, sparse=SP, intrinsics=K), after_stage=1)
    with pytest.raises(DataError, match="stop"):
        def stop(f):
            raise DataError("stop")
        pipe.run(Frame(rgb=RGB, sparse=SP, intrinsics=K), after_stage=stop)
