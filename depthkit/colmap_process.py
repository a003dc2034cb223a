"""Run one pycolmap phase of `depthkit sfm` in a child process, so that COLMAP cannot take depthkit down with it.

COLMAP ends the whole process when one of its checks fails (glog's `CHECK`, e.g. a database write on a
full disk): SIGABRT and a native stack trace on stderr, past any Python handler. In a child (a fresh
interpreter, `python -m depthkit.colmap_process`) that becomes `ColmapStopped`, one line with COLMAP's own
reason; the child's stdout/stderr go to a log file unless the user asked for COLMAP's log. Progress comes
back over a pipe. The child has its own session, so a Ctrl-C at the terminal reaches depthkit only;
depthkit's Ctrl-C or SIGTERM stops the child and is raised as usual.

    run_phase("match", {"database": "OUT/database.db", "matcher": "exhaustive", "threads": 2}, say=print)
"""
from __future__ import annotations

import contextlib
import json
import os
import signal
import sys
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

from depthkit.errors import DepthkitError
from depthkit.io.jsonio import dumps

#: Seconds a stopped child gets to end after SIGTERM before SIGKILL.
STOP_GRACE = 5.0


class ColmapStopped(DepthkitError):
    """COLMAP ended its process during a phase (exit code 1); `log` holds the child's last lines, `reason` the
    line that says why (or the signal)."""

    exit_code = 1

    def __init__(self, message: str, log: str = "", reason: str = "") -> None:
        super().__init__(message)
        self.log = log
        self.reason = reason


def run_phase(phase: str, job: dict[str, Any], say: Callable[[str], None], colmap_log: bool = False) -> None:
    """Run `phase` ("extract", "match" or "map", see `PHASES`) with `job` in a child; raise what it raised.

    The child (`python -m depthkit.colmap_process`) gets the job as JSON on stdin and answers with JSON lines
    on a pipe of its own. It runs in its own session, so a Ctrl-C at the terminal reaches only depthkit, which
    then stops it; it also ends with depthkit (PR_SET_PDEATHSIG) if depthkit is killed.
    """
    import subprocess

    fd, log_path = tempfile.mkstemp(prefix=f"depthkit-sfm-{phase}.", suffix=".log")  # the system's temp, not OUT
    os.close(fd)
    read_end, write_end = os.pipe()
    request = {"phase": phase, "job": job, "answers": write_end, "log": None if colmap_log else log_path}
    error: list[Any] | None = None
    finished = False
    proc: Any = None
    try:
        proc = subprocess.Popen([sys.executable, "-m", "depthkit.colmap_process"], stdin=subprocess.PIPE,
                                pass_fds=(write_end,), start_new_session=True)
        os.close(write_end)
        write_end = -1
        assert proc.stdin is not None
        proc.stdin.write(dumps(request, indent=None).encode())
        proc.stdin.close()
        with os.fdopen(read_end, "rb") as answers:
            read_end = -1
            for raw in answers:  # a signal handler's exception (depthkit.signals) interrupts the read
                kind, value = json.loads(raw)
                if kind == "say":
                    say(value)
                elif kind == "error":
                    error = value
                elif kind == "done":
                    finished = True
        proc.wait()
    except BaseException:  # Ctrl-C / SIGTERM: stop COLMAP too, then let the signal unwind as everywhere else
        if proc is not None:
            _stop(proc)
        _remove(log_path)
        raise
    finally:
        for end in (read_end, write_end):
            if end >= 0:
                os.close(end)
    log = _tail(log_path)
    _remove(log_path)
    if error is not None:
        name, text, errno_ = error
        if errno_ is not None:
            raise OSError(errno_, text)
        raise RuntimeError(f"{name}: {text}" if name != "RuntimeError" else text)
    if not finished or proc.returncode != 0:
        code = proc.returncode
        how = f"signal {signal.Signals(-code).name}" if code is not None and code < 0 else f"exit code {code}"
        reason = _reason(log)
        raise ColmapStopped(f"sfm: COLMAP ended its process in phase {phase} ({how}" +
                            (f": {reason}" if reason else "") + ")", log, reason or how)


def _stop(proc: Any) -> None:
    with contextlib.suppress(Exception):
        if proc.poll() is None:
            proc.terminate()
            try:
                proc.wait(STOP_GRACE)
            except Exception:  # noqa: BLE001 - a timeout: make sure it ends
                proc.kill()
        proc.wait()


def _tail(path: str, limit: int = 20000) -> str:
    try:
        with open(path, "rb") as fh:
            fh.seek(0, os.SEEK_END)
            fh.seek(max(0, fh.tell() - limit))
            return fh.read().decode("utf-8", "replace")
    except OSError:
        return ""


def _remove(path: str) -> None:
    with contextlib.suppress(OSError):
        os.unlink(path)


def _reason(log: str) -> str:
    """COLMAP's fatal line (glog "F… file.cc:N] Check failed: …"), else the last line that is not a stack frame."""
    lines = [ln.strip() for ln in log.splitlines() if ln.strip()]
    for ln in lines:
        if ln[:1] == "F" and "] " in ln and ln[1:5].isdigit():
            return ln.split("] ", 1)[1][:200]
    for ln in lines:  # a C++ exception nobody caught: "what():  [database_sqlite.cc:1737] SQLite error: …"
        if ln.startswith("what():"):
            text = ln[len("what():"):].strip()
            return (text.split("] ", 1)[1] if text.startswith("[") and "] " in text else text)[:200]
    rest = [ln for ln in lines if not ln.startswith(("@", "***", "PC:", "terminate called"))]
    return rest[-1][:200] if rest else ""


