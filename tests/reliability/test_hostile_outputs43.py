"""Hostile output places and export options (round 43): what depthkit writes and where, through the command line in
process (CliRunner) and the Python API; each case was a defect before (the docstring of each test says how). A
refusal is one line naming the option or argument, with no output folder left and the inputs unchanged.

- `--out L/../x` where L is a symbolic link to a folder: the run wrote `./x` (the text `L/..` cut away, as
  `os.path.abspath` does), where `mkdir L/../x` makes `x` beside L's target; its checks looked at `./x` too, so
  inputs read as `--rgb L/../inp/rgb.png` (the kernel reads them in L's target's parent) did not protect their
  folder: `--out <that folder> --overwrite` replaced the user's inputs with the outputs (exit 0), and `batch
  --out L/../x` failed with "cannot write there (.../manifest.json: No such file or directory)". Every output
  path is now taken as the kernel resolves it: the run writes beside L's target, the inputs' folder is refused;
- `Completion.save(simplify={"ratio": 0.5})` on a pipeline that makes no mesh: taken, the folder written and
  metrics.json said "faces_before: 0, faces_after: 0" (`--simplify` there is refused); one UsageError naming
  simplify and the stages, as the command line says it;
- `FuseResult.save(dataset_folder, overwrite=True)` (the result of `depthkit.fuse(pipe, dataset)`): the fused
  sequence's own folder was replaced by the fused scene (its RGB, depth and trajectory lost), and the line
  without overwrite said "--out ...: pass --overwrite". The dataset (and a trajectory file it read) is refused as
  `out_dir` or inside it, as `fuse(..., out_dir)` refuses it, in the API's words (`out_dir`, `overwrite=True`);
- `run --depth-png-scale 256`, then `run OUT/pipeline.yaml --out OTHER` ("repeats the run"): the rerun's depth.png
  was in millimetres, four times the numbers of the first, without a word; pipeline.yaml's inputs carry the scale
  depth.png was written at as `depth_png_scale` (the rerun's default --depth-png-scale), so the two depth.png are the
  same. A dataset's own convention (a KITTI run, `--gt-scale 256`) was `gt_scale: 256` beside the float gt.npy,
  which round 43 refuses (no scale applies to metres): that rerun failed; it is `depth_png_scale` too;
- a frame named "n<newline>l" (a file name may hold any byte but / and NUL) broke batch's progress line in two, in a
  log file too, and an ESC in a name reached the terminal as an escape sequence; control characters of the line
  are shown as their escapes (`n\\nl`), so every progress line is whole;
- a path holding a NUL byte from a Python caller (`save("o\\0ut")`, `fuse(..., out_dir)`, `complete("rgb\\0.png")`,
  a trajectory file): "ValueError: embedded null byte" from inside os.stat; one DataError/UsageError naming it;
- `Completion.save("~/x")`: "write 'output folder ~/x' with a space", a shell's advice; it says to pass
  os.path.expanduser('~/x');
- `--out` a mount point (a docker volume `-v ...:/out`, a mounted disk): `run` ran the whole pipeline, then "cannot
  move the new outputs into place (Device or resource busy)", exit 1, and a `batch` rerun there failed so after
  every frame (no rename replaces a mount point). Refused in one line before any work, naming a folder inside it;
  a fresh `batch` still writes into it in place (skipped where no tmpfs can be mounted);
- a `batch` dataset with a frame named `summary.json`, `manifest.json`, `per_frame.csv` (any file the run folder
  holds beside its frames): every frame ran, then "OUT/per_frame.csv: exists and is not a regular file ... not
  replaced", exit 1, a folder of frames with no manifest left; refused before any frame, naming the frame's file;
- `save(p)` / `fuse(..., p)` with an os.PathLike `p` whose path is bytes: a TypeError from inside the checks; one
  UsageError, as for a bytes path;
- `complete("in/rgb.png", ...)`, then `os.chdir(elsewhere)`, then `save(<abs>/in, overwrite=True)`: the result kept
  its input paths relative, which then named elsewhere/in, so the user's input folder was replaced (exit 0); the
  result keeps them absolute (as the kernel resolved them when they were read);
- `predict.file` with `path: preds/{name}.npy` and `run`/`batch`/`fuse --out preds --overwrite`: exit 0, the
  predictions folder replaced by the outputs; a `{name}` template's files are the run's inputs too (read with each
  frame's name), so their folder is refused as --out, as a plain file parameter's is; `Completion.save` knew
  only the RGB, samples, camera and pipeline files, so `save(preds, overwrite=True)` replaced a predict.file
  prediction's folder: the files a stage read are its inputs too;
- an object named "Café" or "Crème brûlée" got `objects/object_1_caf.ply`, `object_2_cr-me-br-l-e.ply` (every
  accented letter cut out of the name); accents are dropped, the letters kept (`object_1_cafe.ply`).
"""
from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import pytest
from cli_frames import digest, invoke, refused
from cli_result import one_line
from tiny_inputs import write_gradient_frames, write_sequence

