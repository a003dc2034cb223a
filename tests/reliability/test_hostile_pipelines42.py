"""Hostile pipeline files and command-line chains (round 42), through the command line in process (CliRunner): each
case was a defect before (the docstring of each test says how); a refusal is one line naming the file or the
stage and what was expected, with no --out left and the inputs unchanged.

- a stage placed after a stage that reads its output (`predict.guided` then `segment.felzenszwalb` or
  `edge.rgb-canny`, `project.pinhole` then `segment`): validate, run and the load … export chain took it, and the
  earlier stage ran without what the later one provides (guided without barriers, one cloud for the whole frame);
  refused, naming both stages and the order. A required field that only a later stage provides (`triangulate`
  before `project`) said "no earlier stage or input provides" and suggested the very stage already in the file; it
  now names that later stage and says to put it first. Still accepted: a stage whose output no stage reads
  (`predict.linear` then `segment.slic`, for labels.png), a stage that reads the earlier one's output
  (`segment.objects` measuring `predict.guided`'s depth, samples/nyu-objects.yaml; `segment.objects` first and
  `predict.guided use: labels` after it), and `predict.guided use: none` before a segment stage.
- `--set predict=linear` on a pipeline with two predict stages (samples/nyu-ednet.yaml: guided, then ednet) swapped
  both to predict.linear without a word; refused, naming the stages and the new `--set predict.ednet=linear` that
  swaps one. `--set predict.spacing=2` there said "predict.ednet: unknown parameter 'spacing'"; it names the stage
  that has it and the `--set predict.guided.spacing=...` form;
- `--set segment=null` / `--set segment={a: 1}` said "unknown segment plugin 'None'" / "'{'a': 1}'" (the YAML
  value's Python text); the name is the text as typed;
- a YAML merge key overridden in the same mapping (`- {<<: *base, spacing: 3}`, YAML's way to reuse a stage with
  one parameter changed) was refused as "duplicate key 'spacing'"; the mapping's own keys override the merged
  ones, as YAML says; a key written twice in the mapping itself is still refused;
- `depthkit pipelines copy nyu` (no such subcommand, then an argument) said "Got unexpected extra argument (nyu)
  (see 'depthkit pipelines show --help')", naming neither 'copy' nor the cause; it says no such command 'copy'.
  `depthkit plugins show predict.guided` listed requires and provides only; it also lists the fields a plugin reads
  when an earlier stage provides them (labels, edges), the ones the stage-order check above is about;
- a PDAL file (`{"pipeline": [...]}`), one stage written as the whole file (`{stage: predict, plugin: linear}`) and
  a stage written as text (`- predict.linear`) were refused without saying what to write ("unknown top-level
  key(s) pipeline", "… got str"); the line now says where the stages go / how to write the entry;
- `depthkit validate` of a one-stage pipeline said "valid (1 stages)"; it says "valid (1 stage)";
- in the load chain a value option given twice (`load --rgb a.png --rgb b.png …`, `export --out a --out b`) was
  taken silently, the last one winning (the RGB of b.png, the folder b), which every other command refuses; the
  chain's commands are checked one by one, as `run … --out a --out b` is;
- a pipeline file's `inputs: {sparse_scale: 999…9}` (a 400-digit integer) was "internal error (TypeError: ufunc
  'isfinite' not supported …)"; refused as any other non-finite scale, the number shortened;
- a shipped pipeline's name in capitals or as a file name that is not there (`ROOM`, `room.yml`, `NYU.JSON`,
  `samples/room.yaml` outside the checkout) said only "pipeline file not found (nor a shipped pipeline: …)"
  (`Room` got "did you mean the shipped 'room'?"); they name the shipped pipeline too;
- an unknown stage in a pipeline file (`{stage: export, out: results}`, the chain's last command written as a
  stage) said "unknown stage 'export'; stages: …" naming neither the file nor the entry; it names both, and for
  export / load says where the output folder and the inputs go instead.
"""
from __future__ import annotations

from pathlib import Path

import pytest
from cli_frames import digest, invoke
from cli_result import one_line
from click.testing import CliRunner

