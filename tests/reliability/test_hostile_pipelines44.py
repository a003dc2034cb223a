"""Hostile pipeline specs and run folders' pipeline.yaml (round 44): each case was a defect before; the docstring
of each test says how.

- `depthkit.complete(..., pipeline=FILE)` with the file's `inputs: {sparse_scale: 5000}` (or `gt_scale`): the
  scale was ignored without a word, a TUM depth PNG read as millimetres (2.32 m for 0.464 m), where `depthkit run
  FILE --sparse x.png` applies it; it is the default of the keyword now, and refused with an array or a point
  list (metres) as the keyword is, naming the file. `Completion.save` of a run folder's pipeline.yaml written at
  `--depth-png-scale 256` wrote depth.png in millimetres; it takes the folder's `depth_png_scale`, as `run` does;
- `depthkit run OUT/pipeline.yaml --out OTHER` of a `--max-side` run whose pipeline reads a file of the input size
  (`predict.file` path, `segment.labels` path) was refused ("pred.npy is 48x36, the image is 24x18"): the folder
  holds the shrunk inputs, and nothing said they had been shrunk. pipeline.yaml records `original_size` now, and
  the rerun shrinks such a file as the first run did (the same depth), and so does `depthkit.complete` given that
  pipeline.yaml and the folder's files; a bad `original_size` is one line;
- `predict.file` with `scale: 5000` (or tum, 1) and a float .npy, whose values are metres: the scale was ignored
  without a word (exit 0, the prediction as the file holds it), where --sparse-scale with a float .npy is refused;
  refused now at validate and run, naming the parameter and the file. An integer .npy still takes the scale, and
  the default scale (1000, mm) a float one;
- `run --gt-scale 5000` with no --gt (nor a gt input in the pipeline file), `load ... --gt-scale 5000` with no --gt,
  and `run --samples 20 --gt gt.png --sparse-scale 5000` (the samples drawn from --gt, in metres): the scale was
  ignored without a word, exit 0; refused in one line naming the option and why, no --out left. A pipeline file's
  `inputs: {sparse_scale: 5000}` with `--sparse points.csv` (metres) was refused as "--sparse-scale: ...", an
  option not given, and `validate` of a file whose own `inputs` held that pair passed it; the line names the
  file's input, from `validate` and `run` alike;
- `--set segment=felzenszwalb` on samples/nyu.yaml (whose segment stage is felzenszwalb with scale 200, sigma 0.8,
  min_size 50), `--set predict=guided` on a guided stage with `use: labels`: the "swap" to the plugin the stage
  runs already dropped the file's parameters for the defaults without a word (use: auto, spacing 1); refused now
  when it would drop any (a stage without parameters swaps as before), also as `complete(segment="...")`;
- `segment.torch-model` with `background: 2` and a TorchScript network scoring 2 classes (0, 1): taken, the
  setting changing nothing (no pixel is class 2, nothing became background); refused when the network's scores
  show it (exit 1, one line naming the parameter and the classes), no --out left;
- a pipeline file's `inputs: {rgb: ~/rgb.png}` (no shell expands it) said "input 'rgb': FOLDER/~/rgb.png not found",
  a path nobody wrote, with no word about '~' (a plugin's `path: ~/x` says "'~' is not expanded ... write /home/...");
  the line shows the path as typed and the same hint (one helper, depthkit.io.paths.tilde_note).
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from cases import write_frame
from cli_frames import digest, invoke
from cli_result import one_line

import depthkit
from depthkit.errors import UsageError


@pytest.fixture(scope="module")
def frame(tmp_path_factory) -> Path:
    folder = tmp_path_factory.mktemp("pipes44") / "in"
    write_frame(folder)
    np.save(folder / "pred.npy", np.linspace(1.5, 2.5, 36 * 48, dtype=np.float32).reshape(36, 48))
    return folder


def inputs(frame: Path, sparse: str = "sparse.csv") -> list:
    return ["--rgb", frame / "rgb.png", "--sparse", frame / sparse, "--intrinsics", frame / "k.json"]


def ran(tmp_path: Path, *args) -> Path:
    result = invoke(tmp_path, *args)
    assert result.exit_code == 0, result.output
    return Path(args[args.index("--out") + 1])


# -- (1) complete() and a pipeline file's scales -------------------------------------------------------------------
def test_complete_takes_a_pipeline_files_sparse_scale_as_run_does(frame, tmp_path) -> None:
    """The file's sparse_scale was ignored by complete (2.32 m where run read 0.464 m)."""
    pipe = tmp_path / "p.yaml"
    pipe.write_text("inputs: {sparse_scale: 5000}\nstages: [{type: predict.linear}]\n")
    out = ran(tmp_path, "run", pipe, *inputs(frame, "sparse.png"), "--out", tmp_path / "out")
    got = depthkit.complete(frame / "rgb.png", frame / "sparse.png", frame / "k.json", pipeline=pipe).depth
    keyword = depthkit.complete(frame / "rgb.png", frame / "sparse.png", frame / "k.json",
                                pipeline=[{"type": "predict.linear"}], sparse_scale=5000).depth
    assert np.allclose(got, np.load(out / "depth.npy")) and np.allclose(got, keyword)
    assert abs(float(np.median(got)) - 0.464) < 0.01
    # the keyword still wins over the file
    mm = depthkit.complete(frame / "rgb.png", frame / "sparse.png", frame / "k.json", pipeline=pipe, sparse_scale=1000)
    assert abs(float(np.median(mm.depth)) - 2.32) < 0.05