W, H = 32, 24


def _frame(folder: Path) -> Path:
    """rgb.png, sparse.csv (every 4th pixel of a tilted plane 2 m away) and k.json in `folder`."""
    from depthkit.io.images import write_png

    folder.mkdir(parents=True)
    v, u = np.mgrid[0:H, 0:W]
    write_png(folder / "rgb.png", np.dstack([u * 8, v * 10, np.full_like(u, 90)]).astype(np.uint8))
    rows = [f"{x},{y},{2.0 + 0.01 * x + 0.005 * y:.4f}" for y in range(0, H, 4) for x in range(0, W, 4)]
    (folder / "sparse.csv").write_text("u,v,depth\n" + "\n".join(rows) + "\n")
    (folder / "k.json").write_text(json.dumps({"fx": 40.0, "fy": 40.0, "cx": (W - 1) / 2, "cy": (H - 1) / 2,
                                               "width": W, "height": H}))
    return folder


def _inputs(folder: str) -> list[str]:
    return ["--rgb", f"{folder}/rgb.png", "--sparse", f"{folder}/sparse.csv", "--intrinsics", f"{folder}/k.json"]


# -- (1) `..` after a symbolic link -----------------------------------------------------------------------------------
@pytest.fixture
def linked(tmp_path, monkeypatch):
    """tmp_path/phys/data/{deep, inp (a frame)} and tmp_path/L -> phys/data/deep; the current folder is tmp_path."""
    data = tmp_path / "phys" / "data"
    (data / "deep").mkdir(parents=True)
    _frame(data / "inp")
    (tmp_path / "L").symlink_to(data / "deep")
    monkeypatch.chdir(tmp_path)
    return data


def test_an_out_with_dot_dot_after_a_link_is_written_where_the_kernel_puts_it(tmp_path, linked):
    """Was written to ./x, a folder the user never named (`mkdir L/../x` makes phys/data/x)."""
    result = invoke(tmp_path, "run", tmp_path / "linear.yaml", *_inputs("L/../inp"), "--out", "L/../x")
    assert result.exit_code == 0, result.output
    assert (linked / "x" / "depth.npy").is_file() and not (tmp_path / "x").exists()


def test_inputs_read_through_dot_dot_after_a_link_protect_their_folder(tmp_path, linked):
    """Was exit 0 with --overwrite: the input folder phys/data/inp replaced by the outputs (k.json lost)."""
    before = digest(linked / "inp")
    line = one_line(invoke(tmp_path, "run", tmp_path / "linear.yaml", *_inputs("L/../inp"), "--out",
                           linked / "inp", "--overwrite"), 2, "would replace the folder holding the input")
    assert "L/../inp/rgb.png" in line and digest(linked / "inp") == before


def test_batch_into_an_out_with_dot_dot_after_a_link_runs(tmp_path, linked):
    """Was "--out L/../b: cannot write there (.../L/../b/manifest.json: cannot write it (No such file or
    directory))", exit 1."""
    write_gradient_frames(tmp_path / "ds", 2)
    args = ["batch", tmp_path / "linear.yaml", "--dataset", tmp_path / "ds", "--out", "L/../b"]
    result = invoke(tmp_path, *args)
    assert result.exit_code == 0, result.output
    assert (linked / "b" / "0001" / "depth.npy").is_file() and not (tmp_path / "b").exists()
    assert invoke(tmp_path, *args, "--resume").exit_code == 0  # the folder it wrote is the one it continues


