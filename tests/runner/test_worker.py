"""FrameWorker: a multi-frame command loads the compiled kernels once per process, and its frames come
out byte-identical to `depthkit run` of the same frame, which (a small frame) takes the numpy twins."""
from __future__ import annotations

import hashlib
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.slow

#: Runs the CLI, then reports whether this process loaded numba (the compiled kernels).
CLI = ("import atexit, sys\n"
       "atexit.register(lambda: print('numba' in sys.modules))\n"
       "from depthkit.cli.main import main\n"
       "main(sys.argv[1:])\n")


def cli(*args: str) -> bool:
    env = dict(os.environ, OMP_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1")
    done = subprocess.run([sys.executable, "-c", CLI, "-q", *args], capture_output=True, text=True, env=env,
                          timeout=600)
    assert done.returncode == 0, done.stderr
    return done.stdout.split()[-1] == "True"


def hashes(folder: Path) -> dict[str, str]:
    return {p.relative_to(folder).as_posix(): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*")) if p.is_file()}


def test_batch_of_two_frames_uses_compiled_kernels_and_matches_run_byte_for_byte(tmp_path, samples_dir) -> None:
    room = samples_dir / "room"
    ds = tmp_path / "ds"
    for sub in ("rgb", "depth", "labels", "sparse"):
        (ds / sub).mkdir(parents=True)
    for name in ("room", "room2"):  # two frames: a multi-frame command
        shutil.copy(room / "rgb.png", ds / "rgb" / f"{name}.png")
        shutil.copy(room / "depth.png", ds / "depth" / f"{name}.png")
        shutil.copy(room / "labels.png", ds / "labels" / f"{name}.png")
        shutil.copy(room / "sparse.csv", ds / "sparse" / f"{name}.csv")
    shutil.copy(room / "labels.json", ds / "labels.json")
    intr = json.loads((room / "intrinsics.json").read_text())
    (ds / "intrinsics.json").write_text(json.dumps({**intr, "depth_scale": 1000}))

    assert not cli("run", str(samples_dir / "room.yaml"), "--out", str(tmp_path / "run"))  # numpy twins
    assert cli("batch", str(samples_dir / "room.yaml"), "--dataset", str(ds), "--sampler", "dataset",
               "--protocol", "none", "--out", str(tmp_path / "batch"))  # compiled kernels
    run, batch = hashes(tmp_path / "run"), hashes(tmp_path / "batch" / "room")
    results = set(run) & set(batch) - {"manifest.json", "timings.json", "metrics.json"}
    assert {"depth.npy", "depth.png", "scene.ply", "pipeline.yaml"} <= results
    assert any(p.startswith("objects/") for p in results) and any(p.startswith("objects_original/") for p in results)
    assert [p for p in sorted(results) if run[p] != batch[p]] == []
    metrics = [json.loads(p.read_text()) for p in (tmp_path / "run" / "metrics.json",
                                                   tmp_path / "batch" / "room" / "metrics.json")]
    metrics[1].pop("sampling")  # batch records how the dataset's frame was sampled
    assert metrics[0] == metrics[1]
