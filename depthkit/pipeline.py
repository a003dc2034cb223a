"""Pipelines: an ordered list of `{stage, plugin, params}` read from YAML or JSON.

File forms accepted::

    # a plain list
    - {stage: segment, plugin: felzenszwalb, params: {scale: 200}}
    - {type: predict.linear}            # PDAL-style shorthand
    # or a mapping with optional inputs (paths relative to the file)
    inputs: {rgb: room/rgb.png, sparse: room/sparse.csv, intrinsics: room/intrinsics.json}
    stages:
      - {stage: segment, plugin: labels}

`Pipeline.validate()` checks, before any work, that every plugin exists, its
parameters are known and well typed (and pass the plugin's own data-free `check`),
each stage's required frame fields are provided by the inputs or an earlier stage,
and some stage produces a depth map. `depthkit validate` and every command that
runs a pipeline (run, load … export, batch, evaluate, fuse) call it, so what
`validate` passes they do not refuse for the pipeline itself.
"""
from __future__ import annotations

import contextlib
import os
import sys
import threading
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from depthkit.errors import UsageError
from depthkit.frame import Frame
from depthkit.plugin import Plugin, is_file_param, plugin_code, plugin_reads, run_check_frame
from depthkit.progress import eprint
from depthkit.registry import STAGES, get, registry

#: Fields every frame starts with.
BASE_FIELDS: frozenset[str] = frozenset({"rgb", "sparse", "intrinsics"})
#: Fields holding a depth map (`Frame.result_depth`): a pipeline must produce one of them.
DEPTH_FIELDS: frozenset[str] = frozenset({"depth", "depth_pred"})
#: Most stages a pipeline may have: real ones have up to ten; each stage costs milliseconds per frame even when it does
#: nothing, so a generated 20000-stage file ran for minutes on a 320x240 frame.
MAX_STAGES = 256
INPUT_KEYS = ("rgb", "sparse", "intrinsics", "gt", "labels", "sparse_scale", "gt_scale", "depth_png_scale",
              "original_size")
#: The `inputs` that name a file (relative to the pipeline file's folder); the others are settings.
FILE_INPUTS = ("rgb", "sparse", "intrinsics", "gt", "labels")


@dataclass
class StageSpec:
    """One pipeline entry: which stage kind, which plugin, with which parameters."""

    stage: str
    plugin: str
    params: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        for name in ("stage", "plugin"):
            if not isinstance(getattr(self, name), str):
                raise UsageError(f"StageSpec: '{name}' must be a name (text), got {getattr(self, name)!r}")
        if self.params is None:
            self.params = {}
        if not isinstance(self.params, dict):
            raise UsageError(f"StageSpec {self.stage}.{self.plugin}: 'params' must be a dict of parameter names to "
                             f"values, got {type(self.params).__name__}")

    @property
    def key(self) -> str:
        return f"{self.stage}.{self.plugin}"

    def to_dict(self) -> dict[str, Any]:
        return {"stage": self.stage, "plugin": self.plugin, "params": dict(self.params)}


def parse_value(raw: str) -> Any:
    """A command-line `KEY=VALUE` value as YAML (`20`, `0.5`, `true`, `{a: 1}`); text that is not YAML stays text.

    >>> parse_value("0.5"), parse_value("{bad"), parse_value("")
    (0.5, '{bad', '')
    """
    import yaml

    from depthkit.io.configfile import check_expansion, safe_loader

    if not raw.strip():
        return ""
    where = f"value {raw[:40]!r}"
    try:
        value = yaml.load(raw, Loader=safe_loader(where))  # noqa: S506 - a SafeLoader subclass (010 is ten, 1:30 text)
    except (yaml.YAMLError, RecursionError, ValueError):
        return raw
    check_expansion(value, where)
    return value


def parse_param(stage: str, plugin: str, key: str, raw: str) -> Any:
    """`parse_value`, except that a text (`str`) parameter keeps the text as typed: YAML would turn `010` into 8,
    `2020-01-01` into a date and `on` into true (`null` still means none)."""
    value = parse_value(raw)
    if isinstance(value, str) or value is None:
        return value
    try:
        cls = get(stage, plugin)
    except UsageError:  # reported, with its hints, when the pipeline is built
        return value
    declared = next((p for p in cls.params if p.name == key), None)
    return raw.strip() if declared is not None and declared.type is str else value