# -- (2) Completion.save(simplify=...) on a pipeline without meshes ---------------------------------------------------
def test_save_refuses_simplify_when_the_pipeline_makes_no_mesh(tmp_path):
    """Was taken: the folder written, metrics.json `mesh_simplification` 0 -> 0 faces."""
    from api_frame import LIN, RGB, SP, K

    import depthkit
    from depthkit.errors import UsageError

    result = depthkit.complete(RGB, SP, K, pipeline=LIN)
    for simplify in ({"ratio": 0.5}, {"target_faces": 10}, {"min_component_faces": 3}):
        with pytest.raises(UsageError, match=r"^simplify: shapes the exported meshes, and no stage of the pipeline "
                                             r"makes any \(stages: predict.linear\)"):
            result.save(tmp_path / "out", simplify=simplify)
        assert not (tmp_path / "out").exists()
    assert (tmp_path / "out") in [p.parent for p in result.save(tmp_path / "out", simplify={"ratio": None})]


# -- (3) FuseResult.save into the dataset it fused --------------------------------------------------------------------
def test_a_fused_result_is_never_saved_over_its_dataset(tmp_path):
    """Was: save(seq, overwrite=True) replaced the sequence folder with the fused scene; save(seq) said "--out"."""
    import depthkit
    from depthkit.errors import UsageError
    from depthkit.fusion import FusionSettings

    seq, _ = write_sequence(tmp_path)
    before = digest(seq)
    result = depthkit.fuse([{"stage": "predict", "plugin": "linear"}], seq, settings=FusionSettings(min_views=1),
                           progress=False)
    for target, overwrite, needle in ((seq, True, "would replace the input folder"),
                                      (seq, False, "would replace the input folder"),
                                      (tmp_path, True, "would replace the input folder"),
                                      (seq / "rgb", True, "even overwrite=True does not replace it there")):
        with pytest.raises(UsageError, match=f"^out_dir {target}: ") as err:
            result.save(target, overwrite=overwrite)
        assert needle in str(err.value) and "--" not in str(err.value)
    assert digest(seq) == before and sorted(os.listdir(tmp_path)) == ["seq"]
    assert (result.save(tmp_path / "fused") / "scene.ply").is_file()


# -- (4) pipeline.yaml of a run with --depth-png-scale ---------------------------------------------------------------
def test_the_rerun_of_pipeline_yaml_writes_depth_png_at_the_scale_of_the_run(tmp_path):
    """`run --depth-png-scale 256` then `run OUT/pipeline.yaml`: the rerun's depth.png was in millimetres (its
    metrics.json said depth_png_scale 1000), not the 1/256 m of the run it repeats."""
    import cv2

    _frame(tmp_path / "in")
    first = invoke(tmp_path, "run", tmp_path / "linear.yaml", *_inputs(str(tmp_path / "in")), "--out",
                   tmp_path / "a", "--depth-png-scale", "256")
    assert first.exit_code == 0, first.output
    again = invoke(tmp_path, "run", tmp_path / "a" / "pipeline.yaml", "--out", tmp_path / "b")
    assert again.exit_code == 0, again.output
    png = [cv2.imread(str(tmp_path / d / "depth.png"), cv2.IMREAD_UNCHANGED) for d in "ab"]
    assert np.array_equal(png[0], png[1]) and 500 < png[0].max() < 650  # 2.0 .. 2.4 m x 256, not mm
    assert json.loads((tmp_path / "b" / "metrics.json").read_text())["depth_png_scale"] == 256.0


def test_the_rerun_of_a_kitti_style_run_keeps_its_depth_png_scale(tmp_path):
    """A run whose ground truth is a 1/256 m PNG (`--gt-scale 256`, KITTI) wrote `gt_scale: 256` beside its float
    gt.npy in pipeline.yaml, which a float .npy never takes (refused since round 43): the rerun failed. The scale is
    now `inputs: depth_png_scale`, the rerun's default --depth-png-scale; a value there that is no scale is refused
    naming the file."""
    import cv2

    from depthkit.io.images import write_png

    folder = _frame(tmp_path / "in")
    v, u = np.mgrid[0:H, 0:W]
    write_png(folder / "gt.png", np.round((2.0 + 0.01 * u + 0.005 * v) * 256).astype(np.uint16))
    first = invoke(tmp_path, "run", tmp_path / "linear.yaml", *_inputs(str(folder)), "--gt", folder / "gt.png",
                   "--gt-scale", "256", "--out", tmp_path / "a")
    assert first.exit_code == 0, first.output
    text = (tmp_path / "a" / "pipeline.yaml").read_text()
    assert "depth_png_scale: 256.0" in text and "gt_scale" not in text and "sparse_scale" not in text
    again = invoke(tmp_path, "run", tmp_path / "a" / "pipeline.yaml", "--out", tmp_path / "b")
    assert again.exit_code == 0, again.output
    png = [cv2.imread(str(tmp_path / d / "depth.png"), cv2.IMREAD_UNCHANGED) for d in "ab"]
    assert np.array_equal(png[0], png[1]) and 500 < png[0].max() < 650
    (tmp_path / "a" / "bad.yaml").write_text(text.replace("depth_png_scale: 256.0", "depth_png_scale: -3"))
    refused(tmp_path, folder, 2, ["run", tmp_path / "a" / "bad.yaml", "--out", tmp_path / "out"],
            "bad.yaml: input 'depth_png_scale': expected a depth scale")


