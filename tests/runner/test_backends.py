"""Identical results on every backend (in-process, local pool, local Ray), dead workers, resume across backends.

One local Ray (num_cpus=2, small object store) serves the whole module.
"""
from __future__ import annotations

import hashlib
import json
import os
import signal
import threading
import time
from pathlib import Path

import pytest

from depthkit.datasets import open_dataset
from depthkit.evaluation import run_evaluation
from depthkit.pipeline import Pipeline
from depthkit.runner.batch import run_batch

MESH = [
    {"stage": "segment", "plugin": "felzenszwalb", "params": {"scale": 200}},
    {"stage": "predict", "plugin": "guided", "params": {"use": "labels"}},
    {"stage": "project", "plugin": "pinhole"},
    {"stage": "triangulate", "plugin": "grid"},
    {"stage": "deform", "plugin": "smd", "params": {"iterations": 5}},
    {"stage": "rasterize", "plugin": "raycast"},
]
SAMPLING = {"samples": 200, "seed": 0}
#: Files whose bytes legitimately depend on the backend: timings, and summary.json's backend/jobs (+ its hash).
VARYING = ("timings.json",)


def tree(folder: Path, skip: tuple[str, ...] = VARYING) -> dict[str, str]:
    return {p.relative_to(folder).as_posix(): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*")) if p.is_file() and p.name not in skip}


def results(folder: Path) -> dict[str, str]:
    """Every result file's hash: all but timings.json and the top-level summary/manifest (compared apart)."""
    return {k: v for k, v in tree(folder).items() if k not in ("summary.json", "manifest.json")}


def summary_without_backend(folder: Path) -> dict:
    data = json.loads((folder / "summary.json").read_text())
    data.pop("backend"), data.pop("jobs")
    return data


@pytest.fixture(scope="module")
def six():
    repo = Path(__file__).resolve().parents[2]
    nyu = Path(os.environ.get("DEPTHKIT_DATA") or repo.parent / "shared" / "data").absolute() / "nyu_depth_v2"
    if not nyu.is_dir():
        pytest.skip(f"real data folder {nyu} is absent (set DEPTHKIT_DATA)")
    return open_dataset(nyu, limit=6)


@pytest.fixture(scope="module")
def reference(six, tmp_path_factory):
    out = tmp_path_factory.mktemp("ref") / "jobs1"
    run_batch(Pipeline.from_data(MESH), six, SAMPLING, out, progress=False)
    return out


@pytest.mark.slow
def test_jobs_2_equals_jobs_1_on_six_nyu_frames(six, reference, tmp_path) -> None:
    out = tmp_path / "jobs2"
    summary, report = run_batch(Pipeline.from_data(MESH), six, SAMPLING, out, progress=False, jobs=2)
    assert summary["failed"] == [] and summary["completed"] == 6
    assert results(out) == results(reference)
    assert summary_without_backend(out) == summary_without_backend(reference)
    assert len(report.execution["peak_rss_mb"]) == 2  # two worker processes did the work
    rows = (out / "per_frame.csv").read_text().splitlines()[1:]
    assert [r.split(",")[0] for r in rows] == six.names  # dataset order
    objs = list((out / six.names[0] / "objects").glob("*.ply"))
    assert len(objs) > 5  # real per-object meshes, identical bytes on both backends


@pytest.mark.slow
def test_local_ray_equals_jobs_1(six, reference, tmp_path, ray_session) -> None:
    out = tmp_path / "ray"
    summary, report = run_batch(Pipeline.from_data(MESH), six, SAMPLING, out, progress=False, backend="ray")
    assert summary["backend"] == "ray" and summary["jobs"] == 2
    assert results(out) == results(reference)
    assert summary_without_backend(out) == summary_without_backend(reference)
    driver = tmp_path / "ray-driver-writes"
    run_batch(Pipeline.from_data(MESH), six[:2], SAMPLING, driver, progress=False, backend="ray", write_from="driver")
    for name in six.names[:2]:
        assert tree(driver / name) == tree(reference / name)


def _kill_a_worker_mid_frame(out: Path, killed: list[int]) -> None:
    """Watch OUT/.depthkit-work/NAME.PID.* (a frame in progress) and SIGKILL that worker once."""
    t0 = time.monotonic()
    while time.monotonic() - t0 < 120:
        work = out / ".depthkit-work"
        for d in (work.iterdir() if work.is_dir() else []):
            parts = d.name.split(".")
            if len(parts) >= 3 and parts[1].isdigit() and int(parts[1]) != os.getpid():
                os.kill(int(parts[1]), signal.SIGKILL)
                killed.append(int(parts[1]))
                return
        time.sleep(0.002)


@pytest.mark.slow
@pytest.mark.parametrize("backend", ["local", "ray"])
def test_a_worker_killed_mid_run_has_its_frame_rerun(six, reference, tmp_path, backend, request) -> None:
    if backend == "ray":
        request.getfixturevalue("ray_session")
    out = tmp_path / "killed"
    killed: list[int] = []
    watcher = threading.Thread(target=_kill_a_worker_mid_frame, args=(out, killed))
    watcher.start()
    summary, report = run_batch(Pipeline.from_data(MESH), six[:4], SAMPLING, out, progress=False, backend=backend,
                                jobs=2)
    watcher.join()
    assert killed, "no worker was killed"
    assert summary["failed"] == [] and summary["completed"] == 4
    for name in six.names[:4]:
        assert tree(out / name) == tree(reference / name), name
    if backend == "local":  # the pool knows which frame the dead worker held, and re-ran it
        assert report.execution["worker_restarts"] == 1 and report.execution["retried"] == 1


@pytest.mark.slow
def test_resume_across_backends(six, reference, tmp_path, ray_session) -> None:
    # evaluate: 3 frames on Ray, then --resume over 6 frames in process: the summary equals a clean run's
    pipe = Pipeline.from_data([{"stage": "predict", "plugin": "linear"}])
    out = tmp_path / "eval"
    run_evaluation(pipe, six[:3], SAMPLING, out_dir=out, progress=False, backend="ray")
    first = {p.parent.name: p.stat().st_mtime_ns for p in (out / "frames").glob("*/record.json")}
    summary, report = run_evaluation(pipe, six, SAMPLING, out_dir=out, progress=False, resume=True)
    assert report.execution["skipped"] == 3 and report.execution["ran"] == 3
    assert {p.parent.name: p.stat().st_mtime_ns for p in (out / "frames").glob("*/record.json")
            if p.parent.name in first} == first
    clean = tmp_path / "eval-clean"
    run_evaluation(pipe, six, SAMPLING, out_dir=clean, progress=False)
    assert tree(out) == tree(clean)  # same backend (local, jobs 1) at the end: byte-identical but timings
    # batch: a partial folder from the local pool, resumed on Ray
    part = tmp_path / "batch"
    run_batch(Pipeline.from_data(MESH), six[:2], SAMPLING, part, progress=False, jobs=2)
    summary, report = run_batch(Pipeline.from_data(MESH), six, SAMPLING, part, progress=False, backend="ray",
                                resume=True)
    assert report.execution["skipped"] == 2
    assert results(part) == results(reference)
