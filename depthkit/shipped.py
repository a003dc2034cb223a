"""The shipped pipelines: package data `depthkit.pipelines`, addressable by name from an installed wheel.

The repository's `samples/` folder *is* that package (pyproject maps `depthkit.pipelines`
to `samples/`), so there is one copy: `samples/nyu.yaml` in a checkout and
`site-packages/depthkit/pipelines/nyu.yaml` in an installed wheel are the same file, the
demo scene `room/` and the shipped model `models/` travel with them.

    >>> sorted(n for n in shipped_pipelines() if n in ("nyu", "room"))
    ['nyu', 'room']

`depthkit run nyu ...`, `Pipeline.from_file("room")` and `depthkit.complete(..., pipeline="nyu")`
find them by name; `depthkit pipelines list` shows them with their first comment line.
"""
from __future__ import annotations

from pathlib import Path
from typing import Any

#: The package that holds the shipped pipelines.
PACKAGE = "depthkit.pipelines"


def shipped_root() -> Path:
    """The folder of the shipped pipelines (the checkout's samples/ or the wheel's depthkit/pipelines/)."""
    from importlib import resources

    return Path(str(resources.files(PACKAGE)))


def _kind(data: Any) -> str | None:
    """'pipeline' for a stage list (or a mapping with stages), 'training' for a training config, else None."""
    if isinstance(data, list) or (isinstance(data, dict) and "stages" in data):
        return "pipeline"
    if isinstance(data, dict) and "model" in data:
        return "training"
    return None


def catalogue() -> list[dict[str, Any]]:
    """Every shipped YAML file: name, kind ("pipeline" or "training"), path and its first comment line."""
    import yaml

    out = []
    for path in sorted(shipped_root().glob("*.yaml")):
        text = path.read_text(encoding="utf-8")
        try:
            kind = _kind(yaml.safe_load(text))
        except yaml.YAMLError:
            kind = None
        if kind is None:
            continue
        out.append({"name": path.stem, "kind": kind, "path": path, "summary": first_sentence(text)})
    return out


def first_sentence(text: str) -> str:
    """The first sentence of a YAML file's leading comment (command lines such as `# depthkit run ...` skipped)."""
    words: list[str] = []
    for line in text.splitlines():
        if not line.startswith("#"):
            break
        body = line.lstrip("#").strip()
        if not body or body.startswith(("depthkit ", "Run from", "Run:", ".venv/")):
            if words:
                break
            continue
        words.append(body)
        if body.endswith("."):
            break
    sentence = " ".join(words)
    cut = sentence.find(". ")
    return sentence[: cut + 1] if cut >= 0 else sentence


def shipped_pipelines() -> dict[str, Path]:
    """{name: path} of the shipped stage pipelines (not the training configs)."""
    return {e["name"]: e["path"] for e in catalogue() if e["kind"] == "pipeline"}


def find_shipped(name: str | Path) -> Path | None:
    """The shipped pipeline called `name` (with or without .yaml), or None."""
    text = str(name)
    if "/" in text or "\\" in text:
        return None
    stem = text[:-5] if text.endswith(".yaml") else text
    return shipped_pipelines().get(stem)