# -- (5) a frame name with control characters on the progress line ----------------------------------------------------
def test_a_frame_name_with_a_newline_or_escape_keeps_each_progress_line_whole(tmp_path):
    """A frame "n<newline>l" printed "batch: [...] 2/3 ... n" and a line "l" (and an ESC reached the terminal)."""
    from click.testing import CliRunner

    from depthkit.cli.main import main

    ds = write_gradient_frames(tmp_path / "ds", 2)
    for sub in ("rgb", "depth"):
        (ds / sub / "0001.png").rename(ds / sub / "n\nl\x1b[2J.png")
    (tmp_path / "linear.yaml").write_text("- {stage: predict, plugin: linear}\n")
    result = CliRunner().invoke(main, ["batch", str(tmp_path / "linear.yaml"), "--dataset", str(ds), "--out",
                                       str(tmp_path / "out"), "--no-meshes"])
    assert result.exit_code == 0, result.output
    lines = result.stderr.splitlines()
    assert all(ln.startswith(("batch: ", "depthkit: ")) for ln in lines), lines
    assert any(ln.endswith("  n\\nl\\x1b[2J") for ln in lines) and "\x1b" not in result.stderr
    assert (tmp_path / "out" / "n\nl\x1b[2J" / "depth.npy").is_file()


# -- (6) a Python caller's output folder: a NUL byte, an unexpanded '~' ------------------------------------------------
@pytest.mark.parametrize("call", ["save", "fuse", "rgb"])
def test_a_path_with_a_nul_byte_is_one_error_naming_it(tmp_path, monkeypatch, call):
    """Was "ValueError: embedded null byte" from os.stat / os.path.realpath (save, fuse's out_dir, complete's rgb)."""
    from api_frame import LIN, RGB, SP, K

    import depthkit
    from depthkit.errors import DepthkitError

    monkeypatch.chdir(tmp_path)
    _frame(tmp_path / "in")
    with pytest.raises(DepthkitError, match=r"holds a NUL byte \(\\x00\), which no file or folder name can hold"):
        if call == "save":
            depthkit.complete(RGB, SP, K, pipeline=LIN).save("o\0ut")
        elif call == "fuse":
            depthkit.fuse(LIN, write_sequence(tmp_path)[0], "o\0ut", progress=False)
        else:
            depthkit.complete("in/rgb\0.png", "in/sparse.csv", "in/k.json", pipeline=LIN)
    assert sorted(os.listdir(tmp_path)) == (["in", "seq"] if call == "fuse" else ["in"])


def test_save_to_an_unexpanded_home_folder_tells_python_how_to_expand_it(tmp_path, monkeypatch):
    """Was "...(a shell expands it only at the start of a word, not after '='): write 'output folder ~/x' with a
    space", advice for a shell the Python caller never used."""
    from api_frame import LIN, RGB, SP, K

    import depthkit
    from depthkit.errors import UsageError

    monkeypatch.chdir(tmp_path)
    with pytest.raises(UsageError, match=r"^output folder ~/x: starts with '~', which Python does not expand to a "
                                         r"home folder; pass os.path.expanduser\('~/x'\), or the full path$"):
        depthkit.complete(RGB, SP, K, pipeline=LIN).save("~/x")
    assert not os.listdir(tmp_path)


# -- (7) --out a mount point --------------------------------------------------------------------------------------
@pytest.fixture
def mount_point(tmp_path):
    """tmp_path/mnt with a small tmpfs mounted on it (skipped where this process may not mount one)."""
    import subprocess

    mnt = tmp_path / "mnt"
    mnt.mkdir()
    if subprocess.run(["mount", "-t", "tmpfs", "-o", "size=8m", "tmpfs", str(mnt)], capture_output=True).returncode:
        pytest.skip("cannot mount a tmpfs here (needs root)")
    try:
        yield mnt
    finally:
        subprocess.run(["umount", str(mnt)], capture_output=True)


