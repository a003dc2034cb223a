"""Reading a pipeline or training config (YAML/JSON): bounded, and refusing what only a hostile file holds.

`read_config_text` reads at most `MAX_BYTES` (a named pipe with nothing writing to it is refused,
not waited on; a UTF-8 byte-order mark is dropped). `load_yaml` / `load_json` parse with one-line
`UsageError`s for a duplicate key (YAML and JSON would silently keep the last), aliases that expand
to more than `MAX_VALUES` values in all (a "billion laughs" file parses in microseconds and then takes
minutes and gigabytes to walk or print), a structure that contains itself, nesting deeper than
Python's recursion limit, and an integer of more digits than Python converts.

>>> load_yaml("a: 1\\nb: [x, y]\\n", "p.yaml")
{'a': 1, 'b': ['x', 'y']}
>>> load_yaml("a: 1\\na: 2\\n", "p.yaml")
Traceback (most recent call last):
...
depthkit.errors.UsageError: p.yaml: duplicate key 'a' at line 2 (each key may appear once)
"""
from __future__ import annotations

import re
from collections.abc import Callable
from pathlib import Path
from typing import Any

from depthkit.errors import UsageError
from depthkit.numbers import number_hint  # noqa: F401 - its old home (imported from here before)

#: Largest config file read (bytes): a pipeline or training config is a few kB.
MAX_BYTES = 4 * 1024 * 1024
#: Most values (scalars and containers, aliases counted as often as they are used) a config may expand to.
MAX_VALUES = 1_000_000
#: The deepest flow nesting ([ ] / { }) a config may have; PyYAML would recurse into the interpreter's limit
#: (seconds of pure-Python work) before saying so. A pipeline or training config nests a few levels.
MAX_FLOW_DEPTH = 100


def read_config_text(path: str | Path, what: str) -> str:
    """The text of the config file `path` (UTF-8, BOM dropped, at most `MAX_BYTES`); a one-line `UsageError`
    naming `what` otherwise."""
    from depthkit.io.text import read_text

    return read_text(path, what, UsageError, max_bytes=MAX_BYTES)


def safe_loader(where: str):
    import yaml

    class Loader(yaml.SafeLoader):
        """SafeLoader that refuses a duplicate key (PyYAML keeps the last one silently)."""

        def construct_mapping(self, node: Any, deep: bool = False) -> Any:
            if isinstance(node, yaml.MappingNode):
                seen: set[Any] = set()
                # the mapping's own keys: a merged one (`<<: *base`) that a key written here overrides is YAML's
                # override, no duplicate (flatten_mapping puts the merged keys first, so the written one wins)
                for key_node, _ in [(k, v) for k, v in node.value if k.tag != "tag:yaml.org,2002:merge"]:
                    key = self.construct_object(key_node, deep=True)
                    try:
                        duplicate = key in seen
                        seen.add(key)
                    except TypeError:  # an unhashable key: the base constructor says so
                        continue
                    if duplicate:
                        raise UsageError(f"{where}: duplicate key {brief(key)} at line "
                                         f"{key_node.start_mark.line + 1} (each key may appear once)")
                self.flatten_mapping(node)
            return super().construct_mapping(node, deep)

        def construct_yaml_int(self, node: Any) -> Any:
            """A whole number only in decimal digits (`depthkit.numbers`), as JSON and the command line read it:
            YAML 1.1's `010` is ten (1.1: octal eight); `0x10`, `0b11`, `1_000` and `1:30` (1.1: base 60) stay
            the text they are, which a number parameter refuses with advice and a text parameter keeps."""
            from depthkit.numbers import WHOLE

            text = str(self.construct_scalar(node))
            return int(text, 10) if WHOLE.fullmatch(text) else text

        def construct_yaml_float(self, node: Any) -> Any:
            """`1.5`, `1.0e+3`, `.inf`, `.nan` as YAML reads them; `1_000.5` and `1:30.5` (1.1: base 60) as text."""
            value = self.construct_scalar(node)
            return value if ":" in str(value) or "_" in str(value) else super().construct_yaml_float(node)

    Loader.add_constructor("tag:yaml.org,2002:int", Loader.construct_yaml_int)
    Loader.add_constructor("tag:yaml.org,2002:float", Loader.construct_yaml_float)
    # YAML 1.1 reads `010` as an octal int but `08`/`09` as text: a leading-zero decimal is an int either way
    Loader.add_implicit_resolver("tag:yaml.org,2002:int", re.compile(r"^[-+]?0[0-9_]+$"), list("-+0"))
    return Loader