@dataclass
class Pipeline:
    """An ordered chain of stage specs, plus optional default inputs."""

    stages: list[StageSpec]
    inputs: dict[str, str] = field(default_factory=dict)
    source: str = "<pipeline>"

    def __post_init__(self) -> None:
        if not isinstance(self.stages, list) or not all(isinstance(s, StageSpec) for s in self.stages):
            got = type(self.stages).__name__ if not isinstance(self.stages, list) else \
                f"a list holding {next(type(s).__name__ for s in self.stages if not isinstance(s, StageSpec))}"
            raise UsageError(f"Pipeline: stages must be a list of StageSpec, got {got} (a list of "
                             "{stage, plugin, params} dicts: Pipeline.from_data)")
        if not isinstance(self.inputs, dict):
            raise UsageError(f"Pipeline: inputs must be a dict, got {type(self.inputs).__name__}")

    # -- reading --------------------------------------------------------------
    @classmethod
    def from_file(cls, path: str | Path | bytes) -> Pipeline:
        """Read a pipeline file, or a shipped pipeline by name (`nyu`, `room`, …; see `depthkit.shipped`)."""
        if isinstance(path, bytes):
            path = os.fsdecode(path)
        if not isinstance(path, (str, os.PathLike)):
            raise UsageError(f"pipeline: expected a pipeline file path or a shipped pipeline's name (str or Path), got "
                             f"{type(path).__name__}")
        typed, path = str(path), Path(path)  # typed: './nyu' or 'nyu/' names a local path, never a shipped one
        if not path.exists() and os.path.lexists(path):  # a broken or looping symbolic link: say so
            from depthkit.io.paths import describe_missing

            raise UsageError(describe_missing(path, "pipeline"))
        from depthkit.shipped import find_shipped

        shipped = find_shipped(typed)
        if not path.exists() or (path.is_dir() and shipped is not None):  # a folder nyu/ does not hide `nyu`
            if shipped is None:
                from depthkit.io.paths import check_resolvable

                check_resolvable(typed, "pipeline", UsageError)
                from depthkit.shipped import catalogue

                entries = catalogue()
                names = ", ".join(e["name"] for e in entries if e["kind"] == "pipeline")
                stem = typed[:-5] if typed.endswith(".yaml") else typed
                if any(e["kind"] == "training" and e["name"] == stem for e in entries):
                    raise UsageError(f"{path}: is a shipped training config, not a pipeline: depthkit train {stem} "
                                     f"(shipped pipelines: {names})")
                near = _near_miss(path) or _near_shipped(stem, [e["name"] for e in entries if e["kind"] == "pipeline"])
                raise UsageError(f"{path}: pipeline file not found (nor a shipped pipeline: {names}){near}")
            path, shipped = shipped, None
        if path.is_dir():
            raise UsageError(f"{path}: is a folder; expected a pipeline file (YAML or JSON list of stages) or a "
                             "shipped pipeline's name (depthkit pipelines list)")
        from depthkit.io.configfile import read_config_text

        try:
            data = _parse(read_config_text(path, "pipeline"), path)
            pipe = cls.from_data(data, source=str(path))
        except UsageError as err:
            if shipped is None:
                raise
            raise UsageError(f"{err} (this local file hides the shipped pipeline '{path}', which is {shipped})") \
                from None
        base = path.parent
        pipe.inputs = {k: (v if k not in FILE_INPUTS else _input_beside(base, v)) for k, v in pipe.inputs.items()}
        for spec in pipe.stages:
            spec.params = {k: _beside(base, v) if is_file_param(k) else v for k, v in spec.params.items()}
        return pipe

    @classmethod
    def from_data(cls, data: Any, source: str = "<pipeline>") -> Pipeline:
        inputs: dict[str, Any] = {}
        if isinstance(data, dict):
            unknown = set(data) - {"stages", "inputs", "name", "description"}
            if unknown:
                hint = ""
                if "model" in unknown:
                    hint = "; it looks like a training config: depthkit train FILE"
                elif "pipeline" in unknown:
                    hint = "; the list of stages goes under 'stages', where PDAL says 'pipeline'"
                elif unknown & {"stage", "plugin", "type"}:
                    hint = "; a pipeline of one stage is still a list: - {stage: ..., plugin: ...}"
                raise UsageError(f"{source}: unknown top-level key(s) {', '.join(sorted(unknown))} (expected stages, "
                                 f"inputs){hint}")
            inputs = data.get("inputs") or {}
            if not isinstance(inputs, dict):
                raise UsageError(f"{source}: 'inputs' must be a mapping of {', '.join(INPUT_KEYS)}")
            bad = set(inputs) - set(INPUT_KEYS)
            if bad:
                hint = ("; the scale of a depth PNG input is sparse_scale or gt_scale" if "depth_scale" in bad else "")
                raise UsageError(f"{source}: unknown input(s) {', '.join(sorted(map(str, bad)))} (expected "
                                 f"{', '.join(INPUT_KEYS)}){hint}")
            for key, value in inputs.items():
                _check_input(key, value, source)
            data = data.get("stages")
        if not isinstance(data, list) or not data:
            raise UsageError(f"{source}: expected a non-empty list of stages ({{stage, plugin, params}} entries)")
        stages = [_stage_from_entry(entry, i, source) for i, entry in enumerate(data, start=1)]
        return cls(stages=stages, inputs={k: v for k, v in inputs.items()}, source=source)

    def to_data(self) -> list[dict[str, Any]]:
        return [s.to_dict() for s in self.stages]

    def resolved_data(self) -> list[dict[str, Any]]:
        """Every stage with all its parameters, defaults filled in, in the plugin's declared order.

        Values are plain YAML/JSON types (tuples become lists), so `yaml.safe_dump({"stages": ...})`
        gives a pipeline file that `depthkit run` accepts and that reproduces this pipeline.
        Raises `UsageError` for an unknown plugin or parameter, like `build`.
        """
        out: list[dict[str, Any]] = []
        for spec in self.stages:
            cls = get(spec.stage, spec.plugin)
            values = cls.validate_params(spec.params)
            params = {p.name: _plain(values[p.name]) for p in cls.params}
            out.append({"stage": spec.stage, "plugin": spec.plugin, "params": params})
        return out

    # -- overrides ------------------------------------------------------------
    def apply_overrides(self, overrides: Iterable[str]) -> None:
        """Apply `stage.param=value` (or `stage.plugin.param=value`, or `stage=plugin`) strings.

        Values are parsed as YAML scalars, so `20`, `0.5`, `true` and `smoothed` all work.
        """
        if isinstance(overrides, (str, bytes, dict)) or not isinstance(overrides, Iterable):
            hint = f" (pass [{overrides!r}])" if isinstance(overrides, str) else \
                f" (pass [{', '.join(repr(f'{k}={v}') for k, v in list(overrides.items())[:2])}])" \
                if isinstance(overrides, dict) and overrides else ""
            raise UsageError(f"overrides: expected a list of 'STAGE.PARAM=VALUE' or 'STAGE=PLUGIN' texts, got "
                             f"{type(overrides).__name__}{hint}")
        overrides = list(overrides)
        for text in overrides:
            if not isinstance(text, str):
                raise UsageError(f"overrides: expected 'STAGE.PARAM=VALUE' or 'STAGE=PLUGIN' texts, got "
                                 f"{type(text).__name__} {text!r}")
        import copy

        original = copy.deepcopy(self.stages)  # a refused override leaves the pipeline as it was
        try:
            self._apply_overrides(overrides)
        except BaseException:
            self.stages = original
            raise

    def _apply_overrides(self, overrides: list[str]) -> None:
        # (stage index, param) -> (text, value): a conflicting repeat is refused, whether it names the stage as
        # STAGE.PARAM or STAGE.PLUGIN.PARAM
        given: dict[tuple[int, str], tuple[str, Any]] = {}
        dropped: dict[tuple[int, str], tuple[str, str]] = {}  # set before a swap of its stage: (its text, the swap's)
        swapped: dict[int, tuple[str, Any]] = {}  # stage index -> (the swap's text, the plugin name)
        for text in overrides:
            if "=" not in text:
                raise UsageError(f"--set {text!r}: expected STAGE.PARAM=VALUE (e.g. deform.iterations=20) or "
                                 "STAGE=PLUGIN")
            key, raw = text.split("=", 1)
            parts = key.strip().split(".")
            value = parse_value(raw)
            if self._is_swap(parts):
                matches = [i for i, s in enumerate(self.stages) if s.stage == parts[0]
                           and (len(parts) == 1 or s.plugin == parts[1])]
                if not matches:
                    raise UsageError(f"--set {text!r}: the pipeline has no '{parts[0]}' stage (stages: "
                                     f"{', '.join(s.stage for s in self.stages)})")
                kinds = sorted({self.stages[i].plugin for i in matches})
                if len(kinds) > 1:  # `predict=linear` on guided -> ednet made both predictors linear
                    keys = ", ".join(self.stages[i].key for i in matches)
                    raise UsageError(f"--set {text!r}: the pipeline has {len(matches)} {parts[0]} stages ({keys}); "
                                     f"name the one to swap: --set {parts[0]}.{kinds[0]}={raw.strip()}")
                name = value if isinstance(value, str) else raw.strip()  # str(value) made `null` 'None'
                for i in matches:  # `--set predict=linear --set predict=nearest`: the last one won
                    if i in swapped and swapped[i][1] != name:
                        raise UsageError(f"--set {swapped[i][0]!r} and --set {text!r} swap the same stage to "
                                         "different plugins; give one")
                    spec = self.stages[i]
                    if i not in swapped and spec.plugin == name and spec.params:  # dropped them without a word
                        raise UsageError(f"--set {text!r}: stage {i + 1} runs {spec.key} already, with parameters "
                                         f"({', '.join(sorted(spec.params))}) that a swap would drop for the "
                                         "defaults; drop the swap, or set one of its parameters instead")
                    swapped[i] = (text, name)
                for i in matches:
                    self.stages[i].plugin, self.stages[i].params = name, {}
                for target in [t for t in given if t[0] in matches]:  # a swap starts afresh
                    dropped[target] = (given.pop(target)[0], text)
                continue
            if len(parts) == 2:
                stage, param, plugin = parts[0], parts[1], None
                self._check_shared_param(text, stage, param)
            elif len(parts) == 3:
                stage, plugin, param = parts
            else:
                raise UsageError(f"--set {text!r}: expected STAGE.PARAM=VALUE")
            indices = [i for i, s in enumerate(self.stages)
                       if s.stage == stage and (plugin is None or s.plugin == plugin)]
            if not indices:
                raise UsageError(f"--set {text!r}: the pipeline has no "
                                 f"'{stage if plugin is None else stage + '.' + plugin}' stage (stages: "
                                 f"{', '.join(s.key for s in self.stages)})")
            for i in indices:
                target = (i, param)
                if target in given and given[target][1] != value:
                    raise UsageError(f"--set {given[target][0]!r} and --set {text!r} set the same parameter to "
                                     "different values; give it once")
                given[target] = (text, value)
                dropped.pop(target, None)
                s = self.stages[i]
                s.params[param] = parse_param(s.stage, s.plugin, param, raw)
        if dropped:
            earlier, swap = next(iter(dropped.values()))
            raise UsageError(f"--set {earlier!r} comes before --set {swap!r}, which starts that stage afresh with the "
                             "new plugin's defaults; give the parameter after the swap")

    def _is_swap(self, parts: list[str]) -> bool:
        """True for the dotted parts of a `--set` key that swaps a plugin: `STAGE`, or `STAGE.PLUGIN` naming one of
        the pipeline's stages by its plugin (and no parameter of that plugin); False for a parameter's key."""
        if len(parts) == 1:
            return True
        if len(parts) != 2:
            return False
        for s in self.stages:
            if s.stage == parts[0] and s.plugin == parts[1]:
                return parts[1] not in (_declared(s) or set())
        return False

    def _check_shared_param(self, text: str, stage: str, param: str) -> None:
        """`STAGE.PARAM=VALUE` where several `STAGE` stages run different plugins and only some declare PARAM:
        refused, naming the `STAGE.PLUGIN.PARAM` forms (it said that the others' plugin had no such parameter)."""
        having: list[str] = []
        lacking: list[str] = []
        for s in self.stages:
            if s.stage != stage:
                continue
            declared = _declared(s)
            if declared is None:
                return
            (having if param in declared else lacking).append(s.plugin)
        if having and lacking:
            forms = " or ".join(f"--set {stage}.{p}.{param}=..." for p in dict.fromkeys(having))
            raise UsageError(f"--set {text!r}: only {', '.join(f'{stage}.{p}' for p in dict.fromkeys(having))} of "
                             f"the pipeline's {len(having) + len(lacking)} {stage} stages has '{param}'; name it: "
                             f"{forms}")

    # -- validation -----------------------------------------------------------
    def build(self, available: Iterable[str] = BASE_FIELDS) -> list[Plugin]:
        """Instantiate every plugin after checking names, parameters and field flow."""
        if len(self.stages) > MAX_STAGES:
            raise UsageError(f"{self.source}: {len(self.stages)} stages; a pipeline has at most {MAX_STAGES} (a stage "
                             "repeated by mistake, or a generated file?)")
        fields = None if isinstance(available, (str, bytes)) or not isinstance(available, Iterable) \
            else list(available)
        if fields is None or not all(isinstance(f, str) for f in fields):
            raise UsageError(f"available: expected frame field names (a set or list of str such as "
                             f"{{'rgb', 'sparse', 'gt'}}), got {available!r}")
        have = set(fields) | BASE_FIELDS
        plugins: list[Plugin] = []
        had: list[frozenset[str]] = []  # the fields each stage found on the frame
        for i, spec in enumerate(self.stages, start=1):
            cls = get(spec.stage, spec.plugin)
            with plugin_code(cls, "__init__"):
                plugin = cls(**spec.params)
            with plugin_code(cls, "check"):
                cls.check(plugin.params_values, frozenset(have))
            missing = [f for f in cls.requires if f not in have]
            if missing:
                later = self._later_provider(i, missing)
                if later:
                    raise UsageError(f"{self.source}: stage {i} ({spec.key}) requires {', '.join(missing)}, which "
                                     f"only the later {later} provides; stages run in the order listed: put it before "
                                     f"stage {i}")
                providers = _providers_of(missing)
                hint = f" (add a stage that provides it, e.g. {providers})" if providers else ""
                raise UsageError(
                    f"{self.source}: stage {i} ({spec.key}) requires {', '.join(missing)}, "
                    f"which no earlier stage or input provides{hint}"
                )
            had.append(frozenset(have))
            have.update(cls.provides)
            plugins.append(plugin)
        self._check_order(plugins, had)
        return plugins

    def _later_provider(self, index: int, fields: list[str]) -> str:
        """"stage K (stage.plugin)" for the first stage after stage `index` (1-based) providing one of `fields`."""
        for k, spec in enumerate(self.stages[index:], start=index + 1):
            try:
                provides = get(spec.stage, spec.plugin).provides
            except UsageError:  # refused, with its hints, when the loop reaches it
                return ""
            if set(fields) & set(provides):
                return f"stage {k} ({spec.key})"
        return ""

    def _check_order(self, plugins: list[Plugin], had: list[frozenset[str]]) -> None:
        """Refuse a stage placed after one that reads its output: `predict.guided` (barriers: auto) then
        `segment.felzenszwalb` ran without the segments; `predict.guided` then `edge.canny` made edges nothing read.

        Stage i providing field f comes too late when an earlier stage j reads f (`Plugin.reads`: required or
        used when present) and found no f on the frame, unless stage i depends on stage j's output (directly or
        through stages between: `segment.objects` after the predictor whose depth it measures). A stage whose
        output no stage reads (`predict.linear` then `segment.slic`, for labels.png) is accepted: it is a result;
        so is a field of j's `either_order` (`segment.geometric` then `predict.linear`: geometry from the samples).
        """
        reads = [plugin_reads(p, have) for p, have in zip(plugins, had, strict=True)]
        depends: list[set[int]] = []  # the earlier stages each stage's inputs came from, transitively
        for i, wanted in enumerate(reads):
            deps: set[int] = set()
            for f in wanted:
                source = next((k for k in range(i - 1, -1, -1) if f in plugins[k].provides), None)
                if source is not None:
                    deps |= {source} | depends[source]
            depends.append(deps)
        for i, plugin in enumerate(plugins):
            for j in range(i):
                late = [f for f in plugin.provides
                        if f in reads[j] and f not in had[j] and f not in type(plugins[j]).either_order]
                if late and j not in depends[i]:
                    raise UsageError(
                        f"{self.source}: stage {i + 1} ({plugin.qualified_name()}) provides {', '.join(late)}, which "
                        f"the earlier stage {j + 1} ({plugins[j].qualified_name()}) reads; stages run in the order "
                        f"listed: put the {plugin.stage} stage before stage {j + 1}")

    def validate(self, available: Iterable[str] = BASE_FIELDS) -> list[Plugin]:
        """`build`, plus what every run that writes a result needs: a stage that produces a depth map."""
        plugins = self.build(available)
        if not any(set(p.provides) & DEPTH_FIELDS for p in plugins):
            stages = ", ".join(s.key for s in self.stages)
            raise UsageError(f"{self.source}: no stage produces a depth map (stages: {stages}); add a predict "
                             f"stage (e.g. predict.linear) or a rasterize stage")
        return plugins

    # -- running --------------------------------------------------------------
    def run(self, frame: Frame, plugins: list[Plugin] | None = None, progress: bool = False,
            after_stage: Callable[[Frame], None] | None = None) -> Frame:
        """Run every stage on `frame` in order (after every stage's `check_frame`), then its confidence
        (`depthkit.confidence.frame_confidence`). What the stages print goes to stderr.

        Per-stage seconds go to `frame.log["seconds"]`. `after_stage(frame)` (optional) is called after each stage:
        a caller's check that can refuse the frame as soon as a stage made it refusable (e.g. more meshes than
        its output writes, `depthkit.io.outputs.check_object_count`), not after the remaining stages.
        """
        if not isinstance(progress, bool):  # progress="no" is true: it printed every stage
            raise UsageError(f"progress: expected True or False, got {progress!r}")
        if after_stage is not None and not callable(after_stage):
            raise UsageError(f"after_stage: expected a function of the frame or None, got {type(after_stage).__name__}")
        if not isinstance(frame, Frame):
            raise UsageError(f"frame: expected a depthkit.frame.Frame, got {type(frame).__name__} (a dataset sample: "
                             "sample.to_frame())")
        if plugins is None:
            plugins = self.build(frame.available())
            record = self.resolved_data()
        else:
            if isinstance(plugins, Plugin) or not isinstance(plugins, (list, tuple)) \
                    or not all(isinstance(p, Plugin) for p in plugins):
                raise UsageError(f"plugins: expected the list of plugins Pipeline.build returns, got "
                                 f"{type(plugins).__name__}")
            record = self.resolved_data()
            for p in plugins:  # stages changed after build: the record would name plugins that did not run
                ran = {"stage": p.stage, "plugin": p.name,
                       "params": {q.name: _plain(p.params_values[q.name]) for q in type(p).params}}
                if ran not in record:
                    raise UsageError(f"{self.source}: plugin {p.qualified_name()} (with these parameters) is no "
                                     f"stage of this pipeline now (stages: {', '.join(s.key for s in self.stages)}); "
                                     "the pipeline changed after build: build it again")
        timings = frame.log.setdefault("seconds", {})
        frame.aux["pipeline"] = record
        with stages_print_to_stderr():  # what a plugin prints: stdout carries only a command's results
            for plugin in plugins:  # every stage's files and frame conditions before the first stage runs
                run_check_frame(plugin, frame)
            for plugin in plugins:
                t0 = time.perf_counter()
                if progress:
                    eprint(f"depthkit: {frame.name}: {plugin.qualified_name()} ...")
                plugin(frame)
                timings[plugin.qualified_name()] = round(time.perf_counter() - t0, 4)
                if after_stage is not None:
                    after_stage(frame)
        if frame.result_depth() is not None:
            from depthkit.confidence import frame_confidence

            t0 = time.perf_counter()
            frame_confidence(frame)
            timings["confidence"] = round(time.perf_counter() - t0, 4)
        return frame