from depthkit.cli.main import main

ROOM = Path(__file__).resolve().parents[2] / "samples" / "room"
INPUTS = ["--rgb", ROOM / "rgb.png", "--sparse", ROOM / "sparse.csv", "--intrinsics", ROOM / "intrinsics.json"]


def pipeline(tmp_path: Path, text: str, name: str = "p.yaml") -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


def refused(tmp_path: Path, args: list, code: int, *needles: str) -> str:
    """The one line of a refused command, which leaves no --out and the room inputs as they were."""
    before = digest(ROOM)
    line = one_line(invoke(tmp_path, *args), code, *needles)
    assert not (tmp_path / "out").exists() and digest(ROOM) == before
    return line


def ran(tmp_path: Path, args: list) -> Path:
    result = invoke(tmp_path, *args)
    assert result.exit_code == 0, result.output
    return tmp_path / "out"


# -- (1) a stage after the stage that reads its output ---------------------------------------------------------
LATE = [
    ("- {stage: predict, plugin: guided}\n- {stage: segment, plugin: felzenszwalb}\n",
     "stage 2 (segment.felzenszwalb) provides labels, which the earlier stage 1 (predict.guided) reads",
     "put the segment stage before stage 1"),
    ("- {stage: predict, plugin: guided}\n- {stage: edge, plugin: rgb-canny}\n",
     "stage 2 (edge.rgb-canny) provides edges, which the earlier stage 1 (predict.guided) reads",
     "put the edge stage before stage 1"),
    ("- {stage: predict, plugin: linear}\n- {stage: deform, plugin: gmd}\n- {stage: segment, plugin: slic}\n"
     "- {stage: rasterize, plugin: vertices}\n",
     "stage 3 (segment.slic) provides labels, which the earlier stage 2 (deform.gmd) reads", "before stage 2"),
    # segment.objects with depth: guided reads no depth_pred, so nothing keeps it after guided
    ("- {stage: predict, plugin: guided}\n- {stage: segment, plugin: objects, params: {depth: guided}}\n",
     "stage 2 (segment.objects) provides labels, which the earlier stage 1 (predict.guided) reads", "before stage 1"),
    ("- {stage: predict, plugin: linear}\n- {stage: project, plugin: pinhole}\n- {stage: segment, plugin: slic}\n"
     "- {stage: triangulate, plugin: grid}\n- {stage: deform, plugin: none}\n- {stage: rasterize, plugin: vertices}\n",
     "stage 3 (segment.slic) provides labels, which the earlier stage 2 (project.pinhole) reads", "before stage 2"),
]


@pytest.mark.parametrize("command", ["validate", "run"])
@pytest.mark.parametrize(("text", "said", "order"), LATE)
def test_a_stage_after_the_stage_that_reads_its_output_is_refused(tmp_path, command, text, said, order):
    """Was exit 0: validate passed, run wrote a result of the earlier stage without the later one's output."""
    path = pipeline(tmp_path, text)
    out = ["--out", tmp_path / "out", *INPUTS] if command == "run" else []
    line = refused(tmp_path, [command, path, *out], 2, f"{path}: {said}", "stages run in the order listed", order)
    assert "Traceback" not in line


def test_a_chain_with_segment_after_predict_is_refused(tmp_path):
    """Was exit 0: `load … predict --plugin guided segment --plugin felzenszwalb export` wrote guided's depth
    without barriers (and labels.png from segments that guided never saw)."""
    refused(tmp_path, ["load", *INPUTS, "predict", "--plugin", "guided", "segment", "--plugin", "felzenszwalb",
                       "export", "--out", tmp_path / "out"], 2,
            "command line: stage 2 (segment.felzenszwalb) provides labels, which the earlier stage 1 (predict.guided)")


