"""`FrameWorker`: runs one spec's frames in one process, with plugins built once.

A worker is created once per process (the driver itself for `--jobs 1`, each pool
process, each Ray worker process); `process(index)` loads frame `index`, runs the
pipeline stage by stage, does the spec's task and returns a small `FrameOutcome`.
A frame that fails in code becomes a failed outcome (stage + one-line reason), never an
exception; only a dying process loses a frame (the backends retry those).
"""
from __future__ import annotations

import contextlib
import os
import socket
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from depthkit.errors import NoSpaceError
from depthkit.io.manifest import input_entries
from depthkit.runner.spec import RunSpec

#: Thread-count variables set to 1 in every worker (parallelism is across frames, never inside one).
THREAD_VARS = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMEXPR_NUM_THREADS",
               "VECLIB_MAXIMUM_THREADS")
#: Hidden folder inside the output folder where frames are assembled before their atomic rename.
WORK_DIR = ".depthkit-work"


def pin_threads() -> None:
    """One BLAS/OpenMP/torch/OpenCV thread in this process (results then do not depend on --jobs)."""
    for var in THREAD_VARS:
        os.environ[var] = "1"
    torch = sys.modules.get("torch")
    if torch is not None and torch.get_num_threads() != 1:
        torch.set_num_threads(1)
    cv2 = sys.modules.get("cv2")
    if cv2 is not None and cv2.getNumThreads() != 1:
        cv2.setNumThreads(1)


def peak_rss_mb() -> float:
    """Peak resident memory of this process (MiB): VmHWM, which (unlike ru_maxrss) does not inherit the
    parent's memory across fork+exec, so a worker's figure is its own."""
    try:
        with open("/proc/self/status") as fh:
            for line in fh:
                if line.startswith("VmHWM:"):
                    return int(line.split()[1]) / 1024.0
    except OSError:  # pragma: no cover - not Linux
        pass
    import resource

    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def worker_id() -> str:
    return f"{socket.gethostname()}:{os.getpid()}"


def one_line(err: BaseException) -> str:
    """An exception as one short line (a depthkit error's own message, its lines joined; else `Type: message`).

    A depthkit error's message was cut at its first newline: a frame file whose name holds one left failures.csv
    the path up to it ("/data/rgb/a"), without the cause."""
    from depthkit.errors import DepthkitError, cause_line

    if isinstance(err, DepthkitError):
        text = " ".join(line.strip() for line in str(err).splitlines() if line.strip())
    else:
        text = cause_line(err)
    return text if len(text) <= 300 else text[:297] + "..."


@dataclass
class FrameOutcome:
    """What a worker hands back for one frame.

    `status`: "done", "failed" or "skipped" (set by the driver for resumed frames);
    `stage`/`reason`: where and why a frame failed; `record`: the per-frame row (evaluate:
    metrics, pooled sums and error quantiles; batch: the row of per_frame.csv); `timings`:
    per-stage, total wall and CPU seconds; `files`: the frame folder as bytes when the driver
    writes outputs; `result`: the collected fields for `iter_frames`.
    """

    index: int
    name: str
    status: str = "done"
    stage: str = ""
    reason: str = ""
    record: dict[str, Any] | None = None
    timings: dict[str, Any] = field(default_factory=dict)
    worker: str = ""
    peak_rss_mb: float = 0.0
    files: dict[str, bytes] | None = None
    result: Any = None
    attempts: int = 1
    #: the frame failed because the output's file system is full: every later frame would fail too
    no_space: bool = False
    #: the frame's input files as they were when it started (`input_entries`), for its manifest: stat'ed after
    #: the run, a file edited while the frame ran was recorded as the new one, and `--resume` kept the old result
    inputs: dict[str, Any] | None = None