def stage_files(stages: list[dict[str, Any]], name: str) -> list[tuple[int, str, str]]:
    """(stage position from 1, parameter, file) for every text parameter of the resolved `stages` that names an
    existing file, `{name}` read as the frame's name `name` (predict.file's `preds/{name}.npy`): the files a run
    reads besides its inputs, which its output folder may not replace."""
    import os

    found = []
    for i, stage in enumerate(stages, start=1):
        for key, value in (stage.get("params") or {}).items():
            if isinstance(value, str) and value and os.path.isfile(value.replace("{name}", name)):
                found.append((i, str(key), value.replace("{name}", name)))
    return found


def stage_inputs(stages: list[dict[str, Any]], names: list[str]) -> list[str]:
    """Every file a stage's parameter names for any of the frames `names` (`stage_files`), once each: what a
    dataset run's output folder may not hold (`batch --out preds --overwrite` replaced the predictions it read)."""
    templated = any("{name}" in str(v) for stage in stages for v in (stage.get("params") or {}).values())
    return list(dict.fromkeys(path for name in (names if templated else names[:1] or [""])
                              for _, _, path in stage_files(stages, name)))


def _input_beside(base: Path, value: str) -> str:
    """A file input of a pipeline file, relative to its folder; `~/x.png` with no such file there stays as typed,
    so the line that refuses it says so (it named `FOLDER/~/x.png`)."""
    if Path(value).is_absolute():
        return value
    found = str((base / value).resolve())
    return value if value.startswith("~") and not os.path.lexists(found) and not os.path.lexists(value) else found


