"""Hostile runs, views and leftovers (round 38): each case was a defect before (the docstring of each test says how),
through the Python API or the command line in process (CliRunner); a refusal is one line naming the argument, file
or option, nothing is left at --out (or --save) and the inputs are unchanged.

- a sparse or gt array beyond float32's range with `max_depth=None`: numpy's "RuntimeWarning: overflow encountered
  in cast", then "NaN or infinite" about a finite value; 2e-300 m (an array or a float64 .npy): "every value is 0";
- `--color-max 1e-300`: taken, every depth colour map one colour (exit 0);
- `pipelines show FILE`: "unknown shipped pipeline" as if no file were there; `plugins show predict`: "unknown
  plugin" and every plugin of every stage;
- `load … export --simplify 0.5` on a chain that makes no meshes: "(see 'depthkit load --help')", whose help has no
  --simplify;
- `view` of a valid mesh PLY whose vertices are written `z x y`: "not a readable triangle mesh (… RPly: Aborted by
  user)"; of a PLY of 0 vertices: "not a readable point cloud (… number of vertex <= 0.)"; `--save ''`: "is a
  folder";
- `train --resume-from CKPT --out NEW` of a finished run: "nothing to do", exit 0, and NEW left behind, empty.
"""
from __future__ import annotations

import struct
import warnings
from pathlib import Path

import numpy as np
import pytest
import yaml
from api_frame import LIN, RGB, SP, H, K, W
from cases import tree_hash
from cli_result import one_line
from click.testing import CliRunner
from tiny_inputs import write_gradient_frames

import depthkit
from depthkit.cli.main import main
from depthkit.errors import DataError

ROOM = Path(__file__).resolve().parents[2] / "samples" / "room"
ROOM_INPUTS = ["--rgb", ROOM / "rgb.png", "--sparse", ROOM / "sparse.png", "--intrinsics", ROOM / "intrinsics.json"]


def invoke(*args: object):
    return CliRunner().invoke(main, ["-q", *map(str, args)], catch_exceptions=False)


# -- (a), (b): depths float32 cannot hold ------------------------------------------------------------------------
@pytest.mark.parametrize(("field", "value", "match"), [
    ("sparse", 1e40, r"^sparse: depth 1e\+40 m is beyond what float32 depth maps hold"),
    ("gt", 1e40, r"^gt: depth 1e\+40 m is beyond what float32 depth maps hold"),
    ("sparse", 2e-300, r"^sparse: depth 2e-300 m is below the smallest depth float32 holds .* would read as 0"),
    ("gt", 2e-300, r"^gt: depth 2e-300 m is below the smallest depth float32 holds"),
])
def test_api_depths_beyond_float32_are_named_not_nan_or_zero(field, value, match) -> None:
    """Was numpy's RuntimeWarning and "contains 1 NaN or infinite value(s)" (1e40 with max_depth=None), and "no
    depth samples (every pixel is 0)" for 2e-300 m."""
    sparse = SP.astype(np.float64)
    gt = np.full((H, W), 2.0)
    arr = sparse if field == "sparse" else gt
    if value > 1:
        arr[0, 0] = value
    else:
        arr[arr > 0] = value
    before = arr.copy()
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no numpy RuntimeWarning on the way
        with pytest.raises(DataError, match=match):
            depthkit.complete(RGB, sparse, K, LIN, gt=gt, max_depth=None)
    assert np.array_equal(arr, before)


def test_a_float64_npy_of_tiny_depths_is_named_not_every_value_0(tmp_path) -> None:
    """A float64 .npy of 2e-300 m: "holds no sparse depth samples (every value is 0)"."""
    (tmp_path / "p.yaml").write_text("- {stage: predict, plugin: linear}\n")
    tiny = tmp_path / "s.npy"
    sparse = np.zeros((240, 320))
    sparse[::40, ::40] = 2e-300
    np.save(tiny, sparse)
    before = tree_hash(tmp_path)
    out = tmp_path / "out"
    r = invoke("run", tmp_path / "p.yaml", "--rgb", ROOM / "rgb.png", "--sparse", tiny, "--intrinsics",
               ROOM / "intrinsics.json", "--out", out)
    one_line(r, 1, f"{tiny}: sparse depth 2e-300 m is below the smallest depth float32 holds")
    assert not out.exists() and tree_hash(tmp_path) == before


# -- (c): --color-max ----------------------------------------------------------------------------------------------
def test_a_color_max_of_1e_300_is_refused(tmp_path) -> None:
    """--color-max 1e-300 was taken: every colour map one colour, exit 0."""
    out = tmp_path / "out"
    r = invoke("run", ROOM.parent / "room.yaml", *ROOM_INPUTS, "--color-max", "1e-300", "--out", out)
    one_line(r, 2, "--color-max: expected at least 1e-06 m (1 µm), got 1e-300")
    assert not out.exists()


# -- (d): pipelines show FILE, plugins show STAGE ------------------------------------------------------------------
def test_pipelines_show_of_a_path_says_it_is_a_path(tmp_path) -> None:
    """Was "unknown shipped pipeline '/…/room.yaml'", as if no file were there."""
    line = one_line(invoke("pipelines", "show", ROOM.parent / "room.yaml"), 2, "is a path (a file), not a shipped")
    assert "depthkit validate FILE" in line and "depthkit run FILE" in line
    one_line(invoke("pipelines", "show", tmp_path / "none.yaml"), 2, "is a path (no file there)")
    one_line(invoke("pipelines", "show", "roomx"), 2, "unknown shipped pipeline 'roomx'")