def test_an_out_that_is_a_mount_point_is_refused_before_the_work(tmp_path, mount_point):
    """`run --out /out` (a docker volume, a mounted disk) ran the whole pipeline, then "cannot move the new outputs
    into place (Device or resource busy)", exit 1; a batch rerun there failed so after every frame. Refused in one
    line before any work, naming a folder inside it; a fresh batch still writes into it in place."""
    _frame(tmp_path / "in")
    run = ["run", tmp_path / "linear.yaml", *_inputs(str(tmp_path / "in"))]
    one_line(invoke(tmp_path, *run, "--out", mount_point), 2, f"--out {mount_point}: is a mount point",
             f"write to a folder inside it, e.g. {mount_point}/run")
    assert not os.listdir(mount_point)
    write_gradient_frames(tmp_path / "ds", 2)
    batch = ["batch", tmp_path / "linear.yaml", "--dataset", tmp_path / "ds", "--no-meshes", "--out", mount_point]
    assert invoke(tmp_path, *batch).exit_code == 0  # fresh: written in place, as before
    assert (mount_point / "0001" / "depth.npy").is_file()
    before = digest(mount_point)
    one_line(invoke(tmp_path, *batch), 2, "is a mount point")  # a rerun is staged beside it
    assert digest(mount_point) == before
    assert invoke(tmp_path, *run, "--out", mount_point / "run").exit_code == 0
    assert not [p for p in os.listdir(tmp_path) if "depthkit" in p]


# -- (8) a batch frame named like a file of the run folder -------------------------------------------------------------
@pytest.mark.parametrize("name", ["summary.json", "manifest.json", "per_frame.csv"])
def test_a_batch_frame_named_like_a_run_file_is_refused_before_any_frame(tmp_path, name):
    """Every frame ran, then "OUT/per_frame.csv: exists and is not a regular file ... not replaced", exit 1, and the
    folder was left with the frames and no manifest (a frame "manifest.json" took the manifest's place)."""
    ds = write_gradient_frames(tmp_path / "ds", 2)
    for sub in ("rgb", "depth"):
        (ds / sub / "0001.png").rename(ds / sub / f"{name}.png")
    before = digest(ds)
    one_line(invoke(tmp_path, "batch", tmp_path / "linear.yaml", "--dataset", ds, "--out", tmp_path / "out"), 1,
             f"{ds}/rgb/{name}.png: frame '{name}' would be written to the folder OUT/{name}",
             "rename the frame's files")
    assert not (tmp_path / "out").exists() and digest(ds) == before
    assert invoke(tmp_path, "evaluate", tmp_path / "linear.yaml", "--dataset", ds, "--out",
                  tmp_path / "ev").exit_code == 0  # its frames live in frames/NAME


class _BytesPath:
    """An os.PathLike whose path is bytes (os.fspath gives b"out")."""

    def __fspath__(self) -> bytes:
        return b"out"


@pytest.mark.parametrize("call", ["save", "fuse"])
def test_an_output_folder_path_like_giving_bytes_is_one_usage_error(tmp_path, monkeypatch, call):
    """Was "TypeError: a bytes-like object is required, not 'str'" (save) or "argument should be a str object or an
    os.PathLike object returning str" (fuse), from inside the checks."""
    from api_frame import LIN, RGB, SP, K

    import depthkit
    from depthkit.errors import UsageError

    monkeypatch.chdir(tmp_path)
    with pytest.raises(UsageError, match="expected a folder path \\(str or Path\\).*, got a path-like object giving "
                                         "bytes$"):
        if call == "save":
            depthkit.complete(RGB, SP, K, pipeline=LIN).save(_BytesPath())
        else:
            depthkit.fuse(LIN, write_sequence(tmp_path)[0], _BytesPath(), progress=False)
    assert not (tmp_path / "out").exists()


