"""The shipped pipelines are package data, found by name in a checkout and from an installed wheel."""
from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from click.testing import CliRunner

from depthkit.cli.main import main
from depthkit.errors import UsageError
from depthkit.pipeline import Pipeline
from depthkit.shipped import catalogue, find_shipped, first_sentence, shipped_pipelines, shipped_root

REPO = Path(__file__).resolve().parents[1]


def test_one_copy_samples_is_the_package() -> None:
    assert shipped_root().resolve() == (REPO / "samples").resolve()
    assert {"nyu", "nyu-ednet", "room"} <= set(shipped_pipelines())
    assert {e["name"]: e["kind"] for e in catalogue()}["nyu-ednet-train"] == "training"
    assert find_shipped("nyu.yaml") == REPO / "samples" / "nyu.yaml" and find_shipped("x/nyu") is None
    room = Pipeline.from_file("room")
    assert Path(room.inputs["rgb"]) == (REPO / "samples" / "room" / "rgb.png").resolve()
    with pytest.raises(UsageError, match=r"nope: pipeline file not found \(nor a shipped pipeline: .*nyu"):
        Pipeline.from_file("nope")
    assert first_sentence("# depthkit run x\n# One line\n# goes on. More.\nstages: []\n") == "One line goes on."


def test_pipelines_list_and_show() -> None:
    result = CliRunner().invoke(main, ["pipelines", "list"])
    assert result.exit_code == 0 and result.output.split("\n")[0].split()[0] == "nyu-ednet"
    assert {line.split()[0] for line in result.output.splitlines()} == {"nyu", "nyu-ednet", "nyu-objects", "room"}
    shown = CliRunner().invoke(main, ["pipelines", "show", "nyu"])
    assert shown.exit_code == 0 and "predict" in shown.stdout


@pytest.mark.slow
def test_installed_wheel_finds_the_pipelines_by_name(tmp_path) -> None:
    src = tmp_path / "src"
    for part in ("depthkit", "plugins", "cli", "samples"):
        shutil.copytree(REPO / part, src / part, ignore=shutil.ignore_patterns("__pycache__", "*.pyc"))
    for f in ("pyproject.toml", "README.md"):
        shutil.copy(REPO / f, src / f)
    pip = [sys.executable, "-m", "pip", "-q", "--disable-pip-version-check"]
    subprocess.run(pip + ["wheel", "--no-deps", "--no-build-isolation", "-w", str(tmp_path / "dist"), str(src)],
                   check=True, capture_output=True)
    wheel = next((tmp_path / "dist").glob("depthkit-*.whl"))
    subprocess.run(pip + ["install", "--no-deps", "--target", str(tmp_path / "site"), str(wheel)], check=True,
                   capture_output=True)
    code = ("import depthkit, depthkit.shipped as s\n"
            "from depthkit.pipeline import Pipeline\n"
            "from depthkit.models.inference import SHIPPED_EDNET\n"
            "p = Pipeline.from_file('room')\n"
            "print(depthkit.__file__, sorted(s.shipped_pipelines()), SHIPPED_EDNET.is_file(),\n"
            "      all(__import__('os').path.isfile(v) for k, v in p.inputs.items() if not k.endswith('_scale')))\n")
    env = {**os.environ, "PYTHONPATH": str(tmp_path / "site")}
    out = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, env=env, check=True, capture_output=True,
                         text=True).stdout
    assert out.startswith(str(tmp_path / "site" / "depthkit" / "__init__.py"))
    assert "['nyu', 'nyu-ednet', 'nyu-objects', 'room'] True True" in out
    listed = subprocess.run([sys.executable, "-m", "depthkit.cli.main", "pipelines", "list"], cwd=tmp_path, env=env,
                            check=True, capture_output=True, text=True).stdout
    assert listed.split()[0] == "nyu-ednet"
