"""Every number a user types, spelled in hostile ways (CliRunner, in process): option values, `--set` values and
the values of pipeline YAML / JSON files.

The rule (`depthkit.numbers`): a number is ASCII decimal: `[+-]digits`, with a decimal point and an exponent
where a fraction is allowed; spaces around it are ignored. Before, click's int()/float() read `1_000` as 1000,
fullwidth `５` as 5 and Arabic-Indic `٣` as 3 for every number option (and `--sparse-scale`, `--jobs`,
`--elevation`, `--camera`, `--size` did the same by hand), and YAML read `--set x=0x10` as 16 and `1_0` as 10,
while JSON has no such spellings. Now each is one line, exit 2, naming the option or parameter and the decimal
spelling, nothing is written and the inputs are unchanged.
"""
from __future__ import annotations

import json
from pathlib import Path

import click
import pytest
from cases import tree_hash, write_frame
from cli_result import depthkit, one_line
from click.testing import CliRunner
from tiny_inputs import write_sequence

from depthkit.cli.main import main
from depthkit.cli.options import Number, Whole
from depthkit.numbers import is_decimal, parse_number
from depthkit.pipeline import Pipeline, parse_value

MESH = ("- {stage: predict, plugin: linear}\n- {type: project.pinhole}\n- {type: triangulate.grid}\n"
        "- {type: deform.smd, iterations: 2}\n- {type: rasterize.raycast}\n")


@pytest.fixture(scope="module")
def root(tmp_path_factory) -> Path:
    """in/ (one 48x36 frame, data/ a 4-frame folder, t.yaml a training config, m.yaml MESH), seq/ (a 3-frame TUM
    sequence)."""
    base = tmp_path_factory.mktemp("hostile-numbers")
    write_frame(base / "in")
    write_sequence(base)
    (base / "in" / "m.yaml").write_text(MESH)
    return base


def invoke(args: list[str]):
    return CliRunner().invoke(main, args)


def expand(root: Path, out: Path, argv: list[str]) -> list[str]:
    """`argv` with IN, SEQ and OUT replaced by the fixture's folders and the output folder."""
    table = {"IN": str(root / "in"), "SEQ": str(root / "seq"), "OUT": str(out)}
    return [table.get(a, a).replace("IN/", table["IN"] + "/") for a in argv]


RUN = ["run", "IN/linear.yaml", "--rgb", "IN/rgb.png", "--sparse", "IN/sparse.csv", "--intrinsics", "IN/k.json"]
GT = ["run", "IN/linear.yaml", "--rgb", "IN/rgb.png", "--intrinsics", "IN/k.json", "--gt", "IN/gt.png"]
MESH_RUN = ["run", "IN/m.yaml", "--rgb", "IN/rgb.png", "--sparse", "IN/sparse.csv", "--intrinsics", "IN/k.json"]
SPARSE_PNG = ["run", "IN/linear.yaml", "--rgb", "IN/rgb.png", "--sparse", "IN/sparse.png", "--intrinsics", "IN/k.json"]
BATCH = ["batch", "IN/linear.yaml", "--dataset", "IN/data", "--samples", "20", "--no-meshes"]
FUSE = ["fuse", "IN/linear.yaml", "--dataset", "SEQ"]

