"""One registry per stage kind, filled through the `depthkit.plugins` entry-point group.

Built-in plugins and third-party ones are found the same way: a package declares
an entry point in the group `depthkit.plugins` whose value is a module that, when
imported, registers its plugin classes with `@register("<stage>")`.

>>> get("predict", "linear").qualified_name()
'predict.linear'
"""
from __future__ import annotations

import difflib
import fnmatch
import sys
from collections.abc import Callable
from importlib import metadata
from typing import TypeVar

from depthkit.errors import UsageError
from depthkit.plugin import Plugin

#: The stage kinds, in pipeline order.
STAGES: tuple[str, ...] = ("segment", "edge", "predict", "project", "triangulate", "deform", "rasterize")
ENTRY_POINT_GROUP = "depthkit.plugins"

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
        from depthkit.frame import FRAME_FIELDS

        bad = [f for f in (*cls.requires, *cls.provides) if f not in FRAME_FIELDS]
        if bad:  # a typo here would otherwise surface as "requires X, which nothing provides"
            raise TypeError(f"{cls.__name__}: unknown frame field(s) {', '.join(bad)} in requires/provides")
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
        try:
            return self._plugins[name]
        except KeyError:
            installed = sorted(self._plugins)
            close = difflib.get_close_matches(name, installed, n=1, cutoff=0.5)
            hint = f"; did you mean '{close[0]}'?" if close else ""
            extra = f" ({len(FAILED)} plugin module(s) failed to import: {', '.join(sorted(FAILED))})" if FAILED else ""
            shown = name if len(name) <= 60 else name[:59] + "…"
            raise UsageError(
                f"unknown {self.stage} plugin '{shown}'; installed: {', '.join(installed) or 'none'}{hint}{extra}"
            ) from None

    def names(self, pattern: str | None = None) -> list[str]:
        load_plugins()
        names = sorted(self._plugins)
        return [n for n in names if pattern is None or fnmatch.fnmatch(n, pattern)
                or fnmatch.fnmatch(f"{self.stage}.{n}", pattern)]

    def __contains__(self, name: str) -> bool:
        load_plugins()
        return name in self._plugins


REGISTRIES: dict[str, Registry] = {stage: Registry(stage) for stage in STAGES}
#: Entry points that failed to import: "name (module)" -> one-line reason.
FAILED: dict[str, str] = {}
_loaded = False


def register(stage: str) -> Callable[[P], P]:
    """Class decorator: `@register("deform")` adds the plugin to that stage's registry."""
    if stage not in REGISTRIES:
        raise ValueError(f"unknown stage kind '{stage}'; stages: {', '.join(STAGES)}")
    return REGISTRIES[stage].register


def registry(stage: str) -> Registry:
    """The registry of one stage kind, with a helpful error for a wrong kind."""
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


def load_plugins(force: bool = False) -> dict[str, str]:
    """Import every module of the entry-point group once; returns the failures (name -> reason).

    A module that fails to import is recorded in `FAILED`, reported once on stderr
    and skipped; every other plugin keeps working.
    """
    global _loaded
    if _loaded and not force:
        return FAILED
    _loaded = True
    for ep in metadata.entry_points(group=ENTRY_POINT_GROUP):
        key = f"{ep.name} ({ep.value})"
        try:
            ep.load()
        except Exception as err:  # a broken third-party plugin must not break the others
            reason = f"{err.__class__.__name__}: {err}".splitlines()[0]
            if key not in FAILED:
                print(f"depthkit: warning: plugin module {key} failed to import: {reason}", file=sys.stderr)
            FAILED[key] = reason
    return FAILED


def list_plugins(pattern: str | None = None) -> list[type[Plugin]]:
    """All installed plugin classes, stage order then name; `pattern` is a shell wildcard
    matched against `name` and `stage.name` (e.g. `"deform.*"`, `"*linear*"`)."""
    load_plugins()
    out: list[type[Plugin]] = []
    for stage in STAGES:
        reg = REGISTRIES[stage]
        out.extend(reg._plugins[n] for n in reg.names(pattern))
    return out