def test_plugins_show_of_a_stage_lists_its_plugins() -> None:
    """Was "unknown plugin 'predict'; installed: segment.felzenszwalb, …" (every stage's plugins)."""
    line = one_line(invoke("plugins", "show", "predict"), 2, "'predict' is a stage, not a plugin; its plugins:")
    assert "predict.linear" in line and "segment." not in line


# -- (e): the chain's export help ----------------------------------------------------------------------------------
def test_a_chain_export_option_error_points_at_exports_help(tmp_path) -> None:
    """--simplify on a chain that makes no meshes said "(see 'depthkit load --help')"."""
    out = tmp_path / "out"
    r = invoke("load", *ROOM_INPUTS, "predict", "--plugin", "linear", "export", "--out", out, "--simplify", "0.5")
    one_line(r, 2, "--simplify: shapes the exported meshes", "load export --help')")
    assert not out.exists()


# -- view: z-first mesh PLYs, empty PLYs ---------------------------------------------------------------------------
V = np.array([[0, 0, 2], [1, 0, 2], [0, 1, 2], [1, 1, 2.5]], float)
RGB4 = np.array([[255, 0, 0], [0, 255, 0], [0, 0, 255], [9, 9, 9]], np.uint8)
FACES = [[0, 1, 2], [1, 3, 2]]


def mesh_ply(path: Path, order: str, fmt: str) -> Path:
    """A 4-vertex, 2-face coloured mesh with its vertex coordinates written in `order` (e.g. 'zxy')."""
    props = [*order, "red", "green", "blue"]
    header = (f"ply\nformat {fmt} 1.0\nelement vertex 4\n"
              + "".join(f"property {'float' if p in 'xyz' else 'uchar'} {p}\n" for p in props)
              + "element face 2\nproperty list uchar int vertex_indices\nend_header\n")
    rows = [[V[i, "xyz".index(p)] if p in "xyz" else RGB4[i, ["red", "green", "blue"].index(p)] for p in props]
            for i in range(4)]
    if fmt == "ascii":
        body = "".join(" ".join(f"{x:g}" for x in row) + "\n" for row in rows)
        body += "".join("3 " + " ".join(map(str, f)) + "\n" for f in FACES)
        path.write_bytes(header.encode() + body.encode())
    else:
        data = b"".join(struct.pack("<fff BBB", *row) for row in rows)
        data += b"".join(struct.pack("<B3i", 3, *f) for f in FACES)
        path.write_bytes(header.encode() + data)
    return path


@pytest.mark.parametrize("fmt", ["binary_little_endian", "ascii"])
def test_view_reads_a_mesh_whose_vertices_are_z_first(tmp_path, fmt) -> None:
    """Was "not a readable triangle mesh (Open3D read no triangles: RPly: Aborted by user)"; now the same preview
    as the x y z file, and the file is not changed."""
    plain = mesh_ply(tmp_path / "xyz.ply", "xyz", fmt)
    zfirst = mesh_ply(tmp_path / "zxy.ply", "zxy", fmt)
    before = zfirst.read_bytes()
    for ply in (plain, zfirst):
        r = invoke("view", ply, "--save", tmp_path / f"{ply.stem}.png")
        assert r.exit_code == 0 and not r.stderr.strip(), r.output
    assert (tmp_path / "zxy.png").read_bytes() == (tmp_path / "xyz.png").read_bytes()
    assert zfirst.read_bytes() == before


def test_view_of_an_empty_ply_says_it_is_empty(tmp_path) -> None:
    """Was "not a readable point cloud (Open3D read no points: [Open3D WARNING] Read PLY failed: number of vertex
    <= 0.)" for a valid file of 0 vertices."""
    empty = tmp_path / "empty.ply"
    empty.write_text("ply\nformat ascii 1.0\nelement vertex 0\nproperty float x\nproperty float y\nproperty float z\n"
                     "end_header\n")
    save = tmp_path / "p.png"
    one_line(invoke("view", empty, "--save", save), 1,
             f"{empty}: an empty PLY (its header declares 0 vertices), so there is no point cloud to draw")
    assert not save.exists()


def test_view_save_of_an_empty_name_says_so(tmp_path) -> None:
    """`--save ''` was "--save : is a folder; give the PNG file to write" (Path('') is the current folder)."""
    ply = mesh_ply(tmp_path / "xyz.ply", "xyz", "ascii")
    for empty in ("", " "):
        one_line(invoke("view", ply, "--save", empty), 2, f"--save {empty!r}: an empty file name")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["xyz.ply"]


# -- train --resume-from a finished run ----------------------------------------------------------------------------
def test_resume_from_a_finished_checkpoint_into_a_new_out_leaves_nothing(tmp_path) -> None:
    """`train --resume-from r/last.pt --out NEW` of a run that had trained all its epochs said "NEW: the run had
    already trained all 1 epoch(s) …; nothing to do" (exit 0) and left NEW behind, empty."""
    data = write_gradient_frames(tmp_path / "frames", 4)
    config = tmp_path / "train.yaml"
    config.write_text(yaml.safe_dump({
        "model": {"name": "ednet", "variant": 32, "base_width": 4}, "loss": "l1", "edges": None, "crop": [48, 32],
        "samples": 30, "batch_size": 2, "epochs": 1, "optimizer": "sgd", "lr": 0.003, "device": "cpu",
        "progress": False, "seed": 0, "threads": 1, "data": str(data)}))
    run = tmp_path / "r"
    assert invoke("train", config, "--out", run).exit_code == 0
    before = tree_hash(run)
    new = tmp_path / "new"
    r = invoke("train", config, "--out", new, "--resume-from", run / "last.pt")
    assert r.exit_code == 0 and not new.exists(), r.output
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and f"checkpoint {run / 'last.pt'}: the run had already trained all 1 epoch(s)" in lines[0]
    assert "nothing written" in lines[0] and tree_hash(run) == before