def test_a_required_field_only_a_later_stage_provides_names_that_stage(tmp_path):
    """Was "stage 3 (triangulate.grid) requires clouds, which no earlier stage or input provides (add a stage that
    provides it, e.g. project.pinhole)", with project.pinhole already stage 4."""
    path = pipeline(tmp_path, "- {stage: segment, plugin: slic}\n- {stage: predict, plugin: linear}\n"
                              "- {stage: triangulate, plugin: grid}\n- {stage: project, plugin: pinhole}\n"
                              "- {stage: deform, plugin: none}\n- {stage: rasterize, plugin: vertices}\n")
    line = refused(tmp_path, ["run", path, "--out", tmp_path / "out", *INPUTS], 2,
                   "stage 3 (triangulate.grid) requires clouds, which only the later stage 4 (project.pinhole) "
                   "provides", "put it before stage 3")
    assert "add a stage" not in line


def test_guided_use_edges_before_its_edge_stage_says_an_edge_stage(tmp_path):
    """predict.guided's own check (use: edges, no edges yet) said "add a edge stage before it"."""
    path = pipeline(tmp_path, "- {stage: predict, plugin: guided, params: {use: edges}}\n"
                              "- {stage: edge, plugin: rgb-canny}\n")
    refused(tmp_path, ["validate", path], 2, "use=edges needs edges", "(add an edge stage before it")


@pytest.mark.parametrize("text", [
    # guided reads the labels (auto prefers them); the edges after it are read by no stage
    "- {stage: segment, plugin: slic}\n- {stage: predict, plugin: guided}\n- {stage: edge, plugin: canny}\n",
    # segment.objects measures guided's depth (samples/nyu-objects.yaml's order)
    "- {stage: predict, plugin: guided}\n- {stage: segment, plugin: objects}\n",
    # and the other way round: guided's barriers are the object segments
    "- {stage: segment, plugin: objects}\n- {stage: predict, plugin: guided, params: {use: labels}}\n",
    # guided without barriers, segments for labels.png
    "- {stage: predict, plugin: guided, params: {use: none}}\n- {stage: segment, plugin: slic}\n",
    # a segmenter that measures depth_pred when a predictor ran first runs first as well (the samples' geometry):
    # benchmarks/nyu_accuracy.py's "linear [geometric]"
    "- {stage: segment, plugin: geometric}\n- {stage: predict, plugin: linear}\n",
    "- {stage: segment, plugin: objects}\n- {stage: predict, plugin: linear}\n",
    # a segment stage that reads nothing of linear's and that nothing after it reads: labels.png
    "- {stage: predict, plugin: linear}\n- {stage: segment, plugin: slic}\n",
])
def test_an_order_a_stage_reads_through_is_accepted(tmp_path, text):
    result = invoke(tmp_path, "validate", pipeline(tmp_path, text))
    assert result.exit_code == 0, result.output


def test_a_segment_stage_after_linear_writes_its_labels(tmp_path):
    """The accepted order runs: predict.linear reads no labels, so segment.slic after it is a result (labels.png)."""
    path = pipeline(tmp_path, "- {stage: predict, plugin: linear}\n- {stage: segment, plugin: slic}\n")
    out = ran(tmp_path, ["run", path, "--out", tmp_path / "out", "--no-meshes", *INPUTS])
    assert (out / "labels.png").is_file() and (out / "depth.png").is_file()


# -- (2) --set on a pipeline with two stages of one kind -------------------------------------------------------
def test_a_swap_of_a_stage_kind_that_appears_twice_is_refused_and_one_can_be_named(tmp_path):
    """Was exit 0 with predict.guided and predict.ednet both replaced by predict.linear."""
    refused(tmp_path, ["validate", "nyu-ednet", "--set", "predict=linear"], 2,
            "--set 'predict=linear': the pipeline has 2 predict stages (predict.guided, predict.ednet)",
            "name the one to swap: --set predict.ednet=linear")
    result = invoke(tmp_path, "validate", "nyu-ednet", "--set", "predict.ednet=linear")
    assert result.exit_code == 0, result.output
    assert "2. predict.guided(" in result.stdout and "3. predict.linear(" in result.stdout


def test_a_parameter_of_one_of_two_stages_names_that_stage(tmp_path):
    """Was "predict.ednet: unknown parameter 'spacing' (accepted: checkpoint, device)"."""
    refused(tmp_path, ["run", "nyu-ednet", *INPUTS, "--out", tmp_path / "out", "--set", "predict.spacing=2"], 2,
            "--set 'predict.spacing=2': only predict.guided of the pipeline's 2 predict stages has 'spacing'",
            "--set predict.guided.spacing=...")


