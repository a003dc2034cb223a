"""The documentation as written (round 44): README.md, benchmarks/*.md, the model cards, the shipped pipelines'
comments, every `--help` and every hint an error line gives, checked against the commands they name.

- a MemoryError in `evaluate`, `batch` or `fuse` said "out of memory (try a smaller image, --max-side, or fewer
  frames)": those commands have no --max-side; the advice names only options of the command that ran (--max-side
  on run and load, fewer --jobs on the multi-frame commands, none elsewhere);
- `batch --help` said --sampler defaults to "random ground-truth pixels (default)" while batch uses a dataset's own
  sparse input (and its --samples help said so); `train`'s default is its config's sampler, and evaluate's and
  fuse's is the map's points with --sparse-map; each --help now says its own command's default;
- `fuse` over its voxel-block budget said "raise max-blocks", an option that does not exist; it says
  "raise --max-blocks";
- `evaluate` / `batch` on a TUM sequence whose camera cannot be told said "give the intrinsics (an intrinsics.json or
  --intrinsics)": neither command has --intrinsics; the line names the intrinsics.json path to write (and that it
  is `depthkit fuse` that takes --intrinsics);
- a COLMAP-only option (`--gt`, `--all-points`, a point filter) on a plain dataset said "for a COLMAP model or a
  --sparse-map only", and with the --sparse-map it suggested it was refused ("for a COLMAP model only"); a point
  filter named all three filter options, `--all-points` also `--splat-radius`; each line names the option given and
  what takes it (--scale still: "a COLMAP model or a --sparse-map");
- `depthkit validate` of a pipeline whose input file is missing said "--rgb FILE overrides it", and of one with a
  `load` stage "the input files go under 'inputs' or --rgb/--sparse/--intrinsics": validate (and batch, evaluate)
  have no --rgb; both say it is depthkit run's;
- `depthkit load --help` listed "Add a edge stage"; it is "Add an edge stage";
- `--point-clouds`' help said it writes `points/object_<id>.ply`; the files are `points/object_<id>[_<name>].ply`;
- `--no-meshes` said "Do not write PLY files." while `--no-meshes --point-clouds` writes points/*.ply (as asked);
  it says it leaves out the mesh PLYs (objects/, objects_original/, scene.ply) and that --point-clouds still writes;
- `run --help` and `load export --help` gave --color-max's default as "NYU 10, KITTI 80, else the 99th percentile"
  and --depth-png-scale's as "the dataset's convention": one frame has no dataset, its colour map spans the 99th
  percentile and its depth.png takes --gt-scale / --sparse-scale (or a run folder's pipeline.yaml); they say so;
- `fuse --help` gave --voxel and --depth-max in metres only; with a sparse model without --scale they are in model
  units (as the README says), and the help says so;
- `--jobs` said "[default: 1]" and, with --backend ray, "the CPUs of the local Ray", but a local Ray gets every
  usable core at --jobs 1 (fuse's help said "local processes" only); the helps and the README say so;
- `view --help` said it looks at a folder "written by depthkit run, batch or fuse" and the README that on a batch or
  evaluate folder it names a frame folder to view: a batch run folder is refused naming one of its frame folders,
  an evaluate folder is refused as holding nothing to draw; both now say so;
- README gave fuse's default voxel-block budget as "200,000 blocks of 8³ voxels = 1.2 GiB": it is 1.1 GiB;
- `sfm --help` described --matcher [sequential|exhaustive] as "every pair ... or each frame against its neighbours"
  without saying which is which (in the opposite order of the choices); it names each;
- `depthkit plugins show segment.torch-model` gave `path` as "TorchScript file, or a state_dict file": it also
  loads a torch.export program (.pt2), as the README and the plugin's docstring say;
- README's set-up line said `pip install -e '.[test,ray,lint]'` where scripts/setup.sh installs
  `.[test,ray,colmap,lint]`; its "samples/room.yaml" block named 3 of the file's 7 objects (a copy-paste run
  left boxes, sphere and cylinder unnamed); both now match the files they quote;
- README's example of a mistyped `complete()` keyword was `max_sidee=5`, a typo of `max_side`, which complete() does
  not take ("did you mean 'max_depth'?"); the README lists the keywords complete() takes (checked against its
  signature), says there is no max_side, and its typo is `max_depht`;
- samples/models/README.md's "depthkit evaluate samples/nyu-ednet.yaml --set predict.checkpoint=..." was refused as
  written (that pipeline has two predict stages); it sets predict.ednet.checkpoint.

Checked for every document: each `depthkit ...` line's subcommand exists and each `--option` is an option of it
(click introspection; README, benchmarks/*.md, the model cards, samples/*.yaml and the commands the sources'
messages tell a user to run), each `--set` fits the shipped pipeline or training config it is given with, each
benchmark command's options exist in its script, every `--option` that cli/, depthkit/ or plugins/ name is an
option of some depthkit command, every link and repository file the docs and messages name exists, and README's
plugin table lists the registered plugins.
"""
from __future__ import annotations

