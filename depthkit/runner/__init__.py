"""Running a pipeline over a dataset: per-frame jobs on a local pool or a Ray cluster.

`evaluate`, `batch` (and `fuse`) describe a run as a `RunSpec` (dataset + resolved pipeline +
sampling + what to do with each frame) and hand it to `execute` (files into a run folder,
with resume and failures) or `iter_frames` (each finished frame back to the driver, in
dataset order). Backends: in-process (`jobs=1`), a pool of local processes (`jobs=N`),
Ray tasks (`backend="ray"`). Results are byte-identical whatever the backend: each frame
runs on one thread, its samples depend only on the seed and the frame's name.
"""
from __future__ import annotations

from depthkit.runner.collect import FrameResult, iter_frames
from depthkit.runner.local import cpu_count, parse_jobs
from depthkit.runner.run import BACKENDS, ON_ERROR, FrameFailed, RunReport, execute, make_backend
from depthkit.runner.spec import RunSpec
from depthkit.runner.worker import FrameOutcome, FrameWorker
from depthkit.signals import Interrupted

__all__ = ["RunSpec", "execute", "iter_frames", "FrameResult", "FrameOutcome", "FrameWorker", "RunReport",
           "FrameFailed", "Interrupted", "make_backend", "parse_jobs", "cpu_count", "BACKENDS", "ON_ERROR"]
