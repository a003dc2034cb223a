"""What a stage plugin is: a class with declared fields and typed parameters.

A plugin subclasses `Plugin`, sets `name`, `requires`, `provides` and `params`,
registers with `@register("stage")` (see `depthkit.registry`) and implements
`run(frame)`, which reads the fields it requires from the frame and writes the
fields it provides.

>>> class Twice(Plugin):
...     stage, name = "predict", "twice"
...     params = (Param("gain", float, 2.0, "multiplier"),)
>>> Twice(gain="3").params_values["gain"]
3.0
"""
from __future__ import annotations

import copy
import math
import os
import sys
from collections.abc import Iterable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from depthkit import signals
from depthkit.arrays import numpy_defaults
from depthkit.errors import DataError, DepthkitError, UsageError, cause_line
from depthkit.frame import FieldSnapshot, Frame, check_outputs

_TYPE_NAMES = {int: "int", float: "float", bool: "bool", str: "str", list: "list", dict: "dict"}


@dataclass(frozen=True)
class Param:
    """One plugin parameter: name, Python type, default, one-line doc, optional choices / bounds."""

    name: str
    type: type
    default: Any
    doc: str
    choices: Sequence[Any] | None = None
    minimum: float | None = None
    maximum: float | None = None
    optional: bool = False  # True: None is allowed (e.g. "no file given")

    @property
    def type_name(self) -> str:
        return _TYPE_NAMES.get(self.type, self.type.__name__)

    def coerce(self, value: Any, where: str) -> Any:
        """Convert `value` to this parameter's type or raise `UsageError` naming `where`."""
        if isinstance(value, (np.generic, np.ndarray)):  # np.bool_(False), a 0-d array, an array for a list: as
            value = value.tolist()  # Python values (np.False_ was "must be a bool" while np.int64 was taken)
        if value is None:
            if self.optional:
                return None
            article = "an" if self.type_name[:1] in "aeiou" else "a"  # "needs a int" read wrong
            raise UsageError(f"{where}: parameter '{self.name}' needs {article} {self.type_name}, got null")
        from depthkit.io.configfile import brief
        from depthkit.numbers import number_hint

        t = self.type
        out: Any
        try:
            if t is bool:
                # YAML's words for true and false, also as JSON text; not 1 / 0, which are numbers in every form
                if isinstance(value, str) and value.strip().lower() in ("true", "yes", "on", "false", "no", "off"):
                    out = value.strip().lower() in ("true", "yes", "on")
                elif isinstance(value, bool):
                    out = value
                else:
                    raise ValueError
            elif t is int:
                if isinstance(value, bool):
                    raise ValueError
                if isinstance(value, float):
                    if not value.is_integer():
                        raise ValueError
                    out = int(value)
                else:
                    out = _decimal(value, whole=True)
            elif t is float:
                if isinstance(value, bool):
                    raise ValueError
                out = _decimal(value, whole=False)
                if not math.isfinite(out):
                    raise UsageError(f"{where}: parameter '{self.name}' must be a finite number, got {brief(value)}")
            elif t is str:
                if not isinstance(value, (str, int, float)) or isinstance(value, bool):
                    raise ValueError
                out = str(value)
            elif t is list:
                if not isinstance(value, (list, tuple)):
                    raise ValueError
                out = list(value)
            elif t is dict:
                if not isinstance(value, dict):
                    raise ValueError
                out = dict(value)
            else:
                out = t(value)
        except (TypeError, ValueError, OverflowError):
            shown = brief(value)
            hint = number_hint(value, t is int) if t in (int, float) and isinstance(value, str) else ""
            article = "an" if self.type_name[:1] in "aeiou" else "a"
            raise UsageError(f"{where}: parameter '{self.name}' must be {article} {self.type_name}, got {shown}"
                             f"{hint}") from None
        if self.choices is not None and out not in self.choices:
            raise UsageError(f"{where}: parameter '{self.name}' must be one of {', '.join(map(str, self.choices))}; "
                             f"got {brief(out)}")
        if self.minimum is not None and out < self.minimum:
            raise UsageError(f"{where}: parameter '{self.name}' must be ≥ {self.minimum}, got {brief(out)}")
        if self.maximum is not None and out > self.maximum:
            raise UsageError(f"{where}: parameter '{self.name}' must be ≤ {self.maximum}, got {brief(out)}")
        return out