import re
from pathlib import Path

import click
import numpy as np
import pytest
import yaml
from cli_frames import invoke
from cli_result import one_line
from click.testing import CliRunner
from tiny_inputs import write_sequence

from depthkit.cli.errors import out_of_memory, reports_errors
from depthkit.cli.main import main

ROOT = Path(__file__).resolve().parents[2]
DOCS = [ROOT / "README.md", *sorted((ROOT / "benchmarks").glob("*.md")), ROOT / "depthkit" / "models" / "README.md",
        ROOT / "samples" / "models" / "README.md"]
#: Options the sources name that are no depthkit command's: other programs' (pip, torchrun, TUM's associate.py) and
#: the mistakes docstrings show (`depthkit run P --validate`, "an `option` that is no `--flag`").
FOREIGN = {"--force-reinstall", "--nproc_per_node", "--max_difference", "--offset", "--validate", "--flag"}


def _commands() -> dict[str, click.Command]:
    """Every depthkit command by its path ("run", "plugins show", "load export")."""
    out: dict[str, click.Command] = {}

    def walk(group: click.Group, ctx: click.Context, path: list[str]) -> None:
        for name in group.list_commands(ctx):
            command = group.get_command(ctx, name)
            assert command is not None, name
            out[" ".join([*path, name])] = command
            if isinstance(command, click.Group):
                walk(command, click.Context(command, parent=ctx, info_name=name), [*path, name])

    walk(main, click.Context(main, info_name="depthkit"), [])
    return out


COMMANDS = _commands()


def _options(command: click.Command) -> set[str]:
    return {o for p in command.params if isinstance(p, click.Option) for o in (*p.opts, *p.secondary_opts)}


def _context(path: str) -> click.Context:
    ctx = click.Context(main, info_name="depthkit")
    for i in range(len(path.split())):
        ctx = click.Context(COMMANDS[" ".join(path.split()[:i + 1])], parent=ctx, info_name=path.split()[i])
    return ctx


def test_out_of_memory_advice_names_only_options_of_the_command_that_ran():
    """Before: "(try a smaller image, --max-side, or fewer frames)" from evaluate, batch and fuse too."""
    for path in COMMANDS:
        ctx = _context(path)
        known = _options(ctx.command) | (_options(ctx.parent.command) if ctx.parent and ctx.parent.parent else set())
        line = out_of_memory(ctx)
        assert line.startswith("out of memory (try "), line
        assert set(re.findall(r"--[a-z][a-z-]*", line)) <= known, (path, line)
    assert "--max-side" in out_of_memory(_context("run")) and "--max-side" in out_of_memory(_context("load export"))
    for path in ("evaluate", "batch", "fuse"):
        assert out_of_memory(_context(path)) == "out of memory (try a smaller image or fewer --jobs)"


def test_a_memory_error_in_a_command_is_its_own_one_line():
    """The line a command's MemoryError gives (through `reports_errors`, as every command is wrapped)."""
    @click.command()
    @click.option("--jobs", default="1")
    @reports_errors
    def command(jobs):
        raise MemoryError

    done = CliRunner().invoke(command, ["--jobs", "2"])
    assert done.exit_code == 1 and "out of memory (try a smaller image or fewer --jobs)" in done.output, done.output


def _sampler_help(path: str) -> str:
    option = next(p for p in COMMANDS[path].params if p.name == "sampler")
    return " ".join(option.help.split())


