"""manifest.json: hashes of what depthkit wrote, inputs by size and mtime, canonical text."""
from __future__ import annotations

import json
import os

from depthkit.io.manifest import (
    build_manifest,
    changed_files,
    dumps,
    inputs_changed,
    is_depthkit_folder,
    read_manifest,
    write_manifest,
)


def test_manifest_round_trip_and_verification(tmp_path) -> None:
    (tmp_path / "sub").mkdir()
    (tmp_path / "a.bin").write_bytes(b"abc")
    (tmp_path / "sub" / "b.txt").write_text("b")
    (tmp_path / "timings.json").write_text('{"total_seconds": 1.2}')
    src = tmp_path.parent / f"{tmp_path.name}-input.csv"
    src.write_text("u,v,depth\n")
    write_manifest(tmp_path, "frame", [src], {"seed": 3, "shape": (2, 3)})
    m = read_manifest(tmp_path)
    assert m["kind"] == "frame" and set(m["files"]) == {"a.bin", "sub/b.txt"}
    assert m["config"] == {"seed": 3, "shape": [2, 3]}
    assert changed_files(tmp_path) == [] and inputs_changed(m, [src]) == []
    (tmp_path / "sub" / "b.txt").write_text("B")
    (tmp_path / "new.txt").write_text("n")
    assert changed_files(tmp_path) == ["new.txt", "sub/b.txt"]
    os.utime(src, ns=(0, 0))
    assert inputs_changed(m, [src]) == [str(src)]


def test_manifest_text_is_canonical(tmp_path) -> None:
    (tmp_path / "x").write_text("x")
    a = dumps(build_manifest(tmp_path, "run", config={"b": 1, "a": 2}))
    b = dumps(build_manifest(tmp_path, "run", config={"a": 2, "b": 1}))
    assert a == b and a.endswith("\n")


def test_invalid_manifests_are_not_depthkit_folders(tmp_path) -> None:
    assert not is_depthkit_folder(tmp_path)
    for text in ("not json", "[]", json.dumps({"depthkit": "0.1", "kind": "nope", "files": {}}),
                 json.dumps({"depthkit": 1, "kind": "run", "files": {}})):
        (tmp_path / "manifest.json").write_text(text)
        assert read_manifest(tmp_path) is None
