"""Noisy samples through the runner: the same noise, rejections and results whatever --jobs, and a resume key that
knows the noise."""
from __future__ import annotations

import hashlib
from pathlib import Path

import pytest

from depthkit.datasets import open_dataset
from depthkit.pipeline import Pipeline
from depthkit.runner.batch import run_batch

STAGES = [{"stage": "segment", "plugin": "felzenszwalb"},
          {"stage": "predict", "plugin": "guided", "params": {"use": "labels"}}]
NOISY = {"samples": 200, "seed": 0, "noise": "relative:0.02,outliers:0.1"}


def _tree(folder: Path) -> dict[str, str]:
    return {p.relative_to(folder).as_posix(): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*")) if p.is_file() and p.name not in ("timings.json", "summary.json",
                                                                                  "manifest.json")}


@pytest.fixture
def three(nyu_dir):
    return open_dataset(nyu_dir, limit=3)


@pytest.mark.slow
def test_noisy_frames_are_identical_over_jobs_and_the_noise_is_recorded(three, tmp_path) -> None:
    import json

    one, two = tmp_path / "jobs1", tmp_path / "jobs2"
    run_batch(Pipeline.from_data(STAGES), three, NOISY, one, progress=False)
    run_batch(Pipeline.from_data(STAGES), three, NOISY, two, progress=False, jobs=2)
    assert _tree(one) == _tree(two)
    metrics = json.loads((one / three.names[0] / "metrics.json").read_text())
    assert metrics["sampling"]["noise"] == "relative:0.02,outliers:0.1"
    assert 15 <= metrics["samples_rejected"] <= 40  # 20 planted outliers, found whatever the worker
    summary = json.loads((one / "summary.json").read_text())
    assert summary["sampling"]["noise"] == "relative:0.02,outliers:0.1"
    # --resume with the same noise skips every frame
    _, report = run_batch(Pipeline.from_data(STAGES), three, NOISY, one, progress=False, resume=True)
    assert report.execution["skipped"] == 3
    # --resume with other noise is another run: nothing is skipped, every frame is redone
    _, report = run_batch(Pipeline.from_data(STAGES), three, {**NOISY, "noise": "outliers:0.05"}, one,
                          progress=False, resume=True)
    assert report.execution["skipped"] == 0 and report.execution["ran"] == 3
    again = json.loads((one / three.names[0] / "metrics.json").read_text())
    assert again["sampling"]["noise"] == "outliers:0.05"