def test_each_sampler_help_states_its_own_commands_default():
    """Before: every --sampler help said "random ground-truth pixels (default)", batch's and train's too."""
    assert "Default: dataset (its own sparse input" in _sampler_help("batch")
    assert "Default: the config's sampler" in _sampler_help("train")
    for path in ("evaluate", "fuse"):
        assert "Default: random; dataset with --sparse-map" in _sampler_help(path)
    assert "random for --samples alone" in _sampler_help("run")
    assert not any("(default)" in _sampler_help(p) for p in ("run", "evaluate", "batch", "fuse", "train"))


def test_fuse_over_its_block_budget_names_the_max_blocks_option(tmp_path):
    """Before: "... raise max-blocks, use a larger --voxel or a smaller --depth-max" (no such option)."""
    seq, _ = write_sequence(tmp_path, frames=1)
    line = one_line(invoke(tmp_path, "fuse", tmp_path / "linear.yaml", "--dataset", seq, "--max-blocks", "1",
                           "--out", tmp_path / "out"), 1, "over the budget of 1", "raise --max-blocks,")
    assert "--max-blocks" in _options(COMMANDS["fuse"]) and "raise max-blocks" not in line
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("command", ["evaluate", "batch"])
def test_a_tum_sequence_without_its_camera_names_a_way_the_command_has(tmp_path, command):
    """Before: "give the intrinsics (an intrinsics.json or --intrinsics)"; evaluate and batch have no --intrinsics."""
    seq, _ = write_sequence(tmp_path, frames=2)
    (seq / "intrinsics.json").unlink()
    line = one_line(invoke(tmp_path, command, tmp_path / "linear.yaml", "--dataset", seq, "--out", tmp_path / "out"),
                    1, "cannot tell the TUM camera", f"an intrinsics.json in {seq}", "depthkit fuse's --intrinsics")
    assert "--intrinsics" not in _options(COMMANDS[command]) and "or --intrinsics)" not in line
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize(("extra", "line"), [
    (["--gt", "DEPTH"], "--gt: for a COLMAP model only;"),  # was "--gt: for a COLMAP model or a --sparse-map only"
    (["--min-tri-angle", "3"], "--min-tri-angle: for a COLMAP model only;"),  # "--min-track-length/--min-tri-...
    (["--all-points"], "--all-points: for a COLMAP model only;"),  # was "--all-points, --splat-radius: ..."
    (["--scale", "2"], "--scale: for a COLMAP model or a --sparse-map only;"),
])
def test_colmap_options_on_a_plain_dataset_name_what_takes_them(tmp_path, extra, line):
    """Before: every COLMAP option on a plain dataset was "... for a COLMAP model or a --sparse-map only"; adding the
    --sparse-map that hint names was then refused ("for a COLMAP model only"). A refused point filter named all three
    filter options, --all-points also --splat-radius (not given). Each line names what was given and what takes it."""
    seq, _ = write_sequence(tmp_path, frames=2)
    extra = [str(seq / "depth") if w == "DEPTH" else w for w in extra]
    one_line(invoke(tmp_path, "evaluate", tmp_path / "linear.yaml", "--dataset", seq, *extra, "--out",
                    tmp_path / "out"), 2, f"depthkit: error: {line} {seq} is not a COLMAP model")
    assert not (tmp_path / "out").exists()


def test_validate_names_the_option_of_the_command_that_has_it(tmp_path):
    """Before: `depthkit validate` of a pipeline whose input is missing said "--rgb FILE overrides it", and of one with
    a load stage "... or --rgb/--sparse/--intrinsics"; validate has no --rgb (run has)."""
    (tmp_path / "p.yaml").write_text("inputs: {rgb: nope.png}\nstages:\n  - {stage: predict, plugin: linear}\n")
    line = one_line(invoke(tmp_path, "validate", tmp_path / "p.yaml"), 1, "p.yaml: input 'rgb': ",
                    "nope.png not found", "depthkit run's --rgb FILE overrides it)")
    assert "--rgb" not in _options(COMMANDS["validate"]) and "--rgb" in _options(COMMANDS["run"]), line
    (tmp_path / "q.yaml").write_text("- {type: load.rgb}\n- {stage: predict, plugin: linear}\n")  # was "or --rgb/…"
    one_line(invoke(tmp_path, "validate", tmp_path / "q.yaml"), 2, "unknown stage 'load'",
             "the input files go under 'inputs' or depthkit run's --rgb/--sparse/--intrinsics")


