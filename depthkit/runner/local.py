"""Local backends: in-process (`--jobs 1`) and a pool of worker processes (`--jobs N`).

The pool starts N worker processes (`depthkit.runner.child`: prepared as spawned ones, in a session of
their own, so a Ctrl-C at the terminal reaches the driver only); each builds the plugins once (a model
is loaded once per worker), pins itself to one BLAS/torch thread, ignores SIGINT (the driver stops it)
and runs the frames the driver hands it, one at a time, over its own pipe. The driver
knows which frame each worker holds, so a worker that dies (killed, out of memory, a
native crash) has its frame **re-run** on a fresh worker, up to `retries` times; after that
the frame is recorded as failed at stage "worker" and the run goes on. With `frame_timeout`, a frame
still running after that many seconds has its worker killed and replaced, and is recorded as failed
at stage "timeout" (not re-run: a frame that hangs would hang again); the run goes on.
"""
from __future__ import annotations

import logging
import os
import time
from collections import deque
from collections.abc import Iterator
from pathlib import Path
from typing import Any, cast

from depthkit.errors import DataError, UsageError
from depthkit.runner.spec import RunSpec
from depthkit.runner.worker import FrameOutcome, FrameWorker

#: Seconds a pool worker may take to start (imports + plugin build) before the run fails.
START_TIMEOUT = 300.0


