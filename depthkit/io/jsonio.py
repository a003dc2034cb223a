"""The one JSON writer of depthkit: strict JSON (RFC 8259) whatever the data holds.

Every JSON file depthkit writes (manifests, summaries, metrics, timings, records, labels,
intrinsics, trajectories) goes through `dumps`, which calls `json.dumps(..., allow_nan=False)`
after two documented, reversible rewrites:

- **A number that is not finite** (NaN, +inf, -inf; Python's `json` would write the bare
  `NaN` / `Infinity` that strict readers reject) becomes `null`, and the file's top-level
  object gets a key `"not_finite"`: `{JSON pointer of the value (RFC 6901): "NaN" | "Infinity" |
  "-Infinity"}`, naming each such null and what it was. The key is present only when there was
  such a value (a top-level list has nowhere to say it: there the null alone remains).
- **A string that is not valid Unicode text** (a path holding bytes that are not UTF-8, legal on
  Linux; Python reads those bytes as lone surrogates, which strict readers reject) is written
  as `"path_bytes_b64:"` + the standard base64 of its bytes (`os.fsencode`). A valid string that
  happens to start with that prefix is encoded the same way, so the rule is unambiguous;
  keys are encoded like values.

`depthkit.io.atomic.write_json` writes a file with it; `loads` reverses both rewrites
(`depthkit.io.text.read_json` and `depthkit.io.manifest.read_manifest` read depthkit's own files with
it), so a round trip gives the original data back:

>>> import math, os
>>> data = {"path": os.fsdecode(b"caf\\xe9"), "rmse": float("nan"), "ok": [1.0, float("inf")]}
>>> text = dumps(data, indent=None)
>>> print(text.replace(', "not', ',\\n "not'))
{"path": "path_bytes_b64:Y2Fm6Q==", "rmse": null, "ok": [1.0, null],
 "not_finite": {"/rmse": "NaN", "/ok/1": "Infinity"}}
>>> back = loads(text)
>>> back["path"] == data["path"], math.isnan(back["rmse"]), back["ok"][1], "not_finite" in back
(True, True, inf, False)
"""
from __future__ import annotations

import base64
import json
import math
import os
from collections.abc import Callable, Mapping
from pathlib import PurePath
from typing import Any

#: Prefix of a string written as the base64 of its bytes (see the module docstring).
BYTES_PREFIX = "path_bytes_b64:"
#: Top-level key listing the values written as null because they were not finite.
NOT_FINITE_KEY = "not_finite"
_SPELLING = {"NaN": math.nan, "Infinity": math.inf, "-Infinity": -math.inf}


def encode_string(text: str) -> str:
    """`text` itself, or `BYTES_PREFIX` + base64 of its bytes when it is not valid Unicode (or holds the prefix)."""
    try:
        text.encode("utf-8")
    except UnicodeEncodeError:
        pass
    else:
        if not text.startswith(BYTES_PREFIX):
            return text
    try:
        raw = text.encode("utf-8", "surrogateescape")  # os.fsencode on Linux
    except UnicodeEncodeError:  # a lone surrogate that no undecodable byte gives: keep its code units
        raw = text.encode("utf-8", "surrogatepass")
    return BYTES_PREFIX + base64.b64encode(raw).decode("ascii")


def decode_string(text: str) -> str:
    """The inverse of `encode_string` (a string without the prefix is returned as it is)."""
    if not text.startswith(BYTES_PREFIX):
        return text
    try:
        raw = base64.b64decode(text[len(BYTES_PREFIX):], validate=True)
    except ValueError:
        return text
    return raw.decode("utf-8", "surrogateescape")  # os.fsdecode on Linux


def _spell(value: float) -> str:
    return "NaN" if math.isnan(value) else ("Infinity" if value > 0 else "-Infinity")


def _pointer_part(key: str) -> str:
    return key.replace("~", "~0").replace("/", "~1")


def strict(value: Any, default: Callable[[Any], Any] | None = None, _where: str = "",
           _found: dict[str, str] | None = None) -> Any:
    """A copy of `value` that `json.dumps(..., allow_nan=False)` accepts (see the module docstring).

    Mappings become objects (keys as strings), tuples and lists arrays, numpy scalars and 0-d
    arrays numbers, paths strings; anything else goes to `default` (TypeError without one).
    `_found` collects {JSON pointer: spelling} of the non-finite numbers written as null.
    """
    if isinstance(value, bool) or value is None:
        return value
    if isinstance(value, str):
        return encode_string(value)
    if isinstance(value, int):
        return int(value)
    if isinstance(value, float):
        if math.isfinite(value):
            return float(value)
        if _found is not None:
            _found[_where] = _spell(value)
        return None
    if isinstance(value, Mapping):
        out = {}
        for k, v in value.items():
            text = k if isinstance(k, str) else json.dumps(k) if isinstance(k, bool) or k is None else str(k)
            key = encode_string(text)
            out[key] = strict(v, default, f"{_where}/{_pointer_part(key)}", _found)
        return out
    if isinstance(value, (list, tuple)):
        return [strict(v, default, f"{_where}/{i}", _found) for i, v in enumerate(value)]
    if isinstance(value, PurePath):
        return encode_string(os.fspath(value))
    item = getattr(value, "item", None)
    if callable(item) and getattr(value, "shape", None) == ():  # numpy scalar or 0-d array
        return strict(item(), default, _where, _found)
    if default is not None:
        return strict(default(value), None, _where, _found)
    raise TypeError(f"JSON: cannot write a {type(value).__name__} at {_where or '/'}")


def dumps(data: Any, indent: int | None = 2, sort_keys: bool = False,
          default: Callable[[Any], Any] | None = None) -> str:
    """Strict JSON text of `data` (no trailing newline); ASCII only, NaN/inf as null + `not_finite`."""
    found: dict[str, str] = {}
    plain = strict(data, default, "", found)
    if found and isinstance(plain, dict):
        plain[NOT_FINITE_KEY] = found
    return json.dumps(plain, indent=indent, sort_keys=sort_keys, allow_nan=False, ensure_ascii=True)


def _restore(value: Any) -> Any:
    if isinstance(value, str):
        return decode_string(value)
    if isinstance(value, list):
        return [_restore(v) for v in value]
    if isinstance(value, dict):
        return {decode_string(k): _restore(v) for k, v in value.items()}
    return value


def _put(data: Any, pointer: str, spelling: str) -> None:
    parts = [p.replace("~1", "/").replace("~0", "~") for p in pointer.split("/")[1:]]
    if not parts or spelling not in _SPELLING:
        return
    node = data
    try:
        for part in parts[:-1]:
            node = node[int(part)] if isinstance(node, list) else node[decode_string(part)]
        last = parts[-1]
        if isinstance(node, list):
            if node[int(last)] is None:
                node[int(last)] = _SPELLING[spelling]
        elif node.get(decode_string(last), 0) is None:
            node[decode_string(last)] = _SPELLING[spelling]
    except (KeyError, IndexError, ValueError, TypeError, AttributeError):
        return


def loads(text: str | bytes) -> Any:
    """Parse JSON that `dumps` wrote and undo its rewrites (strings decoded, `not_finite` nulls restored)."""
    data = _restore(json.loads(text))
    if isinstance(data, dict) and isinstance(data.get(NOT_FINITE_KEY), dict):
        for pointer, spelling in data.pop(NOT_FINITE_KEY).items():
            _put(data, pointer, spelling)
    return data