def test_help_texts_say_what_the_commands_do(tmp_path):
    """Before: "Add a edge stage"; `points/object_<id>.ply` for files named object_<id>_<name>.ply; --voxel and
    --depth-max in "metres" only; --jobs 1 (the default) under Ray unexplained; --matcher's two choices unnamed."""
    listing = CliRunner().invoke(main, ["load", "--help"]).output
    assert "Add an edge stage" in listing and "Add a edge" not in listing
    clouds = next(p for p in COMMANDS["run"].params if p.name == "point_clouds")
    assert "points/object_<id>[_<name>].ply" in clouds.help
    assert "one frame folder of a batch run" in " ".join(COMMANDS["view"].help.split())  # a batch folder is refused
    from depthkit.registry import get
    from depthkit.sfm import EXHAUSTIVE_UP_TO

    path = next(p for p in get("segment", "torch-model").params if p.name == "path")  # the README: "/ torch.export"
    assert "torch.export program (.pt2)" in path.doc, path.doc

    matcher = " ".join(next(p for p in COMMANDS["sfm"].params if p.name == "matcher").help.split())
    assert f"exhaustive = every pair (the default up to {EXHAUSTIVE_UP_TO} images), sequential = each" in matcher
    for path in ("evaluate", "batch", "fuse"):  # make_backend: jobs=1 with ray is every usable core
        jobs = next(p for p in COMMANDS[path].params if p.name == "jobs")
        assert jobs.default == "1" and "(there 1, the default, means every usable core)" in jobs.help, jobs.help
    for name in ("voxel", "depth_max"):
        option = next(p for p in COMMANDS["fuse"].params if p.name == name)
        assert "model units for a sparse model without --scale" in option.help, option.help
    v, u = np.mgrid[0:24, 0:32]
    rgb = np.stack([np.where(u < 16, 200, 40)] * 3, -1).astype(np.uint8)
    from depthkit.io.images import write_png

    write_png(tmp_path / "rgb.png", rgb)
    (tmp_path / "s.csv").write_text("u,v,depth\n" + "".join(f"{x},{y},{1.5 + 0.01 * x}\n" for x in range(2, 32, 5)
                                                          for y in range(2, 24, 5)))
    (tmp_path / "k.json").write_text('{"fx": 30, "fy": 30, "cx": 15.5, "cy": 11.5, "width": 32, "height": 24}')
    (tmp_path / "p.yaml").write_text("- {stage: segment, plugin: felzenszwalb}\n- {stage: predict, plugin: linear}\n")
    done = invoke(tmp_path, "run", tmp_path / "p.yaml", "--rgb", tmp_path / "rgb.png", "--sparse", tmp_path / "s.csv",
                  "--intrinsics", tmp_path / "k.json", "--point-clouds", "--no-meshes", "--no-preview",
                  "--out", tmp_path / "out")
    assert done.exit_code == 0, done.output
    names = sorted(p.name for p in (tmp_path / "out" / "points").iterdir())
    assert names and all(re.fullmatch(r"object_\d+(_\w+)?\.ply", n) for n in names), names
    meshes = next(p for p in COMMANDS["run"].params if p.name == "no_meshes")  # "Do not write PLY files." was it
    assert "--point-clouds still writes its points/" in " ".join(meshes.help.split())
    assert not any((tmp_path / "out" / n).exists() for n in ("objects", "objects_original", "scene.ply"))
    import json

    metrics = json.loads((tmp_path / "out" / "metrics.json").read_text())
    assert metrics["color_maps"]["depth_color.png"]["range"] == "99th percentile of the depth"
    assert metrics["depth_png_scale"] == 1000.0
    for path in ("run", "load export"):  # one frame has no dataset kind: "NYU 10, KITTI 80" never applied there
        helps = {p.name: " ".join(p.help.split()) for p in COMMANDS[path].params if isinstance(p, click.Option)}
        assert helps["color_max"].endswith("(default: the 99th percentile of the depth).") and "NYU" not in helps[
            "color_max"], helps["color_max"]
        assert "--gt-scale (with --gt), else --sparse-scale, else 1000 = mm" in helps["depth_png_scale"]