class FrameWorker:
    """Holds one spec's dataset and built plugins; `process(i)` runs frame i.

    `out_dir`: the folder batch frames are committed into (None: the driver writes them,
    so each outcome carries the frame folder's files).
    """

    def __init__(self, spec: RunSpec, out_dir: str | Path | None = None) -> None:
        from depthkit import kernels
        from depthkit.pipeline import Pipeline
        from depthkit.registry import load_plugins

        pin_threads()
        if len(spec.dataset.names) > 1:
            kernels.use_compiled(True)  # many frames: loading the compiled kernels once pays (same bits)
        t0 = time.perf_counter()
        self.spec = spec
        self.out_dir = Path(out_dir) if out_dir is not None else None
        load_plugins(warn=False)  # the driver has said which plugin modules failed to import: not once per worker
        from depthkit.noise import hush_real_input_note

        hush_real_input_note(spec.sampling)  # the driver says it (make_backend): not once per worker
        self.pipeline = Pipeline.from_data(spec.pipeline, source="<run>")
        self.plugins = self.pipeline.build(spec.available)
        for plugin in self.plugins:  # lazy imports (Open3D, torch, a model) now, not in the first frame
            # only an optimisation: the same error surfaces in the frame, where it is recorded like any
            # failure (a bad checkpoint, a missing module)
            with contextlib.suppress(Exception):
                plugin.warm_up()
        kernels.warm_up()  # loads them only where use_compiled(True) switched this process to them
        pin_threads()
        self.startup_seconds = time.perf_counter() - t0
        self.id = worker_id()
        self._frame_dir: Path | None = None  # where the batch frame in progress is assembled

    def process(self, index: int) -> FrameOutcome:
        """Run frame `index` of the spec's dataset; failures come back as a failed outcome."""
        pin_threads()
        t0, c0 = time.perf_counter(), time.process_time()
        name = self.spec.dataset.names[index]
        out = FrameOutcome(index=index, name=name, worker=self.id)
        stage = "load"
        try:
            with contextlib.ExitStack() as stack:
                if self.spec.task == "batch":
                    from depthkit.runner.folder import assembling

                    self._frame_dir = stack.enter_context(assembling(self.out_dir, name))
                out.inputs = input_entries(self.spec.frame_inputs(index))  # before a byte of them is read
                frame = self.spec.dataset[index].to_frame(**self.spec.sampling)
                for plugin in self.plugins:
                    stage = plugin.qualified_name()
                    self.pipeline.run(frame, [plugin])
                    if self.spec.task == "batch":  # too many meshes to write: refused before the later stages
                        from depthkit.io.outputs import check_object_count

                        check_object_count(frame, self.spec.meshes, self.spec.simplify)
                stage = self.spec.task
                self._finish(frame, out)
        except MemoryError:
            out.status, out.stage, out.reason = "failed", stage, "out of memory"
        except Exception as err:  # a frame's failure in code: recorded, the run goes on
            from depthkit.signals import check

            check()  # an import cut by Ctrl-C shows up as an ImportError: that is the signal, not the frame
            out.status, out.stage, out.reason = "failed", stage, one_line(err)
            out.record, out.files, out.result = None, None, None
            out.no_space = isinstance(err, NoSpaceError)
        wall, cpu = time.perf_counter() - t0, time.process_time() - c0
        out.timings.update({"wall": round(wall, 4), "cpu": round(cpu, 4)})
        out.peak_rss_mb = round(peak_rss_mb(), 1)
        return out

    # -- the three tasks --------------------------------------------------------
    def _finish(self, frame: Any, out: FrameOutcome) -> None:
        from depthkit.io.outputs import split_timings

        found = split_timings(frame.log)[1]
        out.timings["stages"] = found.pop("seconds", {})
        out.timings.update(found)
        if self.spec.task == "evaluate":
            from depthkit.evaluation import frame_record

            out.record = frame_record(frame, keep_errors=self.spec.keep_errors)
            if self.spec.save_images:
                from depthkit.io.exports import evaluation_images

                outputs = self.spec.outputs
                out.files, out.record["images"] = evaluation_images(frame, outputs.get("depth_png_scale"),
                                                                    outputs.get("color_max"))
        elif self.spec.task == "batch":
            out.record, out.files = self._write_batch_frame(frame, out)
        else:
            from depthkit.runner.collect import collect_fields

            out.result = collect_fields(frame, self.spec.collect)

    def _write_batch_frame(self, frame: Any, out: FrameOutcome) -> tuple[dict[str, Any], dict[str, bytes] | None]:
        from depthkit.runner.folder import assemble_frame, commit_frame, pack_folder

        folder = self._frame_dir
        assert folder is not None  # set by the batch frame's `assembling` block
        row = assemble_frame(frame, folder, self.spec, out.inputs or {})
        if self.out_dir is None:
            return row, pack_folder(folder)
        commit_frame(folder, self.out_dir / out.name)
        return row, None
