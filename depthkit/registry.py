"""One registry per stage kind, filled through the `depthkit.plugins` entry-point group.

Built-in plugins and third-party ones are found the same way: a package declares
an entry point in the group `depthkit.plugins` whose value is a module that, when
imported, registers its plugin classes with `@register("<stage>")`.

>>> get("predict", "linear").qualified_name()
'predict.linear'
"""
from __future__ import annotations

import contextlib
import difflib
import fnmatch
import math
import re
import sys
import threading
from collections.abc import Callable
from importlib import metadata
from typing import TypeVar

from depthkit import signals
from depthkit.errors import UsageError
from depthkit.plugin import Plugin
from depthkit.progress import eprint

#: The stage kinds, in pipeline order.
STAGES: tuple[str, ...] = ("segment", "edge", "predict", "project", "triangulate", "deform", "rasterize")
ENTRY_POINT_GROUP = "depthkit.plugins"
#: What a plugin's `name` may hold.
PLUGIN_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9_-]*")

P = TypeVar("P", bound=type[Plugin])


class Registry:
    """Plugins of one stage kind, by name."""

    def __init__(self, stage: str) -> None:
        self.stage = stage
        self._plugins: dict[str, type[Plugin]] = {}

    def register(self, cls: P) -> P:
        if not (isinstance(cls, type) and issubclass(cls, Plugin)):
            raise TypeError(f"{cls!r} is not a depthkit Plugin subclass")
        if not cls.name:
            raise TypeError(f"{cls.__name__}: a plugin needs a non-empty `name`")
        if not isinstance(cls.name, str) or not PLUGIN_NAME.fullmatch(cls.name):
            raise TypeError(f"{cls.__name__}: plugin name {cls.name!r} must be letters, digits, '-' and '_' (it is "
                            "typed as --plugin NAME and as stage.name)")
        from depthkit.frame import FRAME_FIELDS

        for attr in ("requires", "provides", "uses", "either_order"):
            value = getattr(cls, attr)
            if not isinstance(value, (tuple, list)) or not all(isinstance(f, str) for f in value):
                raise TypeError(f"{cls.__name__}: `{attr}` must be a tuple of frame field names, got {value!r}")
        bad = [f for f in (*cls.requires, *cls.provides, *cls.uses, *cls.either_order) if f not in FRAME_FIELDS]
        if bad:  # a typo here would otherwise surface as "requires X, which nothing provides" (in `uses`: never read)
            raise TypeError(f"{cls.__name__}: unknown frame field(s) {', '.join(bad)} in "
                            "requires/provides/uses/either_order")
        _check_declared_params(cls, f"{self.stage}.{cls.name}")
        other = next((s for s, reg in REGISTRIES.items()
                      if s != self.stage and reg._plugins.get(cls.name) is cls), None)
        if other is not None:  # its `stage` would say the last one: qualified_name and records named the wrong stage
            raise ValueError(f"{cls.__name__} is registered as a {other} plugin already; one class is one stage's "
                             f"plugin (subclass it to register it for {self.stage})")
        cls.stage = self.stage
        existing = self._plugins.get(cls.name)
        if (existing is not None and existing is not cls
                and (existing.__module__, existing.__qualname__) != (cls.__module__, cls.__qualname__)):
            raise ValueError(f"{self.stage} plugin '{cls.name}' is registered twice ({existing.__module__} and "
                             f"{cls.__module__})")
        self._plugins[cls.name] = cls
        return cls

    def get(self, name: str) -> type[Plugin]:
        load_plugins()
        if not isinstance(name, str):
            raise UsageError(f"plugin name: expected the name of a {self.stage} plugin (text), got {name!r}; "
                             f"installed: {', '.join(sorted(self._plugins)) or 'none'}")
        try:
            return self._plugins[name]
        except KeyError:
            installed = sorted(self._plugins)
            extra = failed_note()
            shown = name if len(name) <= 60 else name[:59] + "…"
            raise UsageError(f"unknown {self.stage} plugin '{shown}'; installed: {', '.join(installed) or 'none'}"
                             f"{self._hint(name)}{extra}") from None

    def _hint(self, name: str) -> str:
        """"; did you mean 'linear'?" for a misspelt, differently cased or stage-qualified name (`linaer`, `LINEAR`,
        `predict.linear`), "; 'x' is a segment plugin (segment.x)" for another stage's (`x`, `segment.x`), else ""
        (`LINEAR` and `segment.felzenszwalb` given as a predict plugin had no hint)."""
        stage, dot, rest = name.strip().partition(".")
        bare = rest if dot and stage in REGISTRIES else name.strip()
        owners = [s for s in STAGES if s != self.stage and bare in REGISTRIES[s]._plugins]
        if owners and stage != self.stage:
            return f"; '{name}' is a {' and '.join(owners)} plugin ({owners[0]}.{bare})"
        lower = {n.lower(): n for n in self._plugins}
        close = difflib.get_close_matches(bare.lower(), list(lower), n=1, cutoff=0.5)
        return f"; did you mean '{lower[close[0]]}'?" if close else ""

    def names(self, pattern: str | None = None) -> list[str]:
        _check_pattern(pattern)
        load_plugins()
        names = sorted(self._plugins)
        return [n for n in names if pattern is None or fnmatch.fnmatch(n, pattern)
                or fnmatch.fnmatch(f"{self.stage}.{n}", pattern)]

    def __contains__(self, name: str) -> bool:
        load_plugins()
        return isinstance(name, str) and name in self._plugins