@pytest.mark.parametrize("sparse", ["csv", "array"])
def test_a_pipeline_files_scale_with_metres_is_refused_naming_the_file(frame, tmp_path, sparse) -> None:
    """A scale that applies to no depth PNG is refused as the keyword is, naming the pipeline file."""
    pipe = tmp_path / "p.yaml"
    pipe.write_text("inputs: {sparse_scale: 5000}\nstages: [{type: predict.linear}]\n")
    given = frame / "sparse.csv" if sparse == "csv" else np.zeros((36, 48), np.float32)
    with pytest.raises(UsageError, match=r"sparse_scale: only applies to a depth PNG.*given in .*p\.yaml's inputs"):
        depthkit.complete(frame / "rgb.png", given, frame / "k.json", pipeline=pipe)


def test_complete_takes_a_pipeline_files_gt_scale(frame, tmp_path) -> None:
    """gt_scale of the file was ignored too: the metrics compared against a ground truth read at 1000."""
    pipe = tmp_path / "p.yaml"
    pipe.write_text("inputs: {gt_scale: 500}\nstages: [{type: predict.linear}]\n")
    at_file = depthkit.complete(frame / "rgb.png", frame / "sparse.csv", frame / "k.json", pipeline=pipe,
                                gt=frame / "gt.png").frame.gt
    at_mm = depthkit.complete(frame / "rgb.png", frame / "sparse.csv", frame / "k.json", pipeline=pipe,
                              gt=frame / "gt.png", gt_scale=1000).frame.gt
    assert np.allclose(at_file, 2 * at_mm)


def test_save_writes_depth_png_at_the_run_folders_scale(frame, tmp_path) -> None:
    """save() of a `--depth-png-scale 256` folder's pipeline.yaml wrote depth.png at 1000 (run: 256)."""
    from depthkit.io.images import read_depth

    first = ran(tmp_path, "run", tmp_path / "linear.yaml", *inputs(frame), "--out", tmp_path / "o1",
                "--depth-png-scale", "256")
    result = depthkit.complete(first / "rgb.png", first / "sparse.csv", first / "intrinsics.json",
                               pipeline=first / "pipeline.yaml")
    result.save(tmp_path / "o2")
    again = ran(tmp_path, "run", first / "pipeline.yaml", "--out", tmp_path / "o3")
    for folder in (tmp_path / "o2", again):
        assert np.allclose(read_depth(folder / "depth.png", 256), read_depth(first / "depth.png", 256))