# (argv, exit code, fragments of the one line); each ran with the value before (exit 0, or read otherwise)
REFUSED = [
    # whole-number options: click's int() took '1_000', '５', '٣'
    (RUN + ["--max-side", "1_000"], 2, "'--max-side': '1_000' is not a whole number (write it without '_': 1000)"),
    (RUN + ["--max-side", "\uff15"], 2, "'--max-side': '\uff15' is not a whole number (write it in ASCII digits: 5)"),
    (GT + ["--samples", "\u0663"], 2, "'--samples': '\u0663' is not a whole number (write it in ASCII digits: 3)"),
    (GT + ["--samples", "20", "--seed", "1_0"], 2, "'--seed': '1_0' is not a whole number"),
    (GT + ["--samples", "20", "--seed", "0x10"], 2, "'--seed': '0x10' is not a whole number (write it in decimal "
                                                    "digits: 16)"),
    (GT + ["--samples", "20", "--seed", "-1"], 2, "'--seed': -1 is out of range: expected at least 0"),
    (RUN + ["--max-pixels", "5%"], 2, "'--max-pixels': '5%' is not a whole number"),
    (RUN + ["--max-pixels", "4e6"], 2, "'--max-pixels': '4e6' is not a whole number (write it in plain digits: "
                                       "4000000)"),
    (RUN + ["--target-faces", ""], 2, "'--target-faces': '' is not a whole number"),
    (RUN + ["--min-piece-faces", "0,5"], 2, "'--min-piece-faces': '0,5' is not a whole number (one whole number, "
                                            "without commas)"),
    (BATCH + ["--limit", "\uff12"], 2, "'--limit': '\uff12' is not a whole number (write it in ASCII digits: 2)"),
    (FUSE + ["--every", "\u0662"], 2, "'--every': '\u0662' is not a whole number (write it in ASCII digits: 2)"),
    (FUSE + ["--min-views", "2.0"], 2, "'--min-views': '2.0' is not a whole number (write it in plain digits: 2)"),
    # number options: float() also took 'nan', 'inf' and '1e309' (then each option said something else, or not)
    (RUN + ["--max-depth", "1_000"], 2, "'--max-depth': '1_000' is not a number (write it without '_': 1000)"),
    (RUN + ["--max-depth", "\u0663"], 2, "'--max-depth': '\u0663' is not a number (write it in ASCII digits: 3)"),
    (RUN + ["--max-depth", "0,5"], 2, "'--max-depth': '0,5' is not a number (write a decimal point, not a comma: "
                                      "0.5)"),
    (RUN + ["--color-max", "1e309"], 2, "'--color-max': '1e309' is not a finite number (it is inf as a float)"),
    (RUN + ["--color-max", "-1e309"], 2, "'--color-max': '-1e309' is not a finite number"),
    (RUN + ["--depth-png-scale", "NaN"], 2, "'--depth-png-scale': 'NaN' is not a number"),
    (RUN + ["--simplify", "inf"], 2, "'--simplify': 'inf' is not a number"),
    (RUN + ["--depth-png-scale", "\uff15"], 2, "'--depth-png-scale': '\uff15' is not a number"),
    (BATCH + ["--frame-timeout", "1_0"], 2, "'--frame-timeout': '1_0' is not a number"),
    # ... and 1e30 seconds was an internal error (OverflowError: timestamp too large to convert to C _PyTime_t)
    (BATCH + ["--frame-timeout", "1e30"], 2, "--frame-timeout: expected a number of seconds > 0 and at most 604800 "
                                            "(a week), got 1e+30"),
    (FUSE + ["--voxel", "0x1"], 2, "'--voxel': '0x1' is not a number (write it in decimal digits: 1)"),
    # options whose text holds numbers, read by hand with int()/float()
    (RUN + ["--sparse-scale", "1_000"], 2, "--sparse-scale: expected a depth scale", "got '1_000' (write it "
                                           "without '_': 1000)"),
    (RUN + ["--sparse-scale", "\uff15000"], 2, "--sparse-scale: expected a depth scale", "ASCII digits: 5000"),
    # a scale whose float32 is 0: every empty pixel of sparse.png was 'depth nan m at pixel (u=0, v=0) ...'
    (SPARSE_PNG + ["--sparse-scale", "1e-300"], 1, "sparse.png: depth inf m at pixel (u=3, v=2) is above --max-depth"),
    # ... or whose depths are below float32's least: 'holds no ground-truth depth (every value is 0)'
    (GT + ["--samples", "20", "--gt-scale", "1e300"], 1, "gt.png: ground-truth depth PNG values / 1e+300 are below the "
                                                         "smallest float32 metres (0 = no value): the scale is wrong "
                                                         "(see --gt-scale;"),
    (BATCH + ["--jobs", "\uff12"], 2, "--jobs: expected a positive whole number or 'auto', got '\uff12' (write it "
                                      "in ASCII digits: 2)"),
    (BATCH + ["--jobs", "1_0"], 2, "--jobs: expected a positive whole number or 'auto', got '1_0'"),
    (BATCH + ["--jobs", "0"], 2, "--jobs: expected a positive whole number or 'auto', got '0'"),
    (GT + ["--samples", "20", "--noise", "relative:0,05"], 2, "--noise: unknown model '05'", "(',' separates models: "
                                                              "write a decimal point, e.g. relative:0.05)"),
    (GT + ["--samples", "20", "--noise", "relative:infinity"], 2, "--noise relative: parameters must be numbers, got "
                                                                  "'infinity'"),
    (GT + ["--sampler", "lidar", "--elevation", "-10,1_0"], 2, "--elevation: expected LOW,HIGH in degrees"),
    (GT + ["--sampler", "lidar", "--elevation", "-10,\u0663"], 2, "--elevation: expected LOW,HIGH in degrees"),
    (GT + ["--sampler", "lidar", "--elevation", "5,-10"], 2, "--elevation: expected -90 < LOW < HIGH < 90"),
    (["view", "IN", "--no-window", "--size", "\uff14" "00x300"], 2, "--size: expected WxH in whole pixels"),
    (["view", "IN", "--no-window", "--size", "4_00x300"], 2, "--size: expected WxH in whole pixels"),
    (["sfm", "IN/data", "--out", "OUT", "--camera", "PINHOLE:40,40,2_3.5,17.5"], 2,
     "--camera: PINHOLE parameters must be decimal numbers (fx,fy,cx,cy)", "(write it without '_': 23.5)"),
    (["sfm", "IN/data", "--out", "OUT", "--camera", "PINHOLE:\uff14\uff10,40,23.5,17.5"], 2,
     "--camera: PINHOLE parameters must be decimal numbers", "(write it in ASCII digits: 40)"),
    # values valid alone, not together: --no-meshes made --simplify / --target-faces / --min-piece-faces no-ops
    (MESH_RUN + ["--no-meshes", "--simplify", "0.5"], 2, "--simplify: shapes the exported meshes, and --no-meshes "
                                                         "writes none; give one of them"),
    (BATCH + ["--target-faces", "100"], 2, "--target-faces: shapes the exported meshes, and --no-meshes writes none"),
    (["load", "--rgb", "IN/rgb.png", "--sparse", "IN/sparse.csv", "--intrinsics", "IN/k.json", "predict", "--plugin",
      "linear", "export", "--out", "OUT", "--no-meshes", "--min-piece-faces", "3"], 2,
     "--min-piece-faces: shapes the exported meshes, and --no-meshes writes none"),
    # --set: YAML 1.1 read 0x10 as 16, 0b11 as 3 and 1_0 as 10; Python's int() read '５'
    (MESH_RUN + ["--set", "deform.iterations=0x10"], 2, "deform.smd: parameter 'iterations' must be an int, got "
                                                        "'0x10' (write it in decimal digits: 16)"),
    (MESH_RUN + ["--set", "deform.iterations=0b11"], 2, "got '0b11' (write it in decimal digits: 3)"),
    (MESH_RUN + ["--set", "deform.iterations=1_0"], 2, "got '1_0' (write it without '_': 10)"),
    (MESH_RUN + ["--set", "deform.iterations=\uff15"], 2, "got '\uff15' (write it in ASCII digits: 5)"),
    (MESH_RUN + ["--set", "deform.iterations=yes"], 2, "parameter 'iterations' must be an int, got True"),
    (MESH_RUN + ["--set", "triangulate.max_jump=1_0.5"], 2, "triangulate.grid: parameter 'max_jump' must be a "
                                                            "float, got '1_0.5'"),
    (MESH_RUN + ["--set", "triangulate.max_jump=.nan"], 2, "parameter 'max_jump' must be a finite number"),
    (MESH_RUN + ["--set", "triangulate.max_jump=nan"], 2, "parameter 'max_jump' must be a float, got 'nan'"),
    (["train", "IN/t.yaml", "--set", "seed=0x10", "--out", "OUT"], 2, "seed must be an integer from 0 to 2**63 - 1, "
                                                                      "got '0x10'"),
    (["train", "IN/t.yaml", "--set", "lr=\uff11e-3", "--out", "OUT"], 2, "lr must be a finite number > 0"),
]


