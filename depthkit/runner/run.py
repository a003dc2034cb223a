"""The driver: frames of a `RunSpec` through a backend, resume and failures, into a run folder.

`execute()` is what `evaluate` and `batch` call; `iter_frames()` (in `collect.py`) is the
streaming form for commands that need the frames themselves (e.g. `fuse`).
"""
from __future__ import annotations

import logging
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from depthkit.errors import DataError, UsageError
from depthkit.io.atomic import write_json
from depthkit.io.manifest import TIMINGS, is_current, write_manifest
from depthkit.io.text import read_json
from depthkit.runner.folder import RunFolder, assembling, batch_row, commit_frame, unpack_frame
from depthkit.runner.spec import RunSpec
from depthkit.runner.worker import FrameOutcome
from depthkit.signals import Interrupted, check, handle_signals

log = logging.getLogger("depthkit")

BACKENDS: tuple[str, ...] = ("local", "ray")
ON_ERROR: tuple[str, ...] = ("skip", "stop")


class FrameFailed(DataError):
    """`--on-error stop`: a frame failed, the run stopped; `report` holds the frames that ran until then."""

    report: RunReport | None = None


@dataclass
class RunReport:
    """What a run did: one outcome per frame in dataset order, and the execution facts for timings.json."""

    outcomes: list[FrameOutcome]
    execution: dict[str, Any] = field(default_factory=dict)

    @property
    def failed(self) -> list[FrameOutcome]:
        return [o for o in self.outcomes if o.status == "failed"]

    @property
    def ok(self) -> list[FrameOutcome]:
        return [o for o in self.outcomes if o.status != "failed"]


def check_backend(backend: str = "local", ray_address: str | None = None) -> None:
    """Refuse an unknown backend or a stray `--ray-address`; probe a Ray address (see `ray_backend.probe_address`).

    Called before anything is written to `--out`: an address where no Ray GCS answers is one
    line (DataError) within `ray_backend.CONNECT_TIMEOUT` seconds and leaves no trace.
    """
    if backend not in BACKENDS:
        raise UsageError(f"--backend: expected one of {', '.join(BACKENDS)}, got {backend!r}")
    if ray_address is not None and not isinstance(ray_address, str):  # the API: an int port, bytes
        raise UsageError(f"--ray-address: expected HOST:PORT, ray://HOST:PORT or auto as a str, got "
                         f"{type(ray_address).__name__} {ray_address!r}")
    if ray_address is not None and not ray_address.strip():
        raise UsageError("--ray-address: empty; give HOST:PORT, ray://HOST:PORT or auto (leave it out for a local Ray)")
    if ray_address and backend != "ray":
        raise UsageError("--ray-address needs --backend ray")
    if backend == "ray":
        from depthkit.runner.ray_backend import env_address, import_ray, probe_address, shown_address

        import_ray()
        address = ray_address or env_address()  # ray.init() would connect to RAY_ADDRESS: probe it as well
        if address:
            probe_address(address, shown=shown_address(address, ray_address))


def usable_jobs(jobs: int, frames: int, cores: int | None = None) -> int:
    """`min(jobs, frames, usable cores)`, at least 1; one log line when that is fewer than asked for.

    More workers than frames would only start and stop, and more than the cores this process may
    use (`depthkit.runner.local.cpu_count`) only share them: both cost start-up and memory, never time.
    """
    from depthkit.runner.local import cpu_count

    cores = cpu_count() if cores is None else cores
    n = max(1, min(jobs, frames, cores))
    if n < jobs:
        log.warning("--jobs %d: running %d worker%s (%d frame%s to run, %d usable core%s)", jobs, n, _s(n),
                    frames, _s(frames), cores, _s(cores))
    return n


def note_cluster_jobs(jobs: int, address: str, given: str | None, running: int) -> None:
    """One warning when `--jobs` above 1 meets a running Ray cluster, whose CPUs decide instead (it was ignored
    without a word)."""
    if jobs > 1:
        from depthkit.runner.ray_backend import shown_address

        log.warning("--jobs %d: ignored with a running Ray cluster (%s): its CPUs decide how many frames run at "
                    "once (%d here)", jobs, shown_address(address, given), running)


def _s(n: int) -> str:
    return "" if n == 1 else "s"