# -- (2) a --max-side run's folder rerun with a stage file of the input size ---------------------------------------
@pytest.mark.parametrize("stages", [
    "- {type: predict.file, path: PRED}\n",
    "- {type: segment.labels, path: LABELS}\n- {type: predict.guided}\n",
])
def test_rerun_of_a_max_side_folder_shrinks_a_stage_file_again(frame, tmp_path, stages) -> None:
    """The rerun was refused: "predict.file: pred.npy is 48x36, the image is 24x18"."""
    pipe = tmp_path / "p.yaml"
    pipe.write_text(stages.replace("PRED", str(frame / "pred.npy")).replace("LABELS", str(frame / "labels.png")))
    first = ran(tmp_path, "run", pipe, *inputs(frame), "--out", tmp_path / "o1", "--max-side", "24")
    assert "original_size:\n  - 48\n  - 36\n" in (first / "pipeline.yaml").read_text()
    before = digest(first)
    second = ran(tmp_path, "run", first / "pipeline.yaml", "--out", tmp_path / "o2")
    third = ran(tmp_path, "run", second / "pipeline.yaml", "--out", tmp_path / "o3")
    depth = np.load(first / "depth.npy")
    assert depth.shape == (18, 24) and digest(first) == before
    assert np.array_equal(depth, np.load(second / "depth.npy")) and np.array_equal(depth, np.load(third / "depth.npy"))
    api = depthkit.complete(first / "rgb.png", first / "sparse.csv", first / "intrinsics.json",
                            pipeline=first / "pipeline.yaml").depth
    assert np.array_equal(depth, api)


def test_a_run_without_max_side_writes_no_original_size(frame, tmp_path) -> None:
    first = ran(tmp_path, "run", tmp_path / "linear.yaml", *inputs(frame), "--out", tmp_path / "o1")
    assert "original_size" not in (first / "pipeline.yaml").read_text()


@pytest.mark.parametrize("value", ["48x36", "[48]", "[0, 36]", "[48.5, 36]", "[true, 36]", "{w: 48}"])
def test_a_bad_original_size_is_one_line(frame, tmp_path, value) -> None:
    pipe = tmp_path / "p.yaml"
    pipe.write_text(f"inputs: {{original_size: {value}}}\nstages: [{{type: predict.linear}}]\n")
    before = digest(frame)
    one_line(invoke(tmp_path, "validate", pipe), 2, "p.yaml: input 'original_size' must be [width, height]")
    one_line(invoke(tmp_path, "run", pipe, *inputs(frame), "--out", tmp_path / "out"), 2, "original_size")
    assert not (tmp_path / "out").exists() and digest(frame) == before


# -- (3) predict.file's scale with a float .npy ------------------------------------------------------------------
@pytest.mark.parametrize("scale", ["5000", "tum", "1"])
def test_predict_file_scale_on_a_float_npy_is_refused(frame, tmp_path, scale) -> None:
    """`scale: 5000` with a float .npy (metres) was ignored: exit 0, the prediction as the file holds it."""
    pipe = tmp_path / "p.yaml"
    pipe.write_text(f"- {{type: predict.file, path: {frame / 'pred.npy'}, scale: '{scale}'}}\n")
    before = digest(frame)
    needles = ("predict.file: parameter 'scale'", "pred.npy is a float .npy, whose values are metres")
    line = one_line(invoke(tmp_path, "validate", pipe), 2, *needles)
    assert one_line(invoke(tmp_path, "run", pipe, *inputs(frame), "--out", tmp_path / "out"), 2) == line
    assert not (tmp_path / "out").exists() and digest(frame) == before


@pytest.mark.parametrize("scale, expected", [("1000", 2000 / 1000), ("mm", 2000 / 1000), ("5000", 2000 / 5000)])
def test_predict_file_scale_still_reads_an_integer_npy_and_the_default_a_float_one(frame, tmp_path, scale,
                                                                                   expected) -> None:
    np.save(tmp_path / "int.npy", np.full((36, 48), 2000, np.int32))
    got = depthkit.complete(frame / "rgb.png", frame / "sparse.csv", frame / "k.json", pipeline=[
        {"type": "predict.file", "path": str(tmp_path / "int.npy"), "scale": scale}]).frame.depth_pred
    assert np.allclose(got, expected)
    metres = depthkit.complete(frame / "rgb.png", frame / "sparse.csv", frame / "k.json", pipeline=[
        {"type": "predict.file", "path": str(frame / "pred.npy"), "scale": scale if scale != "5000" else "nyu"}])
    assert np.allclose(metres.frame.depth_pred, np.load(frame / "pred.npy"))