@pytest.mark.parametrize(("argv", "code", "needles"), [(a, c, n) for a, c, *n in REFUSED],
                         ids=[" ".join(a[-2:]) for a, *_ in REFUSED])
def test_a_number_spelled_another_way_is_refused_in_one_line_and_nothing_is_written(root, tmp_path, argv, code,
                                                                                    needles):
    out = tmp_path / "out"
    before = tree_hash(root)
    argv = argv + (["--out", "OUT"] if argv[0] in ("run", "batch", "fuse") else [])
    one_line(invoke(expand(root, out, argv)), code, *needles)
    assert not out.exists() and tree_hash(root) == before


@pytest.mark.parametrize("value", ["20", " 20", "20 ", "+20", "020"])
def test_signs_spaces_and_a_leading_zero_are_the_decimal_number(root, tmp_path, value):
    """What stays accepted: the same samples as `--samples 20` (spaces are ignored, `020` is twenty)."""
    result = invoke(expand(root, tmp_path / "out", GT + ["--samples", value, "--seed", "-0", "--out", "OUT"]))
    assert result.exit_code == 0, result.output
    reference = tmp_path / "ref"
    if not reference.exists():
        assert invoke(expand(root, reference, GT + ["--samples", "20", "--out", "OUT"])).exit_code == 0
    assert (tmp_path / "out" / "sparse.csv").read_bytes() == (reference / "sparse.csv").read_bytes()


