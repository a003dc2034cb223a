"""depthkit's one JSON writer (depthkit.io.jsonio): strict JSON, reversible rewrites, used everywhere."""
from __future__ import annotations

import ast
import json
import math
import os
from pathlib import Path

import numpy as np
import pytest

from depthkit.io.jsonio import BYTES_PREFIX, NOT_FINITE_KEY, decode_string, dumps, encode_string, loads

REPO = Path(__file__).resolve().parents[2]
NONUTF8 = os.fsdecode(b"/data/caf\xe9-\xff/0001.png")


def strict_loads(text: str):
    """What a strict reader does: no NaN/Infinity, no lone surrogate in a string."""
    def refuse(name):
        raise ValueError(name)

    data = json.loads(text, parse_constant=refuse)
    json.dumps(data, ensure_ascii=False).encode("utf-8")  # a lone surrogate raises here
    return data


def test_non_finite_numbers_become_null_and_are_named():
    data = {"metrics": {"rmse": float("nan"), "ok": 1.5}, "list": [float("inf"), -math.inf, np.float32("nan")],
            "a/b": float("nan")}
    text = dumps(data)
    plain = strict_loads(text)
    assert plain["metrics"] == {"rmse": None, "ok": 1.5} and plain["list"] == [None, None, None]
    assert plain[NOT_FINITE_KEY] == {"/metrics/rmse": "NaN", "/list/0": "Infinity", "/list/1": "-Infinity",
                                     "/list/2": "NaN", "/a~1b": "NaN"}
    back = loads(text)
    assert NOT_FINITE_KEY not in back and math.isnan(back["metrics"]["rmse"]) and math.isnan(back["a/b"])
    assert back["list"][:2] == [math.inf, -math.inf]
    assert dumps({"x": 1.0}) == json.dumps({"x": 1.0}, indent=2)  # finite data: the same text as before


def test_non_utf8_strings_round_trip_as_keys_and_values():
    data = {"inputs": {NONUTF8: {"bytes": 3}}, "path": NONUTF8, "plain": "café", "tricky": BYTES_PREFIX + "x"}
    text = dumps(data, sort_keys=True)
    assert text.isascii()
    plain = strict_loads(text)
    (key,) = plain["inputs"]
    assert key.startswith(BYTES_PREFIX) and plain["path"] == key and plain["plain"] == "café"
    assert plain["tricky"].startswith(BYTES_PREFIX) and plain["tricky"] != BYTES_PREFIX + "x"  # escaped too
    back = loads(text)
    assert back == data and os.fsencode(back["path"]) == b"/data/caf\xe9-\xff/0001.png"
    assert decode_string(encode_string(NONUTF8)) == NONUTF8 and encode_string("plain") == "plain"


def test_numpy_paths_tuples_and_keys():
    text = dumps({"n": np.int64(3), "f": np.float64(0.5), "b": np.bool_(True), "p": Path("/x/y"), "t": (1, 2),
                  1: "one", None: "none", False: "no"}, indent=None)
    assert json.loads(text) == {"n": 3, "f": 0.5, "b": True, "p": "/x/y", "t": [1, 2], "1": "one", "null": "none",
                                "false": "no"}
    with pytest.raises(TypeError, match="at /x"):
        dumps({"x": object()})
    assert json.loads(dumps({"x": object()}, default=lambda o: "obj")) == {"x": "obj"}


def test_write_and_read_back_a_manifest_with_a_non_utf8_input(tmp_path):
    from depthkit.io.atomic import write_json
    from depthkit.io.manifest import inputs_changed, read_manifest, write_manifest
    from depthkit.io.text import read_json

    folder = tmp_path / os.fsdecode(b"out-\xff")
    folder.mkdir()
    src = tmp_path / os.fsdecode(b"in-\xe9.png")
    src.write_bytes(b"123")
    (folder / "x.txt").write_text("x")
    write_manifest(folder, "run", [src], {"dataset": str(src), "angle": float("nan")})
    strict_loads((folder / "manifest.json").read_text())
    man = read_manifest(folder)
    assert list(man["inputs"]) == [str(src)] and inputs_changed(man, [src]) == []
    assert man["config"]["dataset"] == str(src)
    write_json(folder / "r.json", {"name": str(src), "v": float("inf")})
    assert read_json(folder / "r.json") == {"name": str(src), "v": math.inf}


def _writes_json_text(call: ast.Call) -> bool:
    """True for `json.dump(...)`, or a write call (write_text, write_bytes, ...) handed json.dumps(...)."""
    f = call.func
    if isinstance(f, ast.Attribute) and f.attr == "dump" and isinstance(f.value, ast.Name) and f.value.id == "json":
        return True
    name = f.attr if isinstance(f, ast.Attribute) else getattr(f, "id", "")
    if name not in ("write_text", "write_text_atomic", "write_bytes", "write_bytes_atomic", "write"):
        return False
    return any(isinstance(n, ast.Call) and isinstance(n.func, ast.Attribute) and n.func.attr == "dumps"
               and isinstance(n.func.value, ast.Name) and n.func.value.id == "json"
               for arg in call.args for n in ast.walk(arg))


def test_every_json_file_goes_through_the_one_writer():
    """No module of depthkit/, plugins/ or cli/ writes JSON text itself (json.dump, or a write of json.dumps)."""
    found = []
    for folder in ("depthkit", "plugins", "cli"):
        for path in sorted((REPO / folder).rglob("*.py")):
            if path.name == "jsonio.py":
                continue
            for node in ast.walk(ast.parse(path.read_text())):
                if isinstance(node, ast.Call) and _writes_json_text(node):
                    found.append(f"{path.relative_to(REPO)}:{node.lineno}")
    assert found == []