@pytest.mark.parametrize(("value", "shown"), [("null", "'null'"), ("{a: 1}", "'{a: 1}'"), ("[slic]", "'[slic]'")])
def test_a_swapped_plugin_name_is_shown_as_typed(tmp_path, value, shown):
    """Was "unknown segment plugin 'None'" (and "'{'a': 1}'", "'['slic']'")."""
    refused(tmp_path, ["validate", "nyu", "--set", f"segment={value}"], 2, f"unknown segment plugin {shown}")


# -- (3) YAML merge keys ---------------------------------------------------------------------------------------
def test_a_merged_stage_with_one_parameter_overridden_is_read_as_yaml_says(tmp_path):
    """Was "p.yaml: duplicate key 'spacing' at line 2 (each key may appear once)", exit 2."""
    path = pipeline(tmp_path, "- &base {type: predict.guided, spacing: 2, iterations: 3}\n"
                              "- {<<: *base, spacing: 3}\n")
    result = invoke(tmp_path, "validate", path)
    assert result.exit_code == 0, result.output
    assert "2. predict.guided(spacing=3.0, iterations=3," in result.stdout
    twice = pipeline(tmp_path, "- &base {type: predict.guided, spacing: 2}\n- {<<: *base, spacing: 3, spacing: 4}\n",
                     "twice.yaml")
    refused(tmp_path, ["validate", twice], 2, f"{twice}: duplicate key 'spacing' at line 2")


# -- (4) the listing commands ----------------------------------------------------------------------------------
@pytest.mark.parametrize("group", ["pipelines", "plugins"])
def test_an_unknown_subcommand_with_an_argument_is_named(tmp_path, group):
    """Was "Got unexpected extra argument (nyu) (see 'depthkit pipelines show --help')"."""
    refused(tmp_path, [group, "copy", "nyu"], 2, "No such command 'copy'", "Commands: list, show")
    one_line(invoke(tmp_path, group, "nyu" if group == "pipelines" else "linear", "extra"), 2,
             "unexpected extra argument (extra)")


def test_plugins_show_lists_the_fields_a_plugin_reads_when_present(tmp_path):
    shown = invoke(tmp_path, "plugins", "show", "predict.guided")
    assert shown.exit_code == 0 and "uses when an earlier stage provides it: labels, edges" in shown.stdout
    assert "uses when" not in invoke(tmp_path, "plugins", "show", "predict.linear").stdout


# -- (5) the shape of a pipeline file --------------------------------------------------------------------------
@pytest.mark.parametrize(("name", "text", "said"), [
    ("pdal.json", '{"pipeline": [{"type": "predict.linear"}]}',
     "unknown top-level key(s) pipeline (expected stages, inputs); the list of stages goes under 'stages'"),
    ("one.yaml", "{stage: predict, plugin: linear}\n",
     "unknown top-level key(s) plugin, stage (expected stages, inputs); a pipeline of one stage is still a list"),
    ("text.yaml", "- predict.linear\n",
     """stage 1: expected a mapping with 'stage' and 'plugin', got str 'predict.linear' (write {"type": """
     """"predict.linear"})"""),
])
def test_a_pipeline_file_of_another_shape_says_what_to_write(tmp_path, name, text, said):
    """Was the same line without the part after ';' / 'got str'."""
    path = pipeline(tmp_path, text, name)
    refused(tmp_path, ["run", path, *INPUTS, "--out", tmp_path / "out"], 2, f"{path}: {said}")
    fixed = pipeline(tmp_path, '[{"type": "predict.linear"}]', "fixed.json")  # what the line says to write
    assert invoke(tmp_path, "validate", fixed).exit_code == 0


def test_validate_counts_one_stage_in_the_singular(tmp_path):
    """Was "p.yaml: valid (1 stages)"."""
    path = pipeline(tmp_path, "- {stage: predict, plugin: linear}\n")
    result = CliRunner().invoke(main, ["validate", str(path)])
    assert result.exit_code == 0 and result.stderr.strip() == f"{path}: valid (1 stage)", result.output