def test_every_number_option_of_every_command_reads_decimal_digits():
    """Walk the command tree: an option of click's INT/FLOAT (or IntRange/FloatRange) types would read '1_000'."""
    ctx = click.Context(main)
    loose: list[str] = []

    def walk(command: click.Command, path: str) -> None:
        if isinstance(command, click.Group):
            for name in command.list_commands(ctx):
                walk(command.get_command(ctx, name), f"{path} {name}")
        for p in command.params:
            if isinstance(p, click.Option) and p.count:  # -v -v
                continue
            if isinstance(p.type, (click.types.IntParamType, click.types.FloatParamType)) and \
                    not isinstance(p.type, (Whole, Number)):
                loose.append(f"{path} {p.opts[0]}")

    walk(main, "depthkit")
    assert loose == []


# -- --set, a YAML file and a JSON file read a value alike ----------------------------------------------------------
def pipeline_value(tmp_path: Path, how: str, text: str) -> object:
    """`deform.iterations` of MESH set to `text` by --set, in a YAML file, or as a JSON file's string/number."""
    if how == "set":
        p = Pipeline.from_file(_write(tmp_path / "p.yaml", MESH))
        p.apply_overrides([f"deform.iterations={text}"])
    elif how == "yaml":
        p = Pipeline.from_file(_write(tmp_path / "p.yaml", MESH.replace("iterations: 2", f"iterations: {text}")))
    else:
        stages = [{"stage": "predict", "plugin": "linear"}, {"stage": "deform", "plugin": "smd",
                                                             "params": {"iterations": text}}]
        raw = json.dumps({"stages": stages})
        if how == "json-number":
            raw = raw.replace(json.dumps(text), text)
        p = Pipeline.from_file(_write(tmp_path / "p.json", raw))
    return next(s for s in p.stages if s.stage == "deform").params["iterations"]


