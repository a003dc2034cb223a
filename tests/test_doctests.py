"""Run the doctests of the core modules (examples in docstrings must stay true)."""
from __future__ import annotations

import doctest
import importlib

import pytest

MODULES = [
    "depthkit.camera", "depthkit.frame", "depthkit.metrics", "depthkit.sampling", "depthkit.plugin",
    "depthkit.registry", "depthkit.io.meshes", "depthkit.io.frames", "depthkit.plugins.predict.linear",
    "depthkit.poses", "depthkit.training.synthetic_rooms", "depthkit.hints", "depthkit.errors",
    "depthkit.io.configfile", "depthkit.api", "depthkit.camera_keys", "depthkit.io.namefold", "depthkit.numbers",
    "depthkit.io.paths", "depthkit.io.points",
]


@pytest.mark.parametrize("name", MODULES)
def test_doctests(name: str) -> None:
    module = importlib.import_module(name)
    result = doctest.testmod(module, optionflags=doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE)
    assert result.attempted > 0, f"{name} has no doctest"
    assert result.failed == 0