def _readme() -> str:
    return (ROOT / "README.md").read_text()


def test_the_readmes_room_yaml_block_is_samples_room_yaml():
    """Before: the block headed "# samples/room.yaml" named objects 1, 2 and 4 only (the file names all 7)."""
    from depthkit.pipeline import Pipeline

    block = re.search(r"```yaml\n(# samples/room\.yaml.*?)```", _readme(), re.S)
    assert block, "README: no yaml block headed '# samples/room.yaml'"
    shown = yaml.safe_load(block.group(1))
    shipped = yaml.safe_load((ROOT / "samples" / "room.yaml").read_text())
    assert shown["inputs"] == shipped["inputs"]
    assert Pipeline.from_data(shown).resolved_data() == Pipeline.from_data(shipped).resolved_data()


def test_the_readmes_setup_line_installs_what_setup_sh_installs():
    """Before: "pip install -e '.[test,ray,lint]'" beside a setup.sh that installs '.[test,ray,colmap,lint]'."""
    extras = re.search(r"pip install -q -e '(\.\[[a-z,]+\])'", (ROOT / "scripts" / "setup.sh").read_text()).group(1)
    line = next(ln for ln in _readme().splitlines() if ln.startswith("bash scripts/setup.sh"))
    assert f"pip install -e '{extras}'" in line, (extras, line)


def test_the_readmes_complete_keywords_are_its_signatures():
    """Before: README's example of a mistyped keyword was `max_sidee=5`, the typo of a `max_side` that complete()
    does not have (it said "did you mean 'max_depth'?"); the README lists the keywords, and they are the
    signature's."""
    import inspect

    import depthkit
    from depthkit.errors import UsageError

    text = " ".join(_readme()[_readme().index("`depthkit.complete(rgb, sparse, intrinsics"):].split("\n\n")[0].split())
    listed = re.search(r"the other keywords are (.*?) \(", text).group(1)
    named = re.findall(r"`(\w+)`", listed)
    signature = [p for p in inspect.signature(depthkit.complete).parameters
                 if p not in ("rgb", "sparse", "intrinsics", "pipeline", "overrides")]
    assert named == signature, (named, signature)
    typo = re.search(r"a typo such as `(\w+)=", text).group(1)
    with pytest.raises(UsageError, match=rf"unknown keyword argument '{typo}'; did you mean '(\w+)'"):
        depthkit.complete(np.zeros((4, 4, 3), np.uint8), np.ones((4, 4), np.float32), np.eye(3), **{typo: 5})


def test_the_readmes_voxel_block_budget_is_the_defaults():
    """Before: "default 200,000 blocks of 8³ voxels = 1.2 GiB"; 200,000 × 6 KiB is 1.1 GiB (1.2 GB)."""
    from depthkit.fusion.tsdf import TSDFSettings, _gib

    text = " ".join(_readme().split())
    blocks, size = re.search(r"`--max-blocks`, default ([\d,]+) blocks of 8³ voxels = ([\d.]+ GiB)", text).groups()
    settings = TSDFSettings()
    assert int(blocks.replace(",", "")) == settings.max_blocks and size == _gib(settings.budget_bytes), (blocks, size)


def _outside_parentheses(text: str) -> str:
    while re.search(r"\([^()]*\)", text):
        text = re.sub(r"\([^()]*\)", "", text)
    return text


def test_the_readmes_plugin_table_lists_the_registered_plugins():
    """README "Built-in plugins": each stage's row names exactly the plugins the registry has for it."""
    from depthkit.registry import list_plugins

    table = _readme()[_readme().index("## Built-in plugins"):]
    rows = dict(re.findall(r"^\| (\w+) \| (.*) \|$", table[:table.index("\n\n", table.index("| stage |"))], re.M))
    shown = {stage: set(re.findall(r"(?:^|, )`([\w-]+)`", _outside_parentheses(row))) for stage, row in rows.items()
             if stage != "stage"}
    registered: dict[str, set[str]] = {}
    for plugin in list_plugins():
        registered.setdefault(plugin.stage, set()).add(plugin.name)
    assert shown == registered, (shown, registered)