def make_backend(spec: RunSpec, out_dir: Path | None, backend: str = "local", jobs: int | str = 1,
                 ray_address: str | None = None, retries: int = 2, frames: int | None = None,
                 frame_timeout: float | None = None) -> Any:
    """Start the workers of `backend` ("local": in-process for jobs=1, else a process pool; "ray").

    `jobs` is capped by `usable_jobs` at the `frames` to run (default: all of the spec's) and the
    usable cores; a local Ray (no `ray_address`) gets that many CPUs (`jobs=1`: as many as that cap
    allows), a running cluster all of its own, with no more warm workers than frames. `frame_timeout`
    (local only) runs even one job in a worker process, so a frame over the limit can be stopped.
    """
    from depthkit.noise import note_real_input, own_samples_noise
    from depthkit.runner.local import cpu_count, parse_jobs

    jobs = parse_jobs(jobs)
    check_backend(backend, ray_address)
    frames = len(spec.names) if frames is None else frames
    check_frame_timeout(frame_timeout, backend)
    if own_samples_noise(spec.sampling):  # once for the run, here: the workers are hushed (FrameWorker)
        note_real_input(own_samples_noise(spec.sampling))
    if backend == "ray":
        from depthkit.runner.ray_backend import RayBackend, env_address

        if ray_address or env_address():
            engine = RayBackend(spec, out_dir, address=ray_address, retries=retries, max_jobs=frames)
            note_cluster_jobs(jobs, engine.address, ray_address, engine.jobs)
            return engine
        cpus = usable_jobs(jobs, frames) if jobs > 1 else max(1, min(cpu_count(), frames))
        return RayBackend(spec, out_dir, num_cpus=cpus, retries=retries, max_jobs=frames)
    jobs = usable_jobs(jobs, frames)
    if jobs <= 1 and frame_timeout is None:
        from depthkit.runner.local import SerialBackend

        return SerialBackend(spec, out_dir)
    from depthkit.runner.local import PoolBackend

    return PoolBackend(spec, out_dir, jobs, retries=retries, frame_timeout=frame_timeout)


#: Longest `--frame-timeout` (seconds): a week. 1e30 s was an internal OverflowError (a C time of the wait).
MAX_FRAME_TIMEOUT = 7 * 24 * 3600


def check_frame_timeout(seconds: float | None, backend: str = "local") -> None:
    """UsageError for a `--frame-timeout` that is not a number of seconds in (0, a week], or one with Ray."""
    import math

    if seconds is None:
        return
    if isinstance(seconds, bool) or not isinstance(seconds, (int, float)) or not math.isfinite(seconds) \
            or not 0 < seconds <= MAX_FRAME_TIMEOUT:
        raise UsageError(f"--frame-timeout: expected a number of seconds > 0 and at most {MAX_FRAME_TIMEOUT} (a "
                         f"week), got {seconds!r}")
    if backend != "local":
        raise UsageError("--frame-timeout: only with --backend local (a Ray task is not stopped mid-frame)")


def frame_dir(task: str, name: str) -> str:
    """Where a frame's folder lives inside the run folder (batch: NAME/, evaluate: frames/NAME/)."""
    return name if task == "batch" else f"frames/{name}"


def _read_back(spec: RunSpec, folder: Path, index: int, name: str) -> FrameOutcome | None:
    """A skipped (resumed) frame's outcome, read from its folder; None when it must run again."""
    path = folder / frame_dir(spec.task, name)
    if not is_current(path, "frame", spec.frame_config(), spec.frame_inputs(index)):
        return None
    if spec.task == "batch":  # a file that is not what a finished frame writes: run the frame again
        metrics = read_json(path / "metrics.json")
        record = batch_row(metrics) if isinstance(metrics, dict) and _batch_metrics_ok(metrics) else None
    else:
        record = read_json(path / "record.json")
        record = record if _record_ok(record, name) else None
    if record is None:
        return None
    return FrameOutcome(index=index, name=name, status="skipped", record=record)


def _numbers(block: Any, keys: Any = None) -> bool:
    """True when `block` is a non-empty dict whose values at `keys` (default: all) are real numbers."""
    if not isinstance(block, dict) or not block:
        return False
    values = block.values() if keys is None else [block.get(k) for k in keys]
    return all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in values)