# -- the child ------------------------------------------------------------------------------------------
def _child_main() -> None:
    """`python -m depthkit.colmap_process`: read the request from stdin, run the phase, answer on its pipe."""
    request = json.loads(sys.stdin.buffer.read())
    answers = os.fdopen(request["answers"], "w", buffering=1)
    from depthkit.runner.child import die_with_parent

    die_with_parent(signal.SIGTERM)  # COLMAP ends with depthkit

    def send(kind: str, value: Any) -> None:
        answers.write(dumps([kind, value], indent=None) + "\n")

    log_path = request["log"]
    if log_path is not None:
        fd = os.open(log_path, os.O_WRONLY | os.O_APPEND)
        os.dup2(fd, 1)
        os.dup2(fd, 2)
        os.close(fd)
    try:
        import pycolmap

        pycolmap.logging.minloglevel = 0 if log_path is None else 1  # warnings and errors land in the log
        PHASES[request["phase"]](pycolmap, request["job"], lambda text: send("say", text))
        send("done", None)
    except BaseException as err:  # noqa: BLE001 - handed to the parent
        send("error", [type(err).__name__, str(err), getattr(err, "errno", None)])
    finally:
        answers.close()


def _extract(pycolmap: Any, job: dict[str, Any], say: Callable[[str], None]) -> None:
    import time

    reader = pycolmap.ImageReaderOptions()
    if job.get("camera_model"):
        reader.camera_model = job["camera_model"]
        if job.get("camera_params"):
            reader.camera_params = job["camera_params"]
    options = pycolmap.FeatureExtractionOptions()
    options.num_threads = job["threads"]
    options.sift.domain_size_pooling = True  # DSP-SIFT, COLMAP's quality option (depthkit.sfm's docstring)
    single = job["single_camera"]
    mode = pycolmap.CameraMode.SINGLE if single else pycolmap.CameraMode.AUTO
    names = list(job["names"])
    t0 = time.perf_counter()
    step = job["chunk"] if single else len(names)  # AUTO: one call, one camera per image size
    for i in range(0, len(names), step):
        pycolmap.extract_features(job["database"], job["images"], image_names=names[i:i + step], camera_mode=mode,
                                  reader_options=reader, extraction_options=options, device=pycolmap.Device.cpu)
        if i == 0 and single:
            reader.existing_camera_id = 1  # later chunks share the first chunk's camera
        say(f"extract {min(i + step, len(names))}/{len(names)} images ({time.perf_counter() - t0:.1f} s)")


def _match(pycolmap: Any, job: dict[str, Any], say: Callable[[str], None]) -> None:
    options = pycolmap.FeatureMatchingOptions()
    options.num_threads = job["threads"]
    options.guided_matching = True  # a second, epipolar-guided pass (COLMAP's quality option)
    verification = pycolmap.TwoViewGeometryOptions()
    # seeded; on a given database matching is reproducible on any number of threads (what changed from run to run was
    # the image ids of a multi-threaded extraction: `depthkit.sfm.EXTRACT_THREADS`)
    verification.ransac.random_seed = 0
    if job["matcher"] == "sequential":
        pairing = pycolmap.SequentialPairingOptions()
        pairing.overlap = 10
        pairing.quadratic_overlap = True
        pairing.loop_detection = False  # needs a vocabulary tree file
        pycolmap.match_sequential(job["database"], matching_options=options, pairing_options=pairing,
                                  verification_options=verification, device=pycolmap.Device.cpu)
    else:
        pycolmap.match_exhaustive(job["database"], matching_options=options, verification_options=verification,
                                  device=pycolmap.Device.cpu)


def _map(pycolmap: Any, job: dict[str, Any], say: Callable[[str], None]) -> None:
    """Incremental mapping; COLMAP writes each model it finds to `job["models"]/<index>/` (binary)."""
    import time

    options = pycolmap.IncrementalPipelineOptions()
    options.random_seed = 0
    options.mapper.random_seed = 0
    options.num_threads = job["threads"]
    options.min_model_size = max(2, min(10, job["n_images"] // 2))
    if job.get("fixed_camera"):  # known intrinsics stay as given
        options.ba_refine_focal_length = False
        options.ba_refine_principal_point = False
        options.ba_refine_extra_params = False
        # COLMAP rejects a camera whose distortion parameters exceed max_extra_param (1.0) as diverged; a given
        # calibration is not estimated, so it must not be judged so (TUM fr1's k3 is 1.16)
        bound = job["max_extra_param"]
        options.max_extra_param = options.mapper.max_extra_param = options.triangulation.max_extra_param = bound
    count = [2]
    t0 = time.perf_counter()

    def next_image() -> None:
        count[0] += 1
        if count[0] % 5 == 0:
            say(f"map: {count[0]} images registered ({time.perf_counter() - t0:.1f} s)")

    models = pycolmap.incremental_mapping(job["database"], job["images"], job["models"], options,
                                          next_image_callback=next_image)
    for index, model in (models or {}).items():  # written again here: what the parent reads is what was found
        target = Path(job["models"]) / str(index)
        target.mkdir(parents=True, exist_ok=True)
        model.write(str(target))


PHASES: dict[str, Callable[[Any, dict[str, Any], Callable[[str], None]], None]] = {
    "extract": _extract, "match": _match, "map": _map}


if __name__ == "__main__":  # the child process of `run_phase`
    _child_main()