def _check_pattern(pattern: str | None) -> None:
    if pattern is not None and not isinstance(pattern, str):
        raise UsageError(f"pattern: expected a shell wildcard such as 'deform.*' (text) or None, got {pattern!r}")


def _check_declared_params(cls: type[Plugin], where: str) -> None:
    """A plugin's `params`: `Param`s with distinct identifier names, a type, and a default of that type."""
    from depthkit.plugin import Param

    if not isinstance(cls.params, (tuple, list)):
        raise TypeError(f"{cls.__name__} ({where}): `params` must be a tuple of Param, got {cls.params!r}")
    seen: set[str] = set()
    for p in cls.params:
        if not isinstance(p, Param):
            raise TypeError(f"{cls.__name__} ({where}): `params` must hold depthkit.plugin.Param entries, got {p!r}")
        if not isinstance(p.name, str) or not p.name.isidentifier() or p.name in seen:
            raise TypeError(f"{cls.__name__} ({where}): parameter name {p.name!r} is not a distinct identifier")
        seen.add(p.name)
        if not isinstance(p.type, type):
            raise TypeError(f"{cls.__name__} ({where}): parameter '{p.name}': type must be a Python type such as "
                            f"float, got {p.type!r}")
        bounds = [b for b in (p.minimum, p.maximum) if b is not None]
        if not all(isinstance(b, (int, float)) and not isinstance(b, bool) and math.isfinite(b) for b in bounds) \
                or (len(bounds) == 2 and bounds[0] > bounds[1]):  # a NaN bound refused nothing, without a word
            raise TypeError(f"{cls.__name__} ({where}): parameter '{p.name}': minimum {p.minimum!r} and maximum "
                            f"{p.maximum!r} must be finite numbers (or None), minimum ≤ maximum")
        if p.default is not None:
            try:
                p.coerce(p.default, where)
            except UsageError as err:
                why = str(err).removeprefix(f"{where}: parameter '{p.name}' ")
                raise TypeError(f"{cls.__name__} ({where}): the default of parameter '{p.name}' is refused: "
                                f"{why}") from None


REGISTRIES: dict[str, Registry] = {stage: Registry(stage) for stage in STAGES}
#: Entry points that failed to import: "name (module)" -> one-line reason.
FAILED: dict[str, str] = {}
_loaded = False  # set when loading starts (a plugin module that asks again, while imported, gets no second load)
_finished = False  # set when it ends: until then another thread waits on the lock
#: Held while the entry points load: a second thread waits for them (it saw no plugin: "installed: none").
#: Reentrant: a plugin module that looks a plugin up while it is imported gets the ones loaded so far.
_LOADING = threading.RLock()


def register(stage: str) -> Callable[[P], P]:
    """Class decorator: `@register("deform")` adds the plugin to that stage's registry."""
    if not isinstance(stage, str) or stage not in REGISTRIES:
        raise ValueError(f"unknown stage kind {stage!r}; stages: {', '.join(STAGES)}")
    return REGISTRIES[stage].register


def registry(stage: str) -> Registry:
    """The registry of one stage kind, with a helpful error for a wrong kind."""
    if not isinstance(stage, str):
        raise UsageError(f"stage: expected a stage name (text), got {stage!r}; stages: {', '.join(STAGES)}")
    try:
        return REGISTRIES[stage]
    except KeyError:
        close = difflib.get_close_matches(stage, STAGES, n=1)
        hint = f"; did you mean '{close[0]}'?" if close else ""
        shown = stage if len(stage) <= 60 else stage[:59] + "…"
        raise UsageError(f"unknown stage '{shown}'; stages: {', '.join(STAGES)}{hint}") from None


