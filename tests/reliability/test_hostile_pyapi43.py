"""The Python API as a library user drives it (round 43): threads, a notebook's streams, a caller's numpy state.
Each case was a defect before (the docstring of each test says how); results must equal the plain call's.

- `depthkit.complete` from two threads at once, in a process that had not looked a plugin up yet: one thread
  failed with "unknown segment plugin 'felzenszwalb'; installed: none" (the other thread was still importing the
  plugin modules, and the registry said it had loaded them); the second thread waits for them now, and both depth
  maps equal the single-thread one;
- `complete(..., progress=True)` or `fuse(..., progress=True)` with `sys.stderr` replaced by an object that has
  `write` and `flush` but no `isatty` or `fileno` (a notebook's stream, a caller's own): AttributeError 'isatty'
  at the first progress line; such a stream is no terminal, and the lines are written to it;
- `np.seterr(all="raise")` set by the caller, then `complete(..., noise="outliers:0.1")`: FloatingPointError
  "underflow encountered in cast" (robust.py); `complete`, `fuse`, both `save`s and every plugin's run use numpy's
  default error handling now, the same depth as without the caller's setting, and the caller's setting is back
  afterwards;
- `depthkit.evaluation.evaluate(..., out_dir=...)` in a session whose matplotlib was in use (a notebook's
  backend, here `svg`): its cdf.png called `matplotlib.use("Agg")`, which switched the caller's backend to Agg
  (and set MPLBACKEND=Agg in the environment for good when matplotlib was not imported yet); it draws on a
  Figure of its own now (the same PNG), the caller's backend and environment as they were;
- `result == other` for two `Completion`s (or two `Frame`s, or `frame in [other]`): ValueError "The truth value of
  an array with more than one element is ambiguous" from the generated dataclass `==`; they compare by identity
  now, as FuseResult's did already;
- `complete(..., progress=True)` with `sys.stderr = None` (pythonw, an embedding host): AttributeError "'NoneType'
  object has no attribute 'write'" from the stage's stdout router at the first stage line; a stage's prints go
  nowhere there now, and the depth equals the plain call's.
"""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
from tiny_inputs import write_sequence

import depthkit

ROOT = Path(__file__).resolve().parents[2]


def _frame() -> tuple[np.ndarray, np.ndarray, dict, np.ndarray]:
    """(rgb, sparse, intrinsics, gt) of a 48×36 tilted plane with 80 samples."""
    v, u = np.mgrid[0:36, 0:48]
    rgb = np.stack([(u * 5) % 256, (v * 7) % 256, np.full_like(u, 90)], -1).astype(np.uint8)
    gt = (1.5 + 0.01 * u + 0.005 * v).astype(np.float32)
    sparse = np.zeros_like(gt)
    idx = np.random.default_rng(1).choice(gt.size, 80, replace=False)
    sparse.flat[idx] = gt.flat[idx]
    return rgb, sparse, {"fx": 40.0, "fy": 40.0, "cx": 23.5, "cy": 17.5, "width": 48, "height": 36}, gt


THREADS = """
import sys, threading, numpy as np
sys.path.insert(0, sys.argv[1])
from test_hostile_pyapi43 import _frame
import depthkit
rgb, sparse, k, gt = _frame()
barrier, out = threading.Barrier(2), {}
def go(i):
    barrier.wait()
    try:
        out[i] = depthkit.complete(rgb, sparse, k).depth
    except Exception as err:
        out[i] = err
threads = [threading.Thread(target=go, args=(i,)) for i in range(2)]
[t.start() for t in threads]
[t.join() for t in threads]
ref = depthkit.complete(rgb, sparse, k).depth
print([repr(out[i]) if isinstance(out[i], Exception) else bool(np.array_equal(out[i], ref)) for i in range(2)])
"""


def test_complete_from_two_threads_in_a_fresh_process_equals_one_thread():
    """Before: one thread's UsageError "unknown segment plugin 'felzenszwalb'; installed: none"."""
    done = subprocess.run([sys.executable, "-c", THREADS, str(Path(__file__).parent)], capture_output=True,
                          text=True, timeout=120, cwd=ROOT)
    assert done.returncode == 0, done.stderr[-2000:]
    assert done.stdout.strip().splitlines()[-1] == "[True, True]", done.stdout + done.stderr[-2000:]


class _NotebookStream:
    """A replaced sys.stderr as a notebook has one: write and flush, no isatty, no fileno."""

    def __init__(self) -> None:
        self.parts: list[str] = []

    def write(self, text: str) -> int:
        self.parts.append(text)
        return len(text)

    def flush(self) -> None:
        pass