def _decimal(value: Any, whole: bool) -> Any:
    """`int(value)` / `float(value)`, a text read by `depthkit.numbers` (ASCII decimal: `int()` alone reads
    `1_000`, `５` and `٣`); ValueError otherwise."""
    if isinstance(value, str):
        from depthkit.numbers import parse_number

        number = parse_number(value, whole)
        if number is None:
            raise ValueError(value)
        return number
    return int(value) if whole else float(value)


FILE_PARAMS = frozenset({"path", "checkpoint", "model", "weights"})


def is_file_param(name: str) -> bool:
    """True for a parameter naming a file: path, checkpoint, model, weights, or *_file / *_path."""
    return name in FILE_PARAMS or name.endswith(("_file", "_path"))


class Plugin:
    """Base class of every stage plugin."""

    stage: ClassVar[str] = ""
    name: ClassVar[str] = ""
    #: Frame fields this plugin reads (must be provided by the input or an earlier stage).
    requires: ClassVar[tuple[str, ...]] = ()
    #: Frame fields this plugin writes.
    provides: ClassVar[tuple[str, ...]] = ()
    #: Frame fields this plugin reads when an earlier stage provided them, and runs without otherwise (a
    #: predictor's barriers, a segmenter's depth): `Pipeline.build` refuses a stage providing one of them placed
    #: after this one, since this one never saw it. Override `reads` where a parameter decides.
    uses: ClassVar[tuple[str, ...]] = ()
    #: Fields this plugin reads when present that a stage after it may provide as well, by design (a segmenter
    #: measures depth_pred when a predictor ran first, the samples when it runs first): the order check skips them.
    either_order: ClassVar[tuple[str, ...]] = ()
    params: ClassVar[tuple[Param, ...]] = ()
    #: Heavy modules `run` imports on first use (Open3D, torch, scikit-image, ...). `warm_up` imports
    #: them; a long-running worker calls it once at start-up, so no frame pays them.
    lazy_imports: ClassVar[tuple[str, ...]] = ()

    def __init__(self, **params: Any) -> None:
        self.params_values = self.validate_params(params)

    @classmethod
    def qualified_name(cls) -> str:
        return f"{cls.stage}.{cls.name}"

    @classmethod
    def reads(cls, params: dict[str, Any], available: frozenset[str]) -> tuple[str, ...]:
        """The frame fields this plugin reads with these resolved parameters when the inputs and earlier stages
        provide `available`: `requires`, then `uses`."""
        return tuple(dict.fromkeys(cls.requires + cls.uses))

    @classmethod
    def summary(cls) -> str:
        """First line of the class docstring."""
        doc = docstring(cls)
        return doc.splitlines()[0] if doc else ""

    @classmethod
    def validate_params(cls, params: dict[str, Any]) -> dict[str, Any]:
        """Defaults filled in, names and types checked; raises `UsageError` naming the plugin."""
        import difflib

        where = cls.qualified_name()
        known = {p.name: p for p in cls.params}
        out: dict[str, Any] = {}
        for key, value in params.items():
            if key not in known:
                close = difflib.get_close_matches(key, list(known), n=1)
                hint = f"; did you mean '{close[0]}'?" if close else ""
                accepted = ", ".join(known) or "none"
                from depthkit.io.configfile import brief

                shown = key if isinstance(key, str) and len(key) <= 60 else brief(key)
                raise UsageError(f"{where}: unknown parameter '{shown}' (accepted: {accepted}){hint}")
            out[key] = known[key].coerce(value, where)
        for p in cls.params:  # a copy: a plugin appending to its list default changed it for every later frame
            if p.name not in out:
                out[p.name] = copy.deepcopy(p.default) if isinstance(p.default, (list, dict)) else p.default
        return out

    @classmethod
    def check(cls, params: dict[str, Any], available: Iterable[str]) -> None:
        """Checks that need no data, run by `Pipeline.build` (so `depthkit validate` runs them too).

        `params` are the resolved parameter values, `available` the frame fields the
        inputs and earlier stages provide. The default refuses a file parameter
        (named `path`, `checkpoint`, `model`, `weights` or ending in `_file`/`_path`)
        whose file does not exist or is a folder, or that is empty text where "none" is null (an `optional` one);
        values holding the `{name}` template are left to `run`.
        Override (and call super) to add a plugin's own conditions; raise `UsageError`.
        """
        where = cls.qualified_name()
        optional = {p.name for p in cls.params if p.optional}
        for key, value in params.items():
            if is_file_param(key) and key in optional and isinstance(value, str) and not value.strip():
                raise UsageError(f"{where}: parameter '{key}' is empty; name a file, or leave it out (null) for none")
            if not is_file_param(key) or not isinstance(value, str) or not value or "{name}" in value:
                continue
            if not os.path.exists(value):
                hint = " (the only template in a path is {name}, the frame name)" if "{" in value else ""
                from depthkit.io.paths import tilde_note

                hint = tilde_note(value) or hint
                raise UsageError(f"{where}: parameter '{key}': file {value} not found{hint}")
            if os.path.isdir(value):
                raise UsageError(f"{where}: parameter '{key}': {value} is a folder, not a file")
        cls.check_params(params)

    @classmethod
    def check_params(cls, params: dict[str, Any]) -> None:
        """Conditions on the resolved parameters alone (no file, no frame field); raise `UsageError`.

        `check` runs it (so `depthkit validate` and every command refuse a bad value before any
        work), and so does every call of the plugin, so a plugin used on its own refuses it too.
        Override it for conditions such as "low must not exceed high"; the default accepts all.
        """

    def check_files(self) -> None:
        """Read and check the plugin's own files that no frame changes (a checkpoint, a network, a names file, a
        path without a `{name}` template). A run over a dataset calls it once before its first frame (see
        `depthkit.runner.batch.available_fields`), so a bad file is one line, not one failure per frame.
        The default checks nothing; raise `DataError` or `UsageError`.
        """

    def check_frame(self, frame: Frame) -> None:
        """Conditions on the frame's inputs and the plugin's own files (a checkpoint, a label image): `Pipeline.run`
        calls it for every stage before the first stage runs, so a bad file is refused before any work.

        Override it to read and check what `run` will read; raise `DataError` (a file's content) or `UsageError`.
        The default checks nothing.
        """

    def __getitem__(self, key: str) -> Any:
        return self.params_values[key]

    def warm_up(self) -> None:
        """Import `lazy_imports` now (results never depend on it; only where the time is spent)."""
        import importlib

        for module in self.lazy_imports:
            importlib.import_module(module)

    def run(self, frame: Frame) -> None:  # pragma: no cover - abstract
        raise NotImplementedError(f"{self.qualified_name()} does not implement run()")

    def __call__(self, frame: Frame) -> Frame:
        """`check_params`, run, check what it wrote (`depthkit.frame.check_outputs`), then record in
        `frame.aux["provenance"]` which stage (with which parameters) wrote each provided field.

        A third-party plugin must also leave the rest as it found it: a field it does not provide neither replaced
        nor changed in place (`depthkit.frame.FieldSnapshot`), the working folder unchanged; numpy's error settings
        (`np.seterr`) are restored after any plugin's run."""
        cls = type(self)
        with plugin_code(cls, "check_params"):
            cls.check_params(self.params_values)
        before = FieldSnapshot(frame, self.provides) if is_third_party(cls) else None
        kept = _bookkeeping(frame)
        folder = _cwd()
        try:
            with plugin_code(cls, "run"), numpy_defaults():  # a plugin's np.seterr is undone; a caller's not used
                self.run(frame)
        finally:
            moved = _cwd()
            if folder is not None and moved != folder:
                os.chdir(folder)
        try:
            if folder is not None and moved != folder:
                raise DataError(f"changed the working folder (to {moved}); a stage must leave it as it is (relative "
                                "paths of the later stages and frames would name other files)")
            if before is not None:
                before.check(frame)
                if any(a is not b for a, b in zip(_bookkeeping(frame), kept, strict=True)):
                    raise DataError("replaced frame.aux or frame.log, or depthkit's entries in them (pipeline, "
                                    "provenance, seconds); a stage adds keys of its own only")
            check_outputs(frame, self.provides)
        except DataError as err:
            raise DataError(f"{describe(cls)}: {err}") from None
        record = {"stage": self.stage, "plugin": self.name, "params": dict(self.params_values)}
        provenance = frame.aux.setdefault("provenance", {})
        for name in self.provides:
            provenance[name] = record
        return frame