def _batch_metrics_ok(metrics: Any) -> bool:
    """A batch frame's metrics.json as a finished frame writes it (its `metrics.final` block, when any, of numbers)."""
    if not isinstance(metrics, dict) or not isinstance(metrics.get("metrics") or {}, dict):
        return False
    final = (metrics.get("metrics") or {}).get("final")
    return final is None or _numbers(final)


def _record_ok(record: Any, name: str) -> bool:
    """An evaluate frame's record.json as `depthkit.evaluation.frame_record` writes it: its row (every metric a
    number), its pixel sums and, when kept, its error quantiles."""
    from depthkit.metrics import METRIC_NAMES

    if not (isinstance(record, dict) and _numbers(record.get("row"), METRIC_NAMES) and _numbers(record.get("sums"))
            and record["row"].get("frame") == name):
        return False
    errors = record.get("errors")
    return errors is None or (isinstance(errors, dict) and isinstance(errors.get("quantiles"), list)
                              and _numbers(dict(enumerate(errors["quantiles"]))))


def _write_record(spec: RunSpec, root: Path, out: FrameOutcome) -> None:
    """Evaluate: the frame's record.json, timings.json and manifest, committed as frames/NAME/ in one rename."""
    with assembling(root, out.name) as folder:
        folder.mkdir()
        write_json(folder / "record.json", out.record)
        for name, data in (out.files or {}).items():  # evaluate --save-images
            (folder / name).write_bytes(data)
        out.files = None
        write_json(folder / TIMINGS, out.timings)
        inputs = out.inputs if out.inputs is not None else spec.frame_inputs(out.index)  # as when it started
        write_manifest(folder, "frame", inputs, spec.frame_config())
        final = root / frame_dir(spec.task, out.name)
        final.parent.mkdir(parents=True, exist_ok=True)
        commit_frame(folder, final)


def check_options(on_error: str = "skip", write_from: str = "workers") -> None:
    """UsageError for an `on_error` or `write_from` that is not one of the choices."""
    if on_error not in ON_ERROR:
        raise UsageError(f"--on-error: expected one of {', '.join(ON_ERROR)}, got {on_error!r}")
    if write_from not in ("workers", "driver"):
        raise UsageError(f"write_from: expected workers or driver, got {write_from!r}")


def check_folder_flags(resume: bool = False, overwrite: bool = False) -> None:
    """UsageError for `--resume` with `--overwrite`: the run resumed in place and `--overwrite` did nothing (the
    files depthkit did not write stayed, in a folder then marked complete), so they are refused together, as
    `sfm` and `train` refuse them."""
    if resume and overwrite:
        raise UsageError("--resume and --overwrite: give one of them, not both (--resume continues the run in --out; "
                         "--overwrite replaces a folder that holds files depthkit did not write)")