def _beside(base: Path, value: Any) -> Any:
    """A relative file parameter of a pipeline file: as written (the current folder) when it is there, else the file
    beside the pipeline file, as its `inputs` are (for a `{name}` template: the template's folder)."""
    if not isinstance(value, str) or not value or Path(value).is_absolute():
        return value
    if "{name}" in value:
        folder = Path(value).parent
        if folder == Path(".") or folder.is_dir() or not (base / folder).is_dir():
            return value
        return str(base.resolve() / value)
    if Path(value).exists() or not (base / value).exists():
        return value
    return str((base / value).resolve())


class _StageStdout:
    """`sys.stdout` while some thread runs stages: that thread's writes go to `sys.stderr`, every other thread's to
    the stream it replaced (a command's results, a caller's own prints)."""

    def __init__(self, real: Any) -> None:
        self.real = real

    def _target(self) -> Any:
        return sys.stderr if getattr(_STAGE_THREADS, "depth", 0) else self.real

    def write(self, text: str) -> int:
        target = self._target()  # None: sys.stderr is None (pythonw, an embedding host), where the text goes nowhere
        return len(text) if target is None else target.write(text)

    def flush(self) -> None:
        target = self._target()
        if target is not None:
            target.flush()

    def __getattr__(self, name: str) -> Any:
        return getattr(self._target(), name)