def _bookkeeping(frame: Frame) -> tuple[Any, ...]:
    """`frame.aux`, `frame.log` and depthkit's own entries in them: a plugin that set one to None made the next
    stage's record an internal TypeError."""
    aux = frame.aux if isinstance(frame.aux, dict) else {}
    log = frame.log if isinstance(frame.log, dict) else {}
    return (frame.aux, frame.log, aux.get("pipeline", _ABSENT), aux.get("provenance", _ABSENT),
            log.get("seconds", _ABSENT))


_ABSENT = object()


def _cwd() -> str | None:
    """The current folder, or None where it is gone (deleted under the process)."""
    try:
        return os.getcwd()
    except OSError:
        return None


def docstring(cls: type[Plugin]) -> str:
    """The class docstring, stripped; '' where a plugin's `__doc__` is no text (`plugins show` crashed on 5).

    Under `python -OO` (PYTHONOPTIMIZE=2) every `__doc__` is None, and the plugin help was blank: the
    docstring is then read from the class's source file (still '' where there is none).
    """
    if isinstance(cls.__doc__, str):
        return cls.__doc__.strip()
    if cls.__doc__ is None and sys.flags.optimize >= 2:
        return _source_docstring(cls)
    return ""


def _source_docstring(cls: type) -> str:
    """The docstring of `cls` as its source file spells it ('' where the file or the class cannot be read)."""
    import ast
    import inspect

    try:
        tree = ast.parse(Path(inspect.getsourcefile(cls) or "").read_text(encoding="utf-8"))
    except (OSError, TypeError, ValueError, SyntaxError):
        return ""
    for node in ast.walk(tree):
        if isinstance(node, ast.ClassDef) and node.name == cls.__name__:
            return (ast.get_docstring(node) or "").strip()
    return ""


