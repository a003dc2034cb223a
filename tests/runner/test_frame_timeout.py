"""`batch --frame-timeout SECONDS`: a frame that hangs (a real third-party plugin that sleeps, installed as pip
would leave it) is stopped with its worker process, recorded in failures.csv, and the batch goes on.

Before: nothing stopped a frame; a plugin that hung held the batch for ever (the pool waited on its worker).
"""
from __future__ import annotations

import csv
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

HANG_SOURCE = '''
"""A third-party predict plugin that hangs on the frame whose first pixel's red is 80 (frame 0002 below)."""
import time

import numpy as np
from depthkit.plugin import Plugin
from depthkit.registry import register


@register("predict")
class HangOnTwo(Plugin):
    """The median of the samples everywhere; sleeps ten minutes on frame 0002."""
    name = "hang-on-two"
    requires = ("sparse",)
    provides = ("depth_pred",)

    def run(self, frame):
        if int(frame.rgb[0, 0, 0]) == 80:
            time.sleep(600)
        z = frame.sparse[frame.sparse > 0]
        frame.set_depth_pred(np.full(frame.shape, float(np.median(z)), np.float32))
'''


@pytest.fixture(scope="module")
def hang(tmp_path_factory) -> dict[str, Path]:
    """site/ (the plugin's module and its dist-info), frames/ (4 frames; 0002 has red 80 at its first pixel),
    hang.yaml."""
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "reliability"))
    from tiny_inputs import write_gradient_frames

    root = tmp_path_factory.mktemp("frame-timeout")
    site = root / "site"
    site.mkdir()
    (site / "depthkit_hang.py").write_text(HANG_SOURCE)
    info = site / "depthkit_hang-0.0.1.dist-info"
    info.mkdir()
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: depthkit_hang\nVersion: 0.0.1\n")
    (info / "entry_points.txt").write_text("[depthkit.plugins]\nhang-on-two = depthkit_hang\n")
    (info / "RECORD").write_text("")
    write_gradient_frames(root / "frames", 4)  # red at (0, 0) is 40 * i: 80 in frame 0002
    (root / "hang.yaml").write_text("- {stage: predict, plugin: hang-on-two}\n")
    return {"site": site, "frames": root / "frames", "pipe": root / "hang.yaml"}


def batch(hang: dict[str, Path], out: Path, *extra: str) -> subprocess.CompletedProcess:
    env = {**os.environ, "OMP_NUM_THREADS": "1",
           "PYTHONPATH": os.pathsep.join([str(hang["site"]), os.environ.get("PYTHONPATH", "")])}
    return subprocess.run([sys.executable, "-m", "depthkit.cli.main", "-q", "batch", str(hang["pipe"]), "--dataset",
                           str(hang["frames"]), "--out", str(out), "--no-meshes", *extra],
                          capture_output=True, text=True, env=env, timeout=300)


@pytest.mark.parametrize("jobs", ["1", "2"])
def test_a_hanging_frame_is_stopped_recorded_and_the_batch_goes_on(hang, tmp_path, jobs) -> None:
    out = tmp_path / "out"
    t0 = time.monotonic()
    done = batch(hang, out, "--jobs", jobs, "--frame-timeout", "4")
    assert time.monotonic() - t0 < 120  # not the plugin's ten minutes
    lines = [ln for ln in done.stderr.splitlines() if ln.strip()]
    assert done.returncode == 1 and lines == [f"depthkit: error: 1 of 4 frames failed (0002); see "
                                              f"{out / 'failures.csv'}"], done.stderr
    with open(out / "failures.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert rows == [{"frame": "0002", "stage": "timeout",
                     "reason": "still running after --frame-timeout 4 s: its worker was stopped and replaced"}]
    assert sorted(p.name for p in out.iterdir() if p.name.isdigit()) == ["0000", "0001", "0003"]
    summary = json.loads((out / "summary.json").read_text())
    assert (summary["completed"], summary["failed"]) == (3, ["0002"])
    timings = json.loads((out / "timings.json").read_text())
    assert timings["worker_restarts"] == 1 and timings["frames"]["0002"]["status"] == "failed"
    assert not (out / ".depthkit-work").exists()


@pytest.mark.parametrize("value", ["0", "-1", "nan", "inf", "abc"])
def test_a_frame_timeout_that_is_not_seconds_is_refused_before_any_work(hang, tmp_path, value) -> None:
    from click.testing import CliRunner

    from depthkit.cli.main import main

    out = tmp_path / "out"
    res = CliRunner().invoke(main, ["-q", "batch", str(hang["pipe"]), "--dataset", str(hang["frames"]), "--out",
                                    str(out), "--frame-timeout", value])
    lines = [ln for ln in res.stderr.splitlines() if ln.strip()]
    assert res.exit_code == 2 and len(lines) == 1 and lines[0].startswith("depthkit: error: "), res.output
    assert "--frame-timeout" in lines[0] and not out.exists()


def test_a_frame_timeout_with_ray_is_refused(hang, tmp_path) -> None:
    from click.testing import CliRunner

    from depthkit.cli.main import main

    res = CliRunner().invoke(main, ["-q", "batch", str(hang["pipe"]), "--dataset", str(hang["frames"]), "--out",
                                    str(tmp_path / "out"), "--frame-timeout", "5", "--backend", "ray"])
    assert res.exit_code == 2 and res.stderr.strip() == ("depthkit: error: --frame-timeout: only with --backend local "
                                                         "(a Ray task is not stopped mid-frame)"), res.output