# -- (4) a depth scale option that applies to nothing --------------------------------------------------------------
@pytest.mark.parametrize("args, needles", [
    (["run", "LINEAR", "--sparse", "SPARSE", "--gt-scale", "5000"],
     ("--gt-scale 5000: sets the depth scale of the ground truth, and no --gt was given (nor a 'gt' input",)),
    (["load", "--sparse", "SPARSE", "--gt-scale", "tum", "predict", "--plugin", "linear", "export"],
     ("--gt-scale tum: sets the depth scale of the ground truth, and no --gt was given; give --gt",)),
    (["run", "LINEAR", "--gt", "GT", "--samples", "20", "--sparse-scale", "5000"],
     ("--sparse-scale 5000: sets the depth scale of --sparse, and --samples draws the samples from --gt",)),
    (["run", "LINEAR", "--gt", "GT", "--sampler", "lidar", "--sparse-scale", "5000"],
     ("and --sampler lidar draws the samples",)),
])
def test_a_scale_option_that_applies_to_nothing_is_refused(frame, tmp_path, args, needles) -> None:
    """Each was exit 0, the scale ignored."""
    swap = {"LINEAR": tmp_path / "linear.yaml", "SPARSE": frame / "sparse.csv", "GT": frame / "gt.png"}
    args = [swap.get(a, a) for a in args]
    args[args.index("--sparse" if "--sparse" in args else "--gt"):0] = ["--rgb", frame / "rgb.png", "--intrinsics",
                                                                           frame / "k.json"]
    before = digest(frame)
    one_line(invoke(tmp_path, *args, "--out", tmp_path / "out"), 2, *needles)
    assert not (tmp_path / "out").exists() and digest(frame) == before


def test_the_scale_options_with_what_they_apply_to_still_run(frame, tmp_path) -> None:
    ran(tmp_path, "run", tmp_path / "linear.yaml", *inputs(frame), "--gt", frame / "gt.png", "--gt-scale", "1000",
        "--out", tmp_path / "o1")
    ran(tmp_path, "run", tmp_path / "linear.yaml", *inputs(frame, "sparse.png"), "--sampler", "dataset", "--samples",
        "20", "--sparse-scale", "1000", "--out", tmp_path / "o2")
    room = tmp_path / "p.yaml"  # the pipeline file's gt input takes the command line's --gt-scale
    room.write_text(f"inputs: {{gt: {frame / 'gt.png'}}}\nstages: [{{type: predict.linear}}]\n")
    ran(tmp_path, "run", room, *inputs(frame), "--gt-scale", "1000", "--out", tmp_path / "o3")


@pytest.mark.parametrize("key, given", [("sparse_scale", "--sparse"), ("gt_scale", "--gt")])
def test_a_pipeline_files_scale_with_a_metres_file_names_the_file(frame, tmp_path, key, given) -> None:
    """Was "--sparse-scale: only applies to a depth PNG ...", naming an option the command line did not give."""
    np.save(tmp_path / "metres.npy", np.full((36, 48), 2.0, np.float32))
    pipe = tmp_path / "p.yaml"
    pipe.write_text(f"inputs: {{{key}: 5000}}\nstages: [{{type: predict.linear}}]\n")
    args = [*inputs(frame), "--gt", tmp_path / "metres.npy"] if given == "--gt" else \
        ["--rgb", frame / "rgb.png", "--sparse", tmp_path / "metres.npy", "--intrinsics", frame / "k.json"]
    line = one_line(invoke(tmp_path, "run", pipe, *args, "--out", tmp_path / "out"), 2,
                    f"{key}: only applies to a depth PNG", f"got {key}=5000 (given in {pipe}'s inputs)")
    assert "--" not in line.split("(given in")[0] and not (tmp_path / "out").exists()


def test_validate_refuses_a_pipeline_files_scale_with_its_own_metres_input(frame, tmp_path) -> None:
    """validate passed a file whose inputs pair sparse: points.csv with sparse_scale: 5000, which run refuses."""
    pipe = tmp_path / "p.yaml"
    pipe.write_text(f"inputs: {{rgb: {frame / 'rgb.png'}, sparse: {frame / 'sparse.csv'}, intrinsics: "
                    f"{frame / 'k.json'}, sparse_scale: 5000}}\nstages: [{{type: predict.linear}}]\n")
    line = one_line(invoke(tmp_path, "validate", pipe), 2, "sparse_scale: only applies", f"given in {pipe}'s inputs")
    assert one_line(invoke(tmp_path, "run", pipe, "--out", tmp_path / "out"), 2) == line