def _write(path: Path, text: str) -> Path:
    path.write_text(text)
    return path


@pytest.mark.parametrize("text", ["0x10", "0o7", "0b11", "1_0", "\uff15", "\u0663"])
def test_a_non_decimal_value_is_the_same_text_by_set_in_yaml_and_in_json(tmp_path, text):
    """--set and YAML read 0x10 as 16, 0b11 as 3 and 1_0 as 10 (JSON has no such numbers): now each is its text,
    which a number parameter refuses with the same line."""
    values = {how: pipeline_value(tmp_path, how, text) for how in ("set", "yaml", "json")}
    assert values == {"set": text, "yaml": text, "json": text}
    (tmp_path / "p.yaml").write_text(MESH.replace("iterations: 2", f"iterations: {text}"))
    line = one_line(invoke(["validate", str(tmp_path / "p.yaml")]), 2, "parameter 'iterations' must be an int")
    same = one_line(invoke(["validate", str(tmp_path / "p.json")]), 2)
    assert same == line


@pytest.mark.parametrize(("text", "value"), [("16", 16), ("+16", 16), ("016", 16), ("-0", 0)])
def test_a_decimal_value_is_the_same_number_by_set_in_yaml_and_in_json(tmp_path, text, value):
    values = {how: pipeline_value(tmp_path, how, text) for how in ("set", "yaml")}
    assert values == {"set": value, "yaml": value}
    if text.lstrip("-").isdigit() and not text.startswith(("0", "-0")):
        assert pipeline_value(tmp_path, "json-number", text) == value


def test_a_text_parameter_keeps_a_hex_looking_value_as_typed(root, tmp_path):
    """predict.file's `scale` is text: YAML made `scale: 0x10` the number 16, then the text '16' (scale 16)."""
    pipe = _write(tmp_path / "p.yaml", f"- {{stage: predict, plugin: file, path: {root / 'in' / 'gt.png'}, "
                                       "scale: 0x10}\n")
    assert Pipeline.from_file(pipe).stages[0].params["scale"] == "0x10"
    one_line(invoke(["validate", str(pipe)]), 2, "scale", "'0x10'", "(write it in decimal digits: 16)")


def test_the_rule_itself():
    assert [parse_number(t, whole=True) for t in ("7", " +7 ", "-0", "007")] == [7, 7, 0, 7]
    assert [parse_number(t, whole=False) for t in (".5", "5.", "1e-3", "2.5E+2")] == [0.5, 5.0, 0.001, 250.0]
    for text in ("0x10", "1_000", "\uff15", "\u0663", "nan", "inf", "", "5%", "0,5", "1 000", "\u30005", "e3"):
        assert not is_decimal(text, whole=False) and not is_decimal(text, whole=True), text
    assert parse_number("1e309", whole=False) == float("inf")  # a range for the caller (options refuse it)
    assert parse_number("1" * 5000, whole=True) is None  # more digits than Python converts
    assert parse_value("0x10") == "0x10" and parse_value("1.0e+3") == 1000.0 and parse_value("010") == 10


# -- values valid alone, not together -----------------------------------------------------------------------------
def test_a_frame_shrunk_below_the_mesh_lattice_says_it_has_no_meshes(root, tmp_path):
    """--max-side 4 with triangulate.grid (step 2): exit 0, 'wrote 19 files' and not one mesh, without a word.
    (A child process: in process, pytest's log capture keeps the warning from CliRunner's stderr.)"""
    labelled = ["run", "IN/mesh.yaml"] + MESH_RUN[2:] + ["--labels", "IN/labels.png"]  # segment.labels: 2 objects
    done = depthkit(*expand(root, tmp_path / "out", labelled + ["--max-side", "4", "--out", "OUT"]))
    assert done.returncode == 0, done.stderr
    warned = [ln for ln in done.stderr.splitlines() if "made no triangle" in ln]
    assert warned == ["depthkit: in: triangulate.grid made no triangle for any of the 2 object(s) of this 4x3 frame "
                      "(a frame shrunk too far by --max-side, or a lattice step too coarse for its objects); the "
                      "outputs have no meshes"], done.stderr
    assert not (tmp_path / "out" / "objects").exists()
    done = depthkit(*expand(root, tmp_path / "big", labelled + ["--max-side", "8", "--out", "OUT"]))
    assert done.returncode == 0 and "made no triangle" not in done.stderr, done.stderr
    assert list((tmp_path / "big" / "objects").glob("*.ply"))