def load_yaml(text: str, where: str) -> Any:
    """`text` parsed as one YAML document with the checks of this module; `where` names it in errors."""
    import yaml

    if text.count("[") + text.count("{") > MAX_FLOW_DEPTH and flow_depth(text) > MAX_FLOW_DEPTH:
        raise UsageError(f"{where}: nested too deeply (more than {MAX_FLOW_DEPTH} levels of [ ] or {{ }})")
    try:
        data = yaml.load(text, Loader=safe_loader(where))  # noqa: S506 - a SafeLoader subclass
    except yaml.YAMLError as err:
        mark = getattr(err, "problem_mark", None)
        at = f" at line {mark.line + 1}" if mark is not None else ""
        raise UsageError(f"{where}: not valid YAML{at}{_yaml_hint(err)}") from None
    except RecursionError:
        raise UsageError(f"{where}: nested too deeply") from None
    except ValueError as err:  # int() of thousands of digits
        raise UsageError(_value_error(err, where)) from None
    check_expansion(data, where)
    return data


def _yaml_hint(err: Exception) -> str:
    """Why PyYAML refused a file, for the two mistakes its words do not make plain: a tab where YAML wants spaces (was
    only "not valid YAML at line 2") and a second document after `---`.

    >>> import yaml
    >>> try:
    ...     yaml.safe_load("stages:\\n\\t- {stage: predict}\\n")
    ... except yaml.YAMLError as err:
    ...     _yaml_hint(err)
    ', column 1: a tab character where YAML takes only spaces'
    """
    problem, mark = str(getattr(err, "problem", "") or ""), getattr(err, "problem_mark", None)
    column = f", column {mark.column + 1}" if mark is not None else ""
    if "'\\t'" in problem:
        return f"{column}: a tab character where YAML takes only spaces"
    if "another document" in problem:
        return ": a second document after '---' (a config file is one document)"
    return ""


def flow_depth(text: str) -> int:
    """The deepest nesting of `[`/`{` in `text`, quoted strings and comments skipped (for the limit check).

    >>> flow_depth("a: [1, {b: [2]}]  # [[[")
    3
    """
    import re

    depth = deepest = 0
    for token in re.finditer(r"\"(?:[^\"\\\n]|\\.)*\"|'[^'\n]*'|#[^\n]*|[\[\]{}]", text):
        char = token.group()
        if char in "[{":
            depth += 1
            deepest = max(deepest, depth)
        elif char in "]}":
            depth = max(depth - 1, 0)
    return deepest


def _value_error(err: ValueError, where: str) -> str:
    import sys

    if "digits" in str(err):
        return f"{where}: holds an integer too long to read (more than {sys.get_int_max_str_digits()} digits)"
    return f"{where}: {str(err).splitlines()[0][:120]}"


def unique_keys(where: str, error: type[Exception] = UsageError) -> Callable[[list], dict]:
    """A `json.loads` `object_pairs_hook` that raises `error` naming `where` for a key given twice (json keeps the
    last one silently: `{"fx": 40, "fx": 400}` was read as 400)."""
    def pairs(items: list) -> dict:
        out: dict = {}
        for key, value in items:
            if key in out:
                raise error(f"{where}: duplicate key {brief(key)} (each key may appear once)")
            out[key] = value
        return out
    return pairs


def load_json(text: str, where: str) -> Any:
    """`text` parsed as JSON, refusing duplicate keys and too-deep nesting in one line."""
    import json

    try:
        data = json.loads(text, object_pairs_hook=unique_keys(where))
    except json.JSONDecodeError as err:
        raise UsageError(f"{where}: not valid JSON ({err.msg} at line {err.lineno})") from None
    except RecursionError:
        raise UsageError(f"{where}: nested too deeply") from None
    except ValueError as err:
        raise UsageError(_value_error(err, where)) from None
    check_expansion(data, where)
    return data


def check_expansion(data: Any, where: str, limit: int = MAX_VALUES) -> None:
    """`UsageError` when `data` (lists and dicts, shared by YAML aliases) expands to more than `limit` values, or
    contains itself. Counts each shared container once per use without walking it again (linear in the file)."""
    sizes: dict[int, int] = {}
    active: set[int] = set()

    def size(value: Any) -> int:
        if not isinstance(value, (list, dict)):
            return 1
        key = id(value)
        if key in sizes:
            return sizes[key]
        if key in active:
            raise UsageError(f"{where}: a value contains itself (a YAML alias to an enclosing anchor)")
        active.add(key)
        items = [*value.keys(), *value.values()] if isinstance(value, dict) else value
        total = 1
        for item in items:
            total += size(item)
            if total > limit:
                break
        active.discard(key)
        sizes[key] = total
        return total

    try:
        total = size(data)
    except RecursionError:
        raise UsageError(f"{where}: nested too deeply") from None
    if total > limit:
        raise UsageError(f"{where}: holds more than {limit} values (each use of a YAML alias counted: an alias bomb "
                         "expands so); a config is a few hundred values")


def brief(value: Any, limit: int = 60) -> str:
    """`repr(value)` cut to about `limit` characters (for error messages about values of any size).

    >>> brief(list(range(1000)))
    '[0, 1, 2, 3, ...]'
    """
    import reprlib

    r = reprlib.Repr()
    r.maxlist = r.maxdict = r.maxtuple = r.maxset = 4
    r.maxstring = r.maxother = limit
    r.maxlevel = 2
    text = r.repr(value)
    return text if len(text) <= limit else text[:limit - 1] + "…"