# -- (5) a swap to the plugin the stage runs already -------------------------------------------------------------
@pytest.mark.parametrize("pipe, swap, kept", [
    ("nyu", "segment=felzenszwalb", "(min_size, scale, sigma)"),
    ("GUIDED", "predict=guided", "(spacing, use)"),
    ("GUIDED", "predict.guided=guided", "(spacing, use)"),
])
def test_a_swap_to_the_same_plugin_that_would_drop_its_parameters_is_refused(tmp_path, pipe, swap, kept) -> None:
    """Was exit 0 with the stage's parameters from the file replaced by the defaults."""
    guided = tmp_path / "g.yaml"
    guided.write_text("- {type: segment.felzenszwalb}\n- {type: predict.guided, use: labels, spacing: 3}\n")
    one_line(invoke(tmp_path, "validate", guided if pipe == "GUIDED" else pipe, "--set", swap), 2,
             f"--set '{swap}': stage ", " already, with parameters " + kept + " that a swap would drop")


def test_a_swap_to_the_same_plugin_without_parameters_and_a_real_swap_still_run(frame, tmp_path) -> None:
    result = invoke(tmp_path, "validate", tmp_path / "linear.yaml", "--set", "predict=linear")
    assert result.exit_code == 0 and "predict.linear(robust=True)" in result.stdout
    result = invoke(tmp_path, "validate", "nyu", "--set", "segment=slic", "--set", "segment=slic")
    assert result.exit_code == 0 and "segment.slic(" in result.stdout
    with pytest.raises(UsageError, match=r"^segment='felzenszwalb': stage 1 runs segment\.felzenszwalb already"):
        depthkit.complete(frame / "rgb.png", frame / "sparse.csv", frame / "k.json", segment="felzenszwalb")


# -- (6) segment.torch-model's background outside the network's classes -----------------------------------------
@pytest.mark.filterwarnings("ignore:`torch.jit")
def test_torch_model_background_that_is_no_class_of_the_network_is_refused(frame, tmp_path) -> None:
    """Was exit 0, the background setting changing nothing."""
    import torch

    torch.manual_seed(0)
    torch.jit.script(torch.nn.Conv2d(3, 2, 1)).save(str(tmp_path / "net.pt"))
    pipe = tmp_path / "p.yaml"
    for background, code in ((2, 1), (1, 0)):
        pipe.write_text(f"- {{type: segment.torch-model, path: {tmp_path / 'net.pt'}, background: {background}}}\n"
                        "- {type: predict.guided}\n")
        result = invoke(tmp_path, "run", pipe, *inputs(frame), "--out", tmp_path / f"out{background}")
        if code:
            one_line(result, 1, "segment.torch-model: parameter 'background' (2) is not a class of the network: it "
                                "scores 2 classes (0 to 1)")
            assert not (tmp_path / "out2").exists()
        else:
            assert result.exit_code == 0, result.output


# -- (7) '~' in a pipeline file's inputs ---------------------------------------------------------------------------
def test_a_tilde_input_says_it_is_not_expanded(frame, tmp_path, monkeypatch) -> None:
    """Was "input 'rgb': TMP/~/rgb.png not found (a pipeline's inputs are relative to its own folder ...)"."""
    monkeypatch.setenv("HOME", str(frame))
    pipe = tmp_path / "p.yaml"
    pipe.write_text(f"inputs: {{rgb: ~/rgb.png, sparse: {frame / 'sparse.csv'}, intrinsics: {frame / 'k.json'}}}\n"
                    "stages: [{type: predict.linear}]\n")
    needles = ("input 'rgb': ~/rgb.png not found ('~' is not expanded in a pipeline file, --set or -p; write "
               f"{frame / 'rgb.png'})",)
    line = one_line(invoke(tmp_path, "validate", pipe), 1, *needles)
    assert "depthkit run's --rgb FILE overrides it" in line  # validate has no --rgb (test_hostile_docs)
    assert one_line(invoke(tmp_path, "run", pipe, "--out", tmp_path / "out"), 1) == line.replace("depthkit run's ", "")
    assert not (tmp_path / "out").exists()
    ran(tmp_path, "run", pipe, "--rgb", frame / "rgb.png", "--out", tmp_path / "o1")  # --rgb overrides it