def _depthkit_lines(path: Path) -> list[tuple[int, list[str]]]:
    """(line, words after `depthkit`) of every depthkit command a document shows: code lines, `inline` commands and
    the pipelines' `# depthkit ...` comments; `\\` continuations joined, `[--opt]` brackets and `…` kept as words."""
    text = re.sub(r"\\\n\s*", " ", path.read_text())  # a joined line keeps the number of its first line, about
    out = []
    for m in re.finditer(r"(?:^|[\s`$#(])(?:\.venv/bin/)?depthkit(?=((?: -[qv])* [a-z]+[^`|\n]*))", text):
        words = m.group(1).split("#")[0].replace("[", " ").replace("]", " ").replace("|", " ").split()
        ends = [i for i, w in enumerate(words) if re.fullmatch(r"[(`'\"$]*(\.venv/bin/)?depthkit", w)]
        words = words[:ends[0]] if ends else words  # the next command starts there
        if words and words[0] in {p.split()[0] for p in COMMANDS}:
            out.append((text.count("\n", 0, m.start(1)) + 1, words))
    return out


def _named_command(words: list[str]) -> tuple[str, list[str]]:
    """(the command path, its words) of `depthkit WORDS`, past the global -q/-v."""
    words = [w for w in words if w not in ("-q", "-v")]
    path = words[0]
    if len(words) > 1 and f"{path} {words[1]}" in COMMANDS:
        path = f"{path} {words[1]}"
    return path, words


#: The mistakes cli/errors.py's docstrings show (`depthkit run P --validate`, `depthkit run P --jobs 2`).
MISTAKES = {("run", "--validate"), ("run", "--jobs")}


def test_every_depthkit_command_in_the_docs_has_its_options():
    """Each `depthkit SUB ... --opt` of README.md, benchmarks/*.md, the model cards, samples/*.yaml and the sources'
    messages ("... depthkit view DIR", "(see 'depthkit load export --help')"): SUB exists and --opt is an option of it
    (for `load`, of load or one of its stages; -q/-v/-h go anywhere)."""
    documents = [*DOCS, *sorted((ROOT / "samples").glob("*.yaml")), *sorted((ROOT / "cli").glob("*.py")),
                 *sorted((ROOT / "depthkit").rglob("*.py")), *sorted((ROOT / "plugins").rglob("*.py"))]
    seen = 0
    for doc in documents:
        for line, words in _depthkit_lines(doc):
            path, words = _named_command(words)
            known = _options(COMMANDS[path]) | {"-q", "-v", "-h", "--quiet", "--verbose", "--help"}
            if path.split()[0] == "load":
                known |= set().union(*(_options(c) for p, c in COMMANDS.items() if p.startswith("load")))
            for word in words:
                option = word.strip("(),;.:'\"`").split("=")[0]
                if re.fullmatch(r"--?[a-z][a-z0-9-]*", option) and (path, option) not in MISTAKES:
                    assert option in known, f"{doc.relative_to(ROOT)}:{line}: depthkit {path} has no {option}"
            seen += 1
    assert seen > 100, seen


PIPELINE_COMMANDS = ("run", "validate", "evaluate", "batch", "fuse")


def _accepted(doc: Path, line: int, load, *args) -> None:
    """`load(*args)` raises no UsageError; else the test fails naming the document's line."""
    from depthkit.errors import UsageError

    try:
        load(*args)
    except UsageError as err:
        pytest.fail(f"{doc.relative_to(ROOT)}:{line}: {err}")