# -- (6) a value option twice in the load chain ----------------------------------------------------------------
@pytest.mark.parametrize(("where", "twice"), [
    ("load", ["--rgb", str(ROOM / "depth.png")]),
    ("export", ["--out", "b"]),
    ("export", ["--out=b"]),
    ("export", ["--simplify", "0.4", "--simplify", "0.5"]),
])
def test_a_value_option_twice_in_the_chain_is_refused(tmp_path, where, twice):
    """Was exit 0, the last value taken without a word (b.png read as the RGB image, the results in b/)."""
    head = ["load", *INPUTS, *(twice if where == "load" else [])]
    tail = ["export", "--out", tmp_path / "out", *(twice if where == "export" else [])]
    name = twice[0].split("=")[0]
    refused(tmp_path, [*head, "predict", "--plugin", "linear", *tail], 2, f"{name} given twice",
            "depthkit would take the last one silently")
    assert not (tmp_path / "b").exists() and not Path("b").exists()


def test_the_chain_still_takes_repeatable_options_and_option_values_named_like_commands(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # --out predict: a folder named like a chain command
    result = invoke(tmp_path, "load", *INPUTS, "segment", "--plugin", "slic", "-p", "n_segments=20", "-p",
                    "compactness=10", "predict", "--plugin", "linear", "export", "--out", "predict", "--no-meshes")
    assert result.exit_code == 0, result.output
    assert (tmp_path / "predict" / "labels.png").is_file()


# -- (7) a huge integer as a pipeline input's scale ------------------------------------------------------------
@pytest.mark.parametrize("key", ["sparse_scale", "gt_scale"])
def test_a_huge_integer_input_scale_is_refused_in_one_line(tmp_path, key):
    """Was "internal error (TypeError: ufunc 'isfinite' not supported for the input types …)", exit 1."""
    path = pipeline(tmp_path, f"inputs: {{{key}: {'9' * 400}}}\nstages: [{{type: predict.linear}}]\n")
    line = refused(tmp_path, ["run", path, *INPUTS, "--out", tmp_path / "out"], 2,
                   f"{path}: input '{key}': expected a depth scale: a positive number", "got 9999")
    assert len(line) < 400


# -- (8) a shipped name typed another way ----------------------------------------------------------------------
@pytest.mark.parametrize(("typed", "meant"), [("ROOM", "room"), ("room.yml", "room"), ("NYU.JSON", "nyu"),
                                               ("samples/room.yaml", "room"), ("nyu_objects", "nyu-objects")])
def test_a_shipped_name_typed_another_way_names_it(tmp_path, monkeypatch, typed, meant):
    """Was "… pipeline file not found (nor a shipped pipeline: …)" with no hint (`Room` had one)."""
    monkeypatch.chdir(tmp_path)
    line = refused(tmp_path, ["validate", typed], 2, "pipeline file not found (nor a shipped pipeline: ")
    assert line.endswith(f"; did you mean the shipped '{meant}'?"), line


# -- (9) an unknown stage in a file ----------------------------------------------------------------------------
@pytest.mark.parametrize(("entry", "tail"), [
    ("{stage: export, out: results}", "; the results go to --out DIR (depthkit run FILE --out DIR)"),
    ("{type: load.rgb}", "; the input files go under 'inputs' or depthkit run's --rgb/--sparse/--intrinsics"),
    ("{stage: predikt, plugin: linear}", "; did you mean 'predict'?"),
])
def test_an_unknown_stage_in_a_file_names_the_file_and_the_entry(tmp_path, entry, tail):
    """Was "unknown stage 'export'; stages: segment, edge, …" (no file, no entry, no way on)."""
    path = pipeline(tmp_path, f"- {{type: predict.linear}}\n- {entry}\n")
    refused(tmp_path, ["run", path, *INPUTS, "--out", tmp_path / "out"], 2, f"{path}: stage 2: unknown stage '", tail)
