"""Config files (pipelines, training configs): hostile YAML/JSON is one UsageError, quickly, never a hang."""
from __future__ import annotations

import os
import time

import pytest

from depthkit.errors import UsageError
from depthkit.io.configfile import brief, check_expansion, load_json, load_yaml, read_config_text


def alias_bomb(levels: int = 9, width: int = 9) -> str:
    """A "billion laughs" document: 9 anchors, each a list of 9 aliases of the one before (9**9 values)."""
    lines = ["d:", "  - &a0 [" + ",".join(["lol"] * width) + "]"]
    lines += [f"  - &a{i} [" + ",".join([f"*a{i - 1}"] * width) + "]" for i in range(1, levels)]
    return "\n".join(lines) + f"\nx: *a{levels - 1}\n"


@pytest.mark.parametrize("text,needle", [
    (alias_bomb(), "holds more than 1000000 values"),
    ("a: &a [1, *a]\n", "contains itself"),
    ("a: 1\nb: {c: 1, c: 2}\n", "duplicate key 'c' at line 2"),
    ("[" * 5000 + "]" * 5000, "nested too deeply"),
    ("a: " + "9" * 5000 + "\n", "integer too long"),
    ("a: [1\n", "not valid YAML at line 2"),
])
def test_hostile_yaml_is_one_usage_error_within_seconds(text, needle) -> None:
    t0 = time.perf_counter()
    with pytest.raises(UsageError, match=needle) as err:
        load_yaml(text, "p.yaml")
    assert time.perf_counter() - t0 < 5.0 and "\n" not in str(err.value) and len(str(err.value)) < 300


def test_brackets_in_quoted_strings_and_comments_are_not_nesting() -> None:
    text = "a: '" + "[" * 500 + "'\nb: \"" + "{" * 500 + "\"  # " + "[" * 500 + "\nc: [[[1]]]\n"
    assert load_yaml(text, "p.yaml") == {"a": "[" * 500, "b": "{" * 500, "c": [[[1]]]}


@pytest.mark.parametrize("text,needle", [
    ('{"a": 1, "a": 2}', "duplicate key 'a'"), ("[" * 100000, "nested too deeply"),
    ("[" + "9" * 5000 + "]", "integer too long"),
])
def test_hostile_json_is_one_usage_error(text, needle) -> None:
    with pytest.raises(UsageError, match=needle):
        load_json(text, "p.json")


def test_merge_keys_and_shared_anchors_still_load() -> None:
    data = load_yaml("base: &b {x: 1}\nuse: {<<: *b, y: 2}\ntwice: [*b, *b]\n", "p.yaml")
    assert data["use"] == {"x": 1, "y": 2} and data["twice"] == [{"x": 1}, {"x": 1}]
    check_expansion([list(range(100))] * 10, "ok")  # 1011 values: fine


def test_read_config_text(tmp_path) -> None:
    bom = tmp_path / "bom.json"
    bom.write_bytes(b"\xef\xbb\xbf[]")
    assert read_config_text(bom, "pipeline") == "[]"
    fifo = tmp_path / "p.yaml"
    os.mkfifo(fifo)
    t0 = time.perf_counter()
    with pytest.raises(UsageError, match="named pipe .* nothing writes to"):  # was a hang
        read_config_text(fifo, "pipeline")
    assert time.perf_counter() - t0 < 1.0
    big = tmp_path / "big.yaml"
    big.write_bytes(b"#" * (4 * 1024 * 1024 + 1))
    with pytest.raises(UsageError, match="larger than 4 MB"):
        read_config_text(big, "pipeline")
    with pytest.raises(UsageError, match="is a folder"):
        read_config_text(tmp_path, "pipeline")
    (tmp_path / "bin.yaml").write_bytes(b"\xff\xfe")
    with pytest.raises(UsageError, match="not UTF-8"):
        read_config_text(tmp_path / "bin.yaml", "pipeline")


def test_brief_cuts_any_value() -> None:
    assert len(brief("x" * 100000)) <= 60 and brief([[1] * 1000] * 1000).startswith("[[1, 1, 1, 1, ...]")