def get(stage: str, name: str) -> type[Plugin]:
    """The plugin class `name` of stage kind `stage`."""
    return registry(stage).get(name)


def load_plugins(force: bool = False, warn: bool = True) -> dict[str, str]:
    """Import every module of the entry-point group once; returns the failures (name -> reason).

    depthkit's own modules come first, so a third-party plugin that reuses a built-in name is the one refused
    (it never shadows the built-in). A module that fails to import (any exception, or `sys.exit`) is recorded in
    `FAILED`, reported on one stderr warning line for all of them, and skipped; every other plugin keeps working.
    What a module prints while it is imported goes to stderr: stdout carries only a command's results.
    `warn=False` (a pool's worker process, whose driver has warned already) records the failures silently.
    """
    if _finished and not force:
        return FAILED
    with _LOADING:
        return _load_entry_points(force, warn)


def _load_entry_points(force: bool, warn: bool) -> dict[str, str]:
    """`load_plugins`' work, under its lock."""
    global _loaded, _finished
    if _loaded and not force:
        return FAILED  # another thread loaded them while this one waited (or a plugin module asked again)
    _loaded = True
    try:
        return _import_entry_points(warn)
    finally:
        _finished = True


def _import_entry_points(warn: bool) -> dict[str, str]:
    """Import each module of the entry-point group, recording the failures."""
    points = sorted(metadata.entry_points(group=ENTRY_POINT_GROUP), key=lambda ep: not ep.value.startswith("depthkit."))
    new: list[tuple[str, str]] = []
    for ep in points:
        key = f"{ep.name} ({ep.value})"
        try:
            with contextlib.redirect_stdout(sys.stderr):
                reason = _unregistered(ep.load())
        except (Exception, SystemExit, KeyboardInterrupt) as err:  # a broken third-party plugin breaks no other
            if isinstance(err, KeyboardInterrupt) and not signals.raised_by_code(err):
                raise  # a Ctrl-C (or, outside the CLI, one nobody can tell from it)
            reason = import_failure(err)
        if reason:
            if key not in FAILED:
                new.append((key, reason))
            FAILED[key] = reason
    if warn:
        warn_failed(new)
    return FAILED


def _unregistered(loaded: object) -> str:
    """Why an entry point `module:Class` naming a plugin class that no `@register` registered gives no plugin
    ('' for a module, or a registered class): it was missing from every list without a word."""
    if not (isinstance(loaded, type) and issubclass(loaded, Plugin)):
        return ""
    if any(reg._plugins.get(loaded.name) is loaded for reg in REGISTRIES.values()):
        return ""
    return (f"it names the class {loaded.__name__}, which is not registered: decorate it with "
            "@register(\"<stage>\") (depthkit.registry)")


def failed_note() -> str:
    """' (plugin module X failed to import: why)' for an unknown-plugin message, or '' when every module loaded."""
    if len(FAILED) == 1:
        key, reason = next(iter(FAILED.items()))
        return f" (plugin module {key} failed to import: {reason})"
    return f" ({len(FAILED)} plugin modules failed to import: {', '.join(sorted(FAILED))})" if FAILED else ""


def import_failure(err: BaseException) -> str:
    """One line for why a plugin module failed to import."""
    if isinstance(err, SystemExit):
        return f"it called sys.exit({err.code!r})"
    if isinstance(err, KeyboardInterrupt):
        return "it raised KeyboardInterrupt, though no Ctrl-C came"
    from depthkit.errors import cause_line

    return cause_line(err)


def warn_failed(reports: list[tuple[str, str]]) -> None:
    """One stderr warning line for the plugin modules that failed to import (`reports`: (module, reason) pairs)."""
    if len(reports) == 1:
        eprint(f"depthkit: warning: plugin module {reports[0][0]} failed to import: {reports[0][1]}")
    elif reports:
        shown = "; ".join(f"{key}: {reason if len(reason) <= 120 else reason[:119] + '…'}" for key, reason in reports)
        eprint(f"depthkit: warning: {len(reports)} plugin modules failed to import: {shown}")


def list_plugins(pattern: str | None = None) -> list[type[Plugin]]:
    """All installed plugin classes, stage order then name; `pattern` is a shell wildcard
    matched against `name` and `stage.name` (e.g. `"deform.*"`, `"*linear*"`)."""
    _check_pattern(pattern)
    load_plugins()
    out: list[type[Plugin]] = []
    for stage in STAGES:
        reg = REGISTRIES[stage]
        out.extend(reg._plugins[n] for n in reg.names(pattern))
    return out