_STAGE_THREADS = threading.local()  # .depth: how many Pipeline.run calls this thread is inside
_STDOUT_LOCK = threading.Lock()
_stdout_users = 0


@contextlib.contextmanager
def stages_print_to_stderr() -> Any:
    """Send what this thread prints to stderr for the block. Unlike `contextlib.redirect_stdout` (one process-wide
    swap), runs in other threads neither have their prints moved nor, ending in another order, leave `sys.stdout`
    pointing at stderr for good."""
    global _stdout_users
    with _STDOUT_LOCK:
        if _stdout_users == 0 or not isinstance(sys.stdout, _StageStdout):
            sys.stdout = _StageStdout(sys.stdout)
        router = sys.stdout
        _stdout_users += 1
    _STAGE_THREADS.depth = getattr(_STAGE_THREADS, "depth", 0) + 1
    try:
        yield
    finally:
        _STAGE_THREADS.depth -= 1
        with _STDOUT_LOCK:
            _stdout_users -= 1
            if _stdout_users == 0 and sys.stdout is router:
                sys.stdout = router.real


def _plain(value: Any) -> Any:
    """A parameter value as plain YAML/JSON data (tuples -> lists, numpy scalars -> Python, Paths -> str)."""
    if isinstance(value, dict):
        return {str(k) if not isinstance(k, (int, float, bool)) else k: _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    if isinstance(value, (str, int, float, bool)) or value is None:
        return value
    item = getattr(value, "item", None)
    if callable(item):
        return item()
    return str(value)



def _declared(spec: StageSpec) -> set[str] | None:
    """The parameter names of `spec`'s plugin; None for an unknown plugin (refused, with its hints, when the
    pipeline is built)."""
    try:
        return {p.name for p in get(spec.stage, spec.plugin).params}
    except UsageError:
        return None


def _near_shipped(typed: str, names: list[str]) -> str:
    """"; did you mean the shipped pipeline 'room'?" for a name a letter off a shipped one, else ""."""
    import difflib

    # ROOM, room.yml, samples/room.yaml: the stem, in lower case, without a pipeline file's suffix
    stem = os.path.basename(typed.rstrip("/" + (os.altsep or ""))).lower()
    for suffix in (".yaml", ".yml", ".json"):
        stem = stem.removesuffix(suffix)
    exact = [n for n in names if n == stem]
    close = exact or (difflib.get_close_matches(stem, names, n=1, cutoff=0.75) if "/" not in typed else [])
    return f"; did you mean the shipped '{close[0]}'?" if close else ""


def _near_miss(path: Path) -> str:
    """"; did you mean samples/room.yaml?" for a pipeline path that names a file beside it under another spelling
    (`.yml` for `.yaml`, a letter off: difflib's closest name in the same folder), else ""."""
    import difflib

    folder = path.parent if str(path.parent) else Path(".")
    try:
        names = [p.name for p in folder.iterdir() if p.suffix.lower() in (".yaml", ".yml", ".json") and p.is_file()]
    except OSError:
        return ""
    close = difflib.get_close_matches(path.name, names, n=1, cutoff=0.75)
    return f"; did you mean {folder / close[0]}?" if close else ""

def _parse(text: str, path: Path) -> Any:
    from depthkit.io.configfile import load_json, load_yaml

    return load_json(text, str(path)) if path.suffix.lower() == ".json" else load_yaml(text, str(path))


def _stage_from_entry(entry: Any, index: int, source: str) -> StageSpec:
    where = f"{source}: stage {index}"
    if not isinstance(entry, dict):
        hint = f" {entry!r} (write {{\"type\": \"{entry}\"}})" if isinstance(entry, str) and "." in entry.strip(".") \
            and len(entry) <= 60 and entry.isprintable() else ""
        raise UsageError(f"{where}: expected a mapping with 'stage' and 'plugin', got {type(entry).__name__}{hint}")
    entry = dict(entry)
    if "type" in entry:
        kind = entry.pop("type")
        if not isinstance(kind, str) or "." not in kind:
            from depthkit.io.configfile import brief

            raise UsageError(f"{where}: 'type' must look like 'stage.plugin', got {brief(kind)}")
        for key, part in zip(("stage", "plugin"), kind.split(".", 1), strict=True):
            if key in entry and entry[key] != part:
                from depthkit.io.configfile import brief

                raise UsageError(f"{where}: 'type' {kind} and '{key}' {brief(entry[key])} disagree; give one of them")
            entry[key] = part
    stage, plugin = entry.pop("stage", None), entry.pop("plugin", None)
    for key, value in (("stage", stage), ("plugin", plugin)):
        if value is not None and not isinstance(value, str):
            from depthkit.io.configfile import brief

            raise UsageError(f"{where}: '{key}' must be a name (text), got {brief(value)}")
    if not isinstance(stage, str) or not stage:
        raise UsageError(f"{where}: missing 'stage' (one of {', '.join(STAGES)})")
    try:
        registry(stage)  # unknown stage kind -> helpful UsageError
    except UsageError as err:  # the line named neither the file nor the entry
        hints = {"export": "; the results go to --out DIR (depthkit run FILE --out DIR); a pipeline file has no "
                          "export stage",
                "load": "; the input files go under 'inputs' or depthkit run's --rgb/--sparse/--intrinsics; a "
                        "pipeline file has no load stage"}
        raise UsageError(f"{where}: {err}{hints.get(stage, '')}") from None
    if not isinstance(plugin, str) or not plugin:
        raise UsageError(f"{where} ({stage}): missing 'plugin'")
    params = entry.pop("params", None)
    if params is None:
        params = {}
    if not isinstance(params, dict):
        from depthkit.io.configfile import brief

        raise UsageError(f"{where} ({stage}.{plugin}): 'params' must be a mapping of parameter names to values, got "
                         f"{brief(params)}")
    params = dict(params)
    # PDAL style: parameters may sit beside stage/plugin
    for key in list(entry):
        if key in params:
            raise UsageError(f"{where} ({stage}.{plugin}): parameter '{key}' is given twice, in 'params' and beside "
                             "it; give it once")
        params[key] = entry.pop(key)
    for key in params:
        if not isinstance(key, str):
            from depthkit.io.configfile import brief

            raise UsageError(f"{where} ({stage}.{plugin}): parameter names are text, got {brief(key)} (a number, "
                             "true/false or null as a key)")
    return StageSpec(stage=stage, plugin=plugin, params=params)


def _check_input(key: str, value: Any, source: str) -> None:
    """A pipeline's `inputs` entry: a file path (text) for a file role, a number or a name for a `*_scale`,
    [width, height] for `original_size` (a run folder's pipeline.yaml after --max-side, see `load_frame`)."""
    from depthkit.io.configfile import brief

    if key == "original_size":
        if not (isinstance(value, list) and len(value) == 2
                and all(isinstance(n, int) and not isinstance(n, bool) and 2 <= n <= 10**6 for n in value)):
            raise UsageError(f"{source}: input 'original_size' must be [width, height] in pixels (the image size "
                             f"before --max-side shrank the inputs), got {brief(value)}")
    elif key.endswith("_scale"):
        if isinstance(value, bool) or not isinstance(value, (str, int, float)):
            raise UsageError(f"{source}: input '{key}' must be a number or a scale name (nyu, mm, tum, kitti), got "
                             f"{brief(value)}")
        from depthkit.io.images import parse_scale

        parse_scale(value, option=f"{source}: input '{key}'")
    elif not isinstance(value, str) or not value.strip():
        raise UsageError(f"{source}: input '{key}' must be a file path (text), got {brief(value)}")


def _providers_of(fields: list[str]) -> str:
    from depthkit.registry import list_plugins

    names = [p.qualified_name() for p in list_plugins() if set(fields) & set(p.provides)]
    return ", ".join(names[:3])