def test_progress_to_a_stderr_without_isatty_writes_its_lines(tmp_path, monkeypatch):
    """Before: AttributeError: '_NotebookStream' object has no attribute 'isatty'."""
    rgb, sparse, k, _ = _frame()
    seq, _ = write_sequence(tmp_path)
    ref = depthkit.complete(rgb, sparse, k).depth
    stream = _NotebookStream()
    monkeypatch.setattr(sys, "stderr", stream)
    assert np.array_equal(depthkit.complete(rgb, sparse, k, progress=True).depth, ref)
    result = depthkit.fuse("nyu", seq, samples=100, progress=True)
    monkeypatch.undo()
    text = "".join(stream.parts)
    assert "predict.guided" in text and "3/3" in text, text
    assert result.names == ["100.000000", "100.100000", "100.200000"]


def test_callers_np_seterr_raise_changes_no_result_and_stays_set(tmp_path):
    """Before: FloatingPointError "underflow encountered in cast" from complete(noise=...)."""
    rgb, sparse, k, gt = _frame()
    seq, _ = write_sequence(tmp_path)
    ref = depthkit.complete(rgb, sparse, k, gt=gt, noise="outliers:0.1", seed=3).depth
    ref_scene = np.asarray(depthkit.fuse("nyu", seq, samples=100).scene.vertices)
    with np.errstate(all="raise"):
        result = depthkit.complete(rgb, sparse, k, gt=gt, noise="outliers:0.1", seed=3)
        result.save(tmp_path / "out", preview=True)
        fused = depthkit.fuse("nyu", seq, samples=100)
        fused.save(tmp_path / "fused")
        assert np.geterr() == {"divide": "raise", "over": "raise", "under": "raise", "invalid": "raise"}
    assert np.array_equal(result.depth, ref)
    assert np.array_equal(np.load(tmp_path / "out" / "depth.npy"), ref)
    assert np.array_equal(np.asarray(fused.scene.vertices), ref_scene)
    assert (tmp_path / "fused" / "scene.ply").is_file()


EVALUATE = """
import os, sys
sys.path.insert(0, sys.argv[1])
from pathlib import Path
import matplotlib
matplotlib.use("svg")
import matplotlib.pyplot as plt
plt.figure()
from tiny_inputs import write_gradient_frames
from depthkit.datasets import open_dataset
from depthkit.evaluation import evaluate
from depthkit.pipeline import Pipeline
ds = write_gradient_frames(Path(sys.argv[2]) / "ds", 2)
evaluate(Pipeline.from_file(sys.argv[3]), open_dataset(ds), out_dir=Path(sys.argv[2]) / "ev", samples=50,
         progress=False)
print(matplotlib.get_backend(), plt.get_fignums(), os.environ.get("MPLBACKEND"),
      (Path(sys.argv[2]) / "ev" / "cdf.png").stat().st_size > 1000)
"""


def test_evaluate_keeps_the_callers_matplotlib_backend(tmp_path):
    """Before: "Agg [1] None True" (the caller's svg backend switched to Agg)."""
    done = subprocess.run([sys.executable, "-c", EVALUATE, str(Path(__file__).parent), str(tmp_path),
                           str(ROOT / "samples" / "nyu.yaml")], capture_output=True, text=True, timeout=120, cwd=ROOT)
    assert done.returncode == 0, done.stderr[-2000:]
    assert done.stdout.strip().splitlines()[-1] == "svg [1] None True", done.stdout + done.stderr[-2000:]


def test_two_completions_compare_by_identity():
    """Before: ValueError "The truth value of an array ... is ambiguous" for `a == b` and `a.frame in [b.frame]`."""
    rgb, sparse, k, _ = _frame()
    a, b = depthkit.complete(rgb, sparse, k, predict="linear"), depthkit.complete(rgb, sparse, k, predict="linear")
    same = a
    assert a == same and (a == b) is False and a != b
    assert a.frame in [b.frame, a.frame] and b.frame not in [a.frame]
    assert len({a, b}) == 2


def test_complete_with_stderr_none_runs(monkeypatch):
    """Before: AttributeError: 'NoneType' object has no attribute 'write' (depthkit.pipeline._StageStdout)."""
    rgb, sparse, k, _ = _frame()
    ref = depthkit.complete(rgb, sparse, k).depth
    monkeypatch.setattr(sys, "stderr", None)
    depth = depthkit.complete(rgb, sparse, k, progress=True).depth
    monkeypatch.undo()
    assert np.array_equal(depth, ref)