def test_every_set_in_the_docs_fits_the_pipeline_it_is_given_with():
    """Before: samples/models/README.md's "depthkit evaluate samples/nyu-ednet.yaml --set predict.checkpoint=..." was
    refused ("only predict.ednet of the pipeline's 2 predict stages has 'checkpoint'"): it is predict.ednet.checkpoint.
    Each doc line running a shipped pipeline (a file of samples/ or a shipped name) takes its --set overrides, and
    each `depthkit train CONFIG --set KEY=VALUE` line its config keys."""
    from depthkit.cli.run import load_pipeline
    from depthkit.cli.train import _parse_overrides
    from depthkit.shipped import find_shipped
    from depthkit.training.config import load_config

    seen = 0
    for doc in [*DOCS, *sorted((ROOT / "samples").glob("*.yaml"))]:
        for line, words in _depthkit_lines(doc):
            path, words = _named_command(words)
            sets = [words[i + 1] for i, w in enumerate(words[:-1]) if w == "--set" and "=" in words[i + 1]
                    and not set("'\"") & set(words[i + 1])]  # a quoted value spread over lines is not split here
            if path == "train" and sets and (ROOT / words[1]).is_file():  # a config's keys (on this CPU: device cpu)
                values, given = _parse_overrides(tuple(sets))
                _accepted(doc, line, load_config, ROOT / words[1], {**values, "device": "cpu"}, given)
                seen += 1
            if path not in PIPELINE_COMMANDS or not sets or len(words) < 2:
                continue
            pipeline = find_shipped(words[1]) or (ROOT / words[1] if (ROOT / words[1]).is_file() else None)
            if pipeline is None:  # a placeholder (PIPELINE.yaml) or a user's file
                continue
            _accepted(doc, line, load_pipeline, str(pipeline), tuple(sets))
            seen += 1
    assert seen >= 8, seen


def test_every_benchmark_command_in_the_docs_has_its_options():
    """`.venv/bin/python benchmarks/X.py --opt ...` in the docs: X.py exists and declares --opt (argparse)."""
    seen = 0
    for doc in DOCS:
        text = re.sub(r"\\\n\s*", " ", doc.read_text())
        for m in re.finditer(r"python (benchmarks/\w+\.py)([^\n`|]*)", text):
            script = ROOT / m.group(1)
            assert script.is_file(), f"{doc.name}: {m.group(1)} does not exist"
            source = script.read_text()
            for option in set(re.findall(r"(?<![\w-])(--[a-z][a-z0-9-]*)", m.group(2).split("#")[0])):
                assert re.search(rf"['\"]{re.escape(option)}['\"]", source), f"{doc.name}: {m.group(1)} has no {option}"
            seen += 1
    assert seen > 20, seen


def test_every_option_the_sources_name_exists():
    """Every `--option` that cli/, depthkit/ and plugins/ name (in an error, warning, help text, docstring or
    comment) is an option of a depthkit command, or one of `FOREIGN` (other programs' options, and the mistyped
    options the docstrings show as examples); a hint naming `max-blocks` without its dashes is caught by the fuse
    test above."""
    known = set().union(*(_options(c) for c in COMMANDS.values())) | {"--help", "--version", "--verbose", "--quiet"}
    sources = [*sorted((ROOT / "cli").glob("*.py")), *sorted((ROOT / "depthkit").rglob("*.py")),
               *sorted((ROOT / "plugins").rglob("*.py"))]
    named = {(path, option) for path in sources for option in re.findall(r"(?<![\w-])--[a-z][a-z0-9_-]*",
                                                                          path.read_text())}
    unknown = {f"{path.relative_to(ROOT)}: {option}" for path, option in named if option not in known | FOREIGN}
    assert not unknown, sorted(unknown)



#: Paths the sources name that are not in this checkout on purpose: an installed wheel's copy, a mistyped name.
NOT_HERE = {"depthkit/pipelines/nyu.yaml", "samples/room.json"}


def test_every_file_the_docs_and_messages_name_exists():
    """Each relative Markdown link of the docs, and each repository file (samples/…, benchmarks/…, depthkit/…) that
    the docs or the sources name, exists in the checkout."""
    for doc in DOCS:
        for link in re.findall(r"\]\(([^)#\s]+)", doc.read_text()):
            assert link.startswith("http") or (doc.parent / link).exists(), f"{doc.relative_to(ROOT)}: {link}"
    sources = [*DOCS, *sorted((ROOT / "cli").glob("*.py")), *sorted((ROOT / "depthkit").rglob("*.py")),
               *sorted((ROOT / "plugins").rglob("*.py"))]
    pattern = r"(?<![\w/.-])((?:samples|benchmarks|depthkit|docs|plugins|cli|scripts|tests)/[\w./-]+\." \
              r"(?:md|py|yaml|pt|png|json|sh))"
    named = {name for path in sources for name in re.findall(pattern, path.read_text())}
    missing = sorted(n for n in named - NOT_HERE if not (ROOT / n).exists())
    assert len(named) > 50 and not missing, missing