def cpu_count() -> int:
    """Cores this process may use (the affinity mask where the OS gives one)."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover - not Linux
        return os.cpu_count() or 1


def parse_jobs(value: str | int) -> int:
    """`--jobs`: a positive integer or `auto` (the cores available); UsageError otherwise.

    >>> parse_jobs("3"), parse_jobs("auto") >= 1
    (3, True)
    """
    text = str(value).strip().lower()
    if text == "auto":
        return cpu_count()
    from depthkit.numbers import number_hint, parse_number

    n = value if isinstance(value, int) and not isinstance(value, bool) else parse_number(text, whole=True)
    if n is None:
        hint = number_hint(text, True) if isinstance(value, str) else ""
        raise UsageError(f"--jobs: expected a positive whole number or 'auto', got {value!r}{hint}")
    if n < 1:
        raise UsageError(f"--jobs: expected a positive whole number or 'auto', got {value!r}")
    return int(n)


class SerialBackend:
    """Every frame in this process, in order."""

    name = "local"

    def __init__(self, spec: RunSpec, out_dir: Path | None) -> None:
        t0 = time.perf_counter()
        self.worker = FrameWorker(spec, out_dir)
        self.jobs = 1
        self.startup_seconds = time.perf_counter() - t0
        self.peak_rss_mb: dict[str, float] = {}

    def outcomes(self, indices: list[int], max_ahead: int | None = None) -> Iterator[FrameOutcome]:
        for i in indices:
            out = self.worker.process(i)
            self.peak_rss_mb[out.worker] = max(self.peak_rss_mb.get(out.worker, 0.0), out.peak_rss_mb)
            yield out

    def close(self) -> None:
        pass


class _DriverLog(logging.Handler):
    """A pool worker's depthkit log records, sent to the driver as `("log", name, level, message)` (see
    `driver_logging`). `send` is every message this worker sends, under the handler's lock (a stage's thread may
    log while the main thread sends an outcome)."""

    def __init__(self, conn: Any) -> None:
        super().__init__()
        self.conn = conn

    def send(self, message: tuple[Any, ...]) -> None:
        with self.lock:  # type: ignore[union-attr]  # created by Handler.__init__
            self.conn.send(message)

    def emit(self, record: logging.LogRecord) -> None:
        try:
            self.send(("log", record.name, record.levelno, record.getMessage()))
        except Exception:  # noqa: BLE001 - the driver gone or a message that does not pickle: as a lost line
            self.handleError(record)


def driver_logging() -> tuple[int, list[Any]]:
    """What a pool worker needs to log as the driver does: the level of the `depthkit` logger and the `warnings`
    filters. A worker logged to its own stderr through Python's last-resort handler: `-q` did not quieten its
    warnings, they lacked the "depthkit: " prefix, and `-v` showed none of its INFO lines (with `--jobs 1`, all
    as asked)."""
    import warnings

    # each filter's category by name: a caller's own class (a notebook's __main__.MyWarning) does not unpickle in
    # the worker, and its pool died while starting ("a worker process died while starting")
    sent = [(action, message, (category.__module__, category.__qualname__) if isinstance(category, type)
             else ("__main__", ""), module, lineno) for action, message, category, module, lineno in warnings.filters]
    return logging.getLogger("depthkit").getEffectiveLevel(), sent


def log_as_driver(logs: tuple[int, list[Any]], handler: logging.Handler) -> None:
    """This worker process's depthkit records to `handler` only, at the driver's level and with its warnings filters
    (`driver_logging`: `logs`)."""
    import warnings

    warnings.resetwarnings()
    cast("list[Any]", warnings.filters).extend(_filters(logs[1]))  # the driver's, in its order
    log = logging.getLogger("depthkit")
    log.setLevel(logs[0])
    if handler not in log.handlers:
        log.addHandler(handler)
    log.propagate = False


def _filters(sent: list[Any]) -> list[tuple[Any, ...]]:
    """The driver's `warnings` filters (`driver_logging`) whose category this process can import; one on a class of
    the driver's `__main__` (not this process's) is left out."""
    import importlib

    out = []
    for action, message, (module_name, qualname), module, lineno in sent:
        if module_name == "__main__":
            continue
        try:
            category: Any = importlib.import_module(module_name)
            for part in qualname.split("."):
                category = getattr(category, part)
        except (ImportError, AttributeError):
            continue
        out.append((action, message, category, module, lineno))
    return out


def _pool_main(conn: Any, spec: RunSpec, out_dir: Path | None, logs: tuple[int, list[Any]] | None = None) -> None:
    """A pool worker: build once, then run each index received until None or EOF; its depthkit log records go to
    the driver (`driver_logging`: `logs`)."""
    import signal

    from depthkit.runner.child import die_with_parent

    signal.signal(signal.SIGINT, signal.SIG_IGN)
    die_with_parent(signal.SIGKILL)
    channel = _DriverLog(conn)
    if logs is not None:
        log_as_driver(logs, channel)
    try:
        worker = FrameWorker(spec, out_dir)
    except BaseException as err:  # noqa: BLE001 - reported to the driver in one line
        from depthkit.runner.worker import one_line

        channel.send(("error", one_line(err)))
        return
    channel.send(("ready", worker.startup_seconds))
    while True:
        try:
            index = conn.recv()
        except (EOFError, OSError):
            return
        if index is None:
            return
        channel.send(("outcome", worker.process(index)))


def _relay(message: Any) -> bool:
    """Log a worker's `("log", name, level, message)` in the driver (its handlers, its level); False for any
    other message."""
    if not (isinstance(message, tuple) and len(message) == 4 and message[0] == "log"):
        return False
    logging.getLogger(message[1]).log(message[2], "%s", message[3])
    return True


class _Proc:
    def __init__(self, spec: RunSpec, out_dir: Path | None) -> None:
        from depthkit.runner.child import ChildProcess

        # a session of its own; it logs through the driver
        self.process = ChildProcess("depthkit.runner.local:_pool_main", spec, out_dir, driver_logging())
        self.conn = self.process.conn
        self.index: int | None = None
        self.attempt = 0
        self.ready = False
        self.since = 0.0  # when the frame it holds was handed to it (time.monotonic)


def too_many_files(err: OSError, jobs: int) -> str | None:
    """The one line for starting `jobs` workers past the open-file limit (EMFILE/ENFILE: "Too many open files",
    naming nothing), else None."""
    import errno
    import resource

    if err.errno not in (errno.EMFILE, errno.ENFILE):
        return None
    soft = resource.getrlimit(resource.RLIMIT_NOFILE)[0]
    limit = f" (this process may hold {soft}: ulimit -n)" if err.errno == errno.EMFILE else " (the system's limit)"
    return f"--jobs {jobs}: cannot start the worker processes: too many open files{limit}; give fewer --jobs or " \
           f"raise the limit"


class PoolBackend:
    """N local worker processes (`depthkit.runner.child`), frames handed out one at a time."""

    name = "local"

    def __init__(self, spec: RunSpec, out_dir: Path | None, jobs: int, retries: int = 2,
                 frame_timeout: float | None = None) -> None:
        self.spec, self.out_dir, self.jobs, self.retries = spec, out_dir, jobs, retries
        self.frame_timeout = frame_timeout
        self.peak_rss_mb: dict[str, float] = {}
        self.restarts = 0
        t0 = time.perf_counter()
        self.procs: list[_Proc] = []
        try:
            for _ in range(jobs):
                self.procs.append(_Proc(spec, out_dir))
            for p in self.procs:
                self._wait_ready(p)
        except BaseException as err:
            self.close()
            if isinstance(err, OSError) and (why := too_many_files(err, jobs)):
                raise DataError(why) from None
            raise
        self.startup_seconds = time.perf_counter() - t0

    def _wait_ready(self, p: _Proc) -> None:
        deadline = time.monotonic() + START_TIMEOUT
        msg: Any = None
        while msg is None or _relay(msg):  # its log lines while it builds the plugins, then ready or error
            if not p.conn.poll(max(0.0, deadline - time.monotonic())):
                raise UsageError(f"--jobs: a worker did not start within {START_TIMEOUT:.0f} s")
            try:
                msg = p.conn.recv()
            except (EOFError, OSError):
                raise UsageError(f"--jobs: a worker process died while starting (exit code "
                                 f"{p.process.exitcode})") from None
        if msg[0] == "error":
            raise UsageError(msg[1])
        p.ready = True

    def outcomes(self, indices: list[int], max_ahead: int | None = None) -> Iterator[FrameOutcome]:
        from multiprocessing.connection import wait

        queue: deque[tuple[int, int]] = deque((i, 1) for i in indices)  # (index, attempt)
        order = {i: k for k, i in enumerate(indices)}
        unfinished = set(indices)
        limit = max_ahead or len(indices)
        while unfinished:
            low = min(order[i] for i in unfinished)
            for p in self.procs:
                if p.index is None and queue and order[queue[0][0]] < low + limit:
                    p.index, p.attempt = queue.popleft()
                    p.since = time.monotonic()
                    p.conn.send(p.index)
            busy = [p for p in self.procs if p.index is not None]
            ready = wait([p.conn for p in busy] + [p.process.sentinel for p in busy], timeout=self._wait_for(busy))
            for p in busy:
                if p.conn not in ready and p.process.sentinel not in ready and self._overdue(p):
                    unfinished.discard(p.index)
                    yield self._stop_overdue(p)
                    continue
                if p.conn in ready and p.conn.poll():
                    try:
                        message = p.conn.recv()
                    except (EOFError, OSError):
                        message = ("dead", None)
                    if _relay(message):  # a log line: the frame goes on (unless it is past --frame-timeout)
                        if self._overdue(p):
                            unfinished.discard(p.index)
                            yield self._stop_overdue(p)
                        continue
                    kind, out = message
                    if kind == "outcome":
                        out.attempts = p.attempt
                        p.index = None
                        unfinished.discard(out.index)
                        self.peak_rss_mb[out.worker] = max(self.peak_rss_mb.get(out.worker, 0.0), out.peak_rss_mb)
                        yield out
                        continue
                if p.index is not None and (p.process.sentinel in ready or not p.process.is_alive()):
                    p.process.join(timeout=5)
                    if p.process.is_alive():
                        continue
                    index, attempt, code = p.index, p.attempt, p.process.exitcode
                    self._replace(p)
                    if attempt <= self.retries:
                        queue.appendleft((index, attempt + 1))
                    else:
                        unfinished.discard(index)
                        yield FrameOutcome(index=index, name=self.spec.dataset.names[index], status="failed",
                                           stage="worker", reason=f"the worker process died (exit code {code}) "
                                           f"on {attempt} attempt(s)", attempts=attempt)

    def _wait_for(self, busy: list[_Proc]) -> float | None:
        """Seconds until the first busy worker's frame passes `frame_timeout` (None: no limit)."""
        if self.frame_timeout is None or not busy:
            return None
        return max(0.0, min(p.since for p in busy) + self.frame_timeout - time.monotonic())

    def _overdue(self, p: _Proc) -> bool:
        return self.frame_timeout is not None and time.monotonic() - p.since >= self.frame_timeout

    def _stop_overdue(self, p: _Proc) -> FrameOutcome:
        """Kill the worker whose frame passed `frame_timeout`, start a fresh one; the frame's failed outcome."""
        index, attempt = p.index, p.attempt
        assert index is not None
        p.process.kill()
        p.process.join(timeout=5)
        self._replace(p)
        return FrameOutcome(index=index, name=self.spec.dataset.names[index], status="failed", stage="timeout",
                            reason=f"still running after --frame-timeout {self.frame_timeout:g} s: its worker "
                                   f"was stopped and replaced", attempts=attempt)

    def _replace(self, p: _Proc) -> None:
        """Start a fresh worker in place of a dead one."""
        self.restarts += 1
        p.process.close()
        fresh = _Proc(self.spec, self.out_dir)
        self._wait_ready(fresh)
        self.procs[self.procs.index(p)] = fresh

    def close(self) -> None:
        """Stop every worker (politely first, then SIGTERM, then SIGKILL)."""
        for p in self.procs:
            try:
                if p.index is None and p.process.is_alive():
                    p.conn.send(None)
            except (OSError, ValueError):
                pass
        deadline = time.monotonic() + 2.0
        for p in self.procs:
            if p.index is not None and p.process.is_alive():
                p.process.terminate()
        for p in self.procs:
            p.process.join(timeout=max(0.0, deadline - time.monotonic()))
            if p.process.is_alive():
                p.process.terminate()
                p.process.join(timeout=2.0)
            if p.process.is_alive():
                p.process.kill()
                p.process.join(timeout=2.0)
            p.process.close()