def is_third_party(cls: type[Plugin]) -> bool:
    """True for a plugin defined outside depthkit (an entry point of another package)."""
    return not cls.__module__.startswith("depthkit.")


def describe(cls: type[Plugin]) -> str:
    """`stage.name`, with the defining module for a third-party plugin: `predict.mine (mypkg.plugins)`."""
    return f"{cls.qualified_name()} ({cls.__module__})" if is_third_party(cls) else cls.qualified_name()



def run_check_frame(plugin: Plugin, frame: Frame) -> None:
    """`plugin.check_frame(frame)`, which must change nothing: a third-party one that changed a field (the `rgb`
    every stage reads) is one `DataError` line naming the plugin (the change went on into every stage)."""
    cls = type(plugin)
    before = FieldSnapshot(frame, ()) if is_third_party(cls) else None
    with plugin_code(cls, "check_frame"):
        plugin.check_frame(frame)
    what = before.changed(frame) if before is not None else ""
    if what:
        raise DataError(f"{describe(cls)}: check_frame {what}; check_frame reads the frame and changes nothing")

def plugin_reads(plugin: Plugin, available: frozenset[str]) -> set[str]:
    """`Plugin.reads` of `plugin` with its parameters: a third-party override that raises or gives no frame field
    names (None, a text, an unknown field) is one `DataError` line naming the plugin, not an internal error."""
    from depthkit.frame import FRAME_FIELDS

    cls = type(plugin)
    with plugin_code(cls, "reads"):
        fields = cls.reads(plugin.params_values, available)
    names = list(fields) if isinstance(fields, (tuple, list, set, frozenset)) else None
    if names is None or not all(isinstance(f, str) and f in FRAME_FIELDS for f in names):
        shown = repr(fields) if len(repr(fields)) <= 80 else repr(fields)[:79] + "…"
        raise DataError(f"{describe(cls)}: reads() returned {shown}, expected a tuple of frame field names")
    return set(names)

@contextmanager
def plugin_code(cls: type[Plugin], what: str) -> Iterator[None]:
    """Around a call into a plugin's own code (`what`: run, check_frame, ...): a third-party plugin's exception that
    is not a `DepthkitError` (a bug, `sys.exit`) becomes one `DataError` line naming the plugin and its module.

    A third-party plugin's own `DataError` / `UsageError` ("bad checkpoint") gets the plugin's name in front (it
    named no plugin). A built-in plugin's bug stays a bug (the CLI reports it as an internal error); running out of
    memory and interrupts pass unchanged. Any other `BaseException` a plugin raises (`GeneratorExit`, a class of
    its own) is its bug too.
    """
    try:
        yield
    except (DataError, UsageError) as err:  # a third-party plugin's own one-line error, named as its error
        if type(err) not in (DataError, UsageError) or not is_third_party(cls) \
                or str(err).startswith(cls.qualified_name()):
            raise
        raise type(err)(f"{describe(cls)}: {err}") from err
    except (DepthkitError, MemoryError):
        raise
    except BaseException as err:
        if not is_third_party(cls) or (isinstance(err, KeyboardInterrupt) and not signals.raised_by_code(err)):
            raise
        cause = (f"SystemExit({err.code!r})" if isinstance(err, SystemExit) else
                 "KeyboardInterrupt, though no Ctrl-C came" if isinstance(err, KeyboardInterrupt) else cause_line(err))
        raise DataError(f"{describe(cls)}: {what} failed ({cause}); the plugin is not part of depthkit: report it "
                        "to its authors") from err