def execute(spec: RunSpec, folder: RunFolder | None = None, backend: str = "local", jobs: int | str = 1,
            ray_address: str | None = None, on_error: str = "skip", retries: int = 2, progress: bool = True,
            label: str = "run", write_from: str = "workers", frame_timeout: float | None = None) -> RunReport:
    """Run every frame of `spec`; with `folder` (already opened), frames are written into `folder.work`.

    `on_error`: "skip" records a failed frame and goes on, "stop" raises `FrameFailed` at the
    first one. `write_from`: "workers" (they write batch frames into the folder, which must
    then be on a filesystem every worker sees) or "driver" (workers return the files).
    SIGINT/SIGTERM raise `depthkit.signals.Interrupted` after the workers are stopped. `frame_timeout`:
    seconds a frame may run before its worker is replaced and the frame recorded as failed (local backend).
    """
    from depthkit.progress import RunProgress
    from depthkit.runner.local import parse_jobs

    check_options(on_error, write_from)
    jobs = parse_jobs(jobs)
    names = spec.names
    t_start, c_start = time.perf_counter(), time.process_time()
    outcomes: dict[int, FrameOutcome] = {}
    todo: list[int] = []
    root = folder.work if folder is not None else None
    for i, name in enumerate(names):
        resuming = root is not None and folder is not None and folder.mode == "resume"
        skipped = _read_back(spec, root, i, name) if resuming and root is not None else None
        if skipped is not None:
            outcomes[i] = skipped
        else:
            todo.append(i)
    bar = RunProgress(len(names), label, enabled=progress)
    for i in sorted(outcomes):
        bar.step("skipped", names[i])
    worker_out = root if (root is not None and spec.task == "batch" and write_from == "workers") else None
    engine = None
    startup = 0.0
    stopped: FrameOutcome | None = None
    t_run = time.perf_counter()
    try:
        with handle_signals():
            if todo:
                engine = make_backend(spec, worker_out, backend, jobs, ray_address, retries, frames=len(todo),
                                      frame_timeout=frame_timeout)
                startup = engine.startup_seconds
            bar.start()
            t_run = time.perf_counter()
            stream = engine.outcomes(todo) if engine is not None else iter(())
            for out in stream:
                check()
                if root is not None and folder is not None:
                    folder.check_in_place()
                    _store(spec, folder, out)
                outcomes[out.index] = out
                bar.step(out.status, out.name)
                if out.status == "failed" and (on_error == "stop" or out.no_space):
                    stopped = out
                    break
            run_seconds = time.perf_counter() - t_run
            check()
    finally:
        bar.close()
        if engine is not None:
            engine.close()
    report = _report(spec, backend, jobs, engine, outcomes, startup, run_seconds, t_start, c_start)
    if stopped is not None:
        why = "stopped: every later frame would fail too; free some space" if stopped.no_space else \
            "stopped: --on-error stop"
        err = FrameFailed(f"frame {stopped.name} failed at {stopped.stage}: {stopped.reason} ({why})")
        err.report = report  # the frames that ran before the stop, for the run folder's report files
        raise err
    return report


def _report(spec: RunSpec, backend: str, jobs: int, engine: Any, outcomes: dict[int, FrameOutcome], startup: float,
            run_seconds: float, t_start: float, c_start: float) -> RunReport:
    """The `RunReport` of the frames that have an outcome (all of them, unless the run stopped), in dataset order."""
    from depthkit.runner.local import SerialBackend

    ordered = [outcomes[i] for i in sorted(outcomes)]
    ran = [o for o in ordered if o.status != "skipped"]
    execution = {
        "backend": backend,
        "jobs": engine.jobs if engine is not None else jobs,
        "address": getattr(engine, "address", None),
        "wall_seconds": round(time.perf_counter() - t_start, 4),
        "startup_seconds": round(startup, 4),
        "run_seconds": round(run_seconds, 4),
        "frames_per_second": round(len(ran) / run_seconds, 4) if ran and run_seconds > 0 else None,
        "seconds_per_frame": round(sum(o.timings.get("wall", 0.0) for o in ran) / len(ran), 4) if ran else None,
        # the driver's own CPU, plus the workers' (in-process frames are in the driver's already)
        "cpu_seconds": round(time.process_time() - c_start + (0.0 if isinstance(engine, SerialBackend) else
                                                               sum(o.timings.get("cpu", 0.0) for o in ran)), 4),
        "ran": len(ran),
        "skipped": len(ordered) - len(ran),
        "not_run": len(spec.names) - len(ordered),
        "retried": sum(1 for o in ran if o.attempts > 1),
        "worker_restarts": getattr(engine, "restarts", 0),
        "peak_rss_mb": dict(sorted(getattr(engine, "peak_rss_mb", {}).items())),
        "frames": {o.name: {**o.timings, "status": o.status, "attempts": o.attempts, "worker": o.worker}
                   for o in ordered},
    }
    return RunReport(ordered, execution)


def _store(spec: RunSpec, folder: RunFolder, out: FrameOutcome) -> None:
    """Put one finished frame into the run folder (or drop the outdated folder of a frame that failed)."""
    if out.status == "failed":
        folder.remove_frame(frame_dir(spec.task, out.name))
    elif spec.task == "evaluate":
        _write_record(spec, folder.work, out)
    elif spec.task == "batch" and out.files is not None:
        unpack_frame(out.files, folder.work, out.name)
        out.files = None


__all__ = ["RunReport", "execute", "make_backend", "FrameFailed", "Interrupted", "BACKENDS", "ON_ERROR", "Iterator"]