def test_a_huge_seed_or_more_jobs_than_frames_run(root, tmp_path):
    """Seeds of 2**32 and beyond are numpy's to take (default_rng takes any size, as the Python API); --jobs 9 on
    4 frames runs them all."""
    for seed in ("4294967296", "1" + "0" * 30):
        result = invoke(expand(root, tmp_path / seed[:12], GT + ["--samples", "20", "--seed", seed, "--out", "OUT"]))
        assert result.exit_code == 0, result.output
        assert json.loads((tmp_path / seed[:12] / "metrics.json").read_text())["sampling"]["seed"] == int(seed)
    result = invoke(expand(root, tmp_path / "b", ["-q"] + BATCH + ["--jobs", "9", "--out", "OUT"]))
    assert result.exit_code == 0, result.output
    assert len((tmp_path / "b" / "per_frame.csv").read_text().splitlines()) == 5


@pytest.mark.parametrize(("value", "shown"), [("1e400", "inf"), ('"1_000"', "'1_000'"), ('"\uff15000"', "'\uff15000'")])
def test_a_dataset_depth_scale_beyond_a_float_is_refused_naming_its_file(root, tmp_path, value, shown):
    """`"depth_scale": 1e400` (inf to JSON) was blamed on --sparse-scale, an option nobody gave."""
    import shutil

    ds = shutil.copytree(root / "in" / "data", tmp_path / "ds")
    meta = json.loads((ds / "intrinsics.json").read_text())
    meta.pop("depth_scale")
    (ds / "intrinsics.json").write_text(json.dumps(meta)[:-1] + f', "depth_scale": {value}}}')
    before = tree_hash(ds)
    argv = ["-q", "batch", str(root / "in" / "linear.yaml"), "--dataset", str(ds), "--samples", "20", "--no-meshes",
            "--out", str(tmp_path / "out")]
    one_line(invoke(argv), 1, f"{ds / 'intrinsics.json'}: depth_scale must be a positive number, got {shown}")
    assert not (tmp_path / "out").exists() and tree_hash(ds) == before


@pytest.mark.parametrize("how", ["set", "yaml", "json"])
def test_a_bool_parameter_takes_yaml_words_and_refuses_1_or_2_in_every_form(tmp_path, how):
    """predict.robust: `--set predict.robust=1` and `robust: 1` were refused while JSON's "1" was true."""
    def validate(value: str):
        extra: list[str] = []
        if how == "set":
            pipe = _write(tmp_path / "p.yaml", "- {stage: predict, plugin: linear}\n")
            extra = ["--set", f"predict.robust={value}"]
        elif how == "yaml":
            pipe = _write(tmp_path / "p.yaml", f"- {{stage: predict, plugin: linear, params: {{robust: {value}}}}}\n")
        else:
            pipe = _write(tmp_path / "p.json", json.dumps([{"stage": "predict", "plugin": "linear",
                                                            "params": {"robust": value}}]))
        return invoke(["validate", str(pipe), *extra])

    for value in ("1", "2", "0"):
        one_line(validate(value), 2, "predict.linear: parameter 'robust' must be a bool, got ")
    for value in ("yes", "on", "True", "off"):
        assert validate(value).exit_code == 0, (value, validate(value).output)