def test_save_after_a_chdir_still_protects_the_folder_of_relative_inputs(tmp_path, monkeypatch):
    """complete("in/rgb.png", ...), os.chdir(elsewhere), save(<tmp>/in, overwrite=True): the relative inputs now named
    elsewhere/in, so the user's input folder was replaced by the outputs (k.json lost), exit 0."""
    import depthkit
    from depthkit.errors import UsageError

    monkeypatch.chdir(tmp_path)
    _frame(tmp_path / "in")
    (tmp_path / "elsewhere").mkdir()
    before = digest(tmp_path / "in")
    result = depthkit.complete("in/rgb.png", "in/sparse.csv", "in/k.json",
                               pipeline=[{"stage": "predict", "plugin": "linear"}])
    monkeypatch.chdir(tmp_path / "elsewhere")
    with pytest.raises(UsageError, match=f"would replace the folder holding the input {tmp_path}/in/rgb.png"):
        result.save(tmp_path / "in", overwrite=True)
    assert digest(tmp_path / "in") == before


# -- (9) the folder of a `{name}` file a stage reads -----------------------------------------------------------------
@pytest.mark.parametrize("command", ["run", "batch"])
def test_the_folder_of_a_predict_file_name_template_is_never_replaced(tmp_path, command):
    """predict.file `path: preds/{name}.npy` with `--out preds --overwrite`: exit 0, the predictions folder replaced
    by the outputs (every other prediction lost); the template's files were not taken for inputs."""
    preds = tmp_path / "preds"
    preds.mkdir()
    names = ["in"] if command == "run" else ["0000", "0001"]
    for name in names:
        np.save(preds / f"{name}.npy", np.full((H, W) if command == "run" else (36, 48), 2.0, np.float32))
    np.save(preds / "other.npy", np.zeros(3))
    (tmp_path / "pf.yaml").write_text(f"- {{stage: predict, plugin: file, params: {{path: '{preds}/{{name}}.npy'}}}}\n")
    if command == "run":
        args = ["run", tmp_path / "pf.yaml", *_inputs(str(_frame(tmp_path / "in")))]
    else:
        args = ["batch", tmp_path / "pf.yaml", "--dataset", write_gradient_frames(tmp_path / "ds", 2)]
    before = digest(preds)
    one_line(invoke(tmp_path, *args, "--out", preds, "--overwrite"), 2,
             f"--out {preds}: would replace the folder holding the input {preds}/{names[0]}.npy")
    assert digest(preds) == before
    assert invoke(tmp_path, *args, "--out", tmp_path / "out").exit_code == 0


def test_save_never_replaces_the_folder_of_a_file_a_stage_read(tmp_path):
    """complete(pipeline=[predict.file path: preds/p.npy]).save(preds, overwrite=True) replaced the predictions: the
    result knew the RGB, samples, camera and pipeline files only."""
    from api_frame import RGB, SP, K

    import depthkit
    from depthkit.errors import UsageError

    preds = tmp_path / "preds"
    preds.mkdir()
    np.save(preds / "p.npy", np.full(RGB.shape[:2], 2.0, np.float32))
    np.save(preds / "other.npy", np.zeros(3))
    before = digest(preds)
    result = depthkit.complete(RGB, SP, K, pipeline=[{"stage": "predict", "plugin": "file",
                                                      "params": {"path": str(preds / "p.npy")}}])
    with pytest.raises(UsageError, match=f"would replace the folder holding the input {preds}/p.npy"):
        result.save(preds, overwrite=True)
    assert digest(preds) == before


# -- (10) accented object names in the PLY file names ----------------------------------------------------------------
def test_an_accented_object_name_keeps_its_letters_in_the_ply_name(tmp_path):
    """`names: {1: Café, 2: Crème brûlée}` wrote objects/object_1_caf.ply and object_2_cr-me-br-l-e.ply."""
    from api_frame import RGB, SP, K, U

    import depthkit

    labels = np.where(U < 16, 1, 2).astype(np.int32)
    stages = [{"stage": "segment", "plugin": "labels", "params": {"names": {1: "Café", 2: "Crème brûlée"}}},
              {"stage": "predict", "plugin": "linear"}, {"stage": "project", "plugin": "pinhole"},
              {"stage": "triangulate", "plugin": "grid"}, {"stage": "deform", "plugin": "none"},
              {"stage": "rasterize", "plugin": "raycast"}]
    result = depthkit.complete(RGB, SP, K, pipeline=stages, labels=labels)
    result.save(tmp_path / "out")
    assert sorted(os.listdir(tmp_path / "out" / "objects")) == ["object_1_cafe.ply", "object_2_creme-brulee.ply"]
    assert json.loads((tmp_path / "out" / "labels.json").read_text()) == {"1": "Café", "2": "Crème brûlée"}
