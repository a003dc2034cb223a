"""`--backend ray`: frames as Ray tasks on a local or remote Ray cluster.

Each frame is one task (`num_cpus=1`, `max_retries` for a worker process that dies).
Ray reuses its worker processes, and each process keeps one `FrameWorker` for the run
(keyed by a run token), so plugins are built once per worker process, as in the local pool.
A frame that fails in code comes back as a failed outcome (never retried); a task that
still dies after its retries is recorded as failed at stage "worker". A worker's depthkit log lines (a
sampler's warning, a stage's INFO) come back with each task's result and are logged in the driver, at the
driver's level and with its warnings filters, as the local pool's are (Ray's own stderr forwarding stays off).

`address=None` starts a local Ray (all cores, or `num_cpus`); an address (`HOST:PORT` of a
running cluster's head, `ray://HOST:PORT`, or `auto`) is probed first (`probe_address`: an HTTP/2
greeting, then Ray's own GCS client in a child process killed at the deadline; at most
`CONNECT_TIMEOUT` seconds in all), so an address where no Ray GCS answers, whether nothing listens
there or another server does, fails in one line instead of hanging. The runner probes before it
writes anything to `--out` (`depthkit.runner.run.check_backend`). Without an address, a `RAY_ADDRESS` in the
environment (where `ray.init()` would connect) is that address, probed and named as such in messages.
If Ray is already initialised in this process (tests, notebooks), that session is used and
left running.
"""
from __future__ import annotations

import contextlib
import logging
import os
import re
import socket
import sys
import time
import uuid
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from depthkit.errors import DataError, UsageError
from depthkit.runner.local import driver_logging, log_as_driver
from depthkit.runner.spec import RunSpec
from depthkit.runner.worker import THREAD_VARS, FrameOutcome, FrameWorker

#: Seconds the probe of `--ray-address` may take in all before it gives up (the README's promise).
CONNECT_TIMEOUT = 10.0
#: Seconds a server has to answer the HTTP/2 greeting (a Ray GCS answers within milliseconds).
HANDSHAKE_TIMEOUT = 4.0
#: The HTTP/2 client connection preface and an empty SETTINGS frame (RFC 9113, section 3.4).
_H2_PREFACE = b"PRI * HTTP/2.0\r\n\r\nSM\r\n\r\n" + b"\x00\x00\x00\x04\x00\x00\x00\x00\x00"
#: Run in a child process by `gcs_answers`: Ray's GCS client asks the GCS for its session name.
_GCS_CHECK = """
import sys
address, timeout = sys.argv[1], float(sys.argv[2])
try:
    from ray._private.services import canonicalize_bootstrap_address
    from ray._raylet import GcsClient
    if address == "auto":
        address = canonicalize_bootstrap_address("auto")
        if not address:
            print("no running Ray cluster found on this machine")
            sys.exit(1)
    GcsClient(address=address).internal_kv_get(b"session_name", b"session", timeout=timeout)
except Exception as err:
    text = str(err).strip()
    print(f"the Ray GCS client failed: {type(err).__name__}: {text.splitlines()[0][:120] if text else ''}")
    sys.exit(1)
print("ray-gcs-ok")
"""
INSTALL_HINT = "--backend ray needs Ray: pip install 'depthkit[ray]' (or: pip install 'ray>=2.9')"

_WORKERS: dict[str, FrameWorker] = {}
_PROBED: set[str] = set()


def import_ray() -> Any:
    try:
        import ray
    except ImportError:
        raise UsageError(INSTALL_HINT) from None
    except Exception as err:  # an installed Ray that breaks on import (a half-upgraded install, a bad plugin)
        from depthkit.errors import cause_line

        raise UsageError(f"--backend ray: Ray is installed but fails to import ({cause_line(err)[:160]}); "
                         f"reinstall it: pip install --force-reinstall 'ray>=2.9'") from None
    return ray


def env_address() -> str | None:
    """The `RAY_ADDRESS` of the environment, or None when it is unset or blank.

    `ray.init()` without an address connects there, so depthkit treats it as the address of a running
    cluster when `--ray-address` is not given: probed first (`probe_address`), and no local Ray is started.
    """
    text = os.environ.get("RAY_ADDRESS", "").strip()
    return text or None


def shown_address(address: str, given: str | None) -> str:
    """How an address is named in a message: the option, or the environment variable it came from."""
    return f"--ray-address {address}" if given else f"RAY_ADDRESS={address} (the environment's Ray address)"


#: A depthkit log record as a Ray task returns it to the driver: (logger name, level, message).
LogLine = tuple[str, int, str]


class _KeptLog(logging.Handler):
    """A Ray worker's depthkit log records of the task in progress, kept to go back to the driver with its result
    (Ray's own forwarding of a worker's stderr is off: `log_to_driver=False`)."""

    def __init__(self) -> None:
        super().__init__()
        self.lines: list[LogLine] = []

    def emit(self, record: logging.LogRecord) -> None:
        try:
            self.lines.append((record.name, record.levelno, record.getMessage()))
        except Exception:  # noqa: BLE001 - a message that does not format: as a lost line
            self.handleError(record)

    def take(self) -> list[LogLine]:
        lines, self.lines = self.lines, []
        return lines


_KEPT = _KeptLog()


def _worker(token: str, box: list, out_dir: str | None) -> FrameWorker:
    worker = _WORKERS.get(token)
    if worker is None:
        import ray

        _WORKERS.clear()  # one run at a time per worker process
        spec, logs = ray.get(box[0])
        log_as_driver(logs, _KEPT)
        worker = FrameWorker(spec, out_dir)
        _WORKERS[token] = worker
    return worker


def _warm(token: str, box: list, out_dir: str | None) -> tuple[float, list[LogLine]]:
    """Build this worker process's `FrameWorker`: its startup seconds and the log lines of building it."""
    _KEPT.take()
    try:
        return _worker(token, box, out_dir).startup_seconds, _KEPT.take()
    except BaseException:
        _KEPT.take()
        raise


def _run(token: str, box: list, out_dir: str | None, index: int) -> tuple[FrameOutcome, list[LogLine]]:
    """Frame `index`'s outcome and the depthkit log lines it logged, for the driver to emit."""
    _KEPT.take()  # a line of an earlier task that died before it returned is not this frame's
    out = _worker(token, box, out_dir).process(index)
    return out, _KEPT.take()


def _emit(lines: list[LogLine]) -> None:
    """Log a Ray worker's depthkit lines in the driver (its handlers, its level)."""
    for name, level, message in lines:
        logging.getLogger(name).log(level, "%s", message)


def parse_address(address: str, shown: str | None = None) -> tuple[str, str, int]:
    """`(scheme, host, port)` of `HOST:PORT` or `ray://HOST:PORT` (scheme "" or "ray"); UsageError otherwise
    (`shown`: how the address is named, default `--ray-address ADDRESS`)."""
    scheme, _, text = address.rpartition("://")
    host, sep, port = text.rpartition(":")
    host = host.strip("[]")
    try:
        host.encode("idna")  # a host name label over 63 characters, or an empty one ("a..b"), is no host
        named = True
    except UnicodeError:
        named = False
    if (scheme not in ("", "ray") or not sep or not (port.isascii() and port.isdigit()) or not host or not named
            or not 0 < int(port) < 65536):
        raise UsageError(f"{shown or f'--ray-address {address}'}: expected HOST:PORT, ray://HOST:PORT or auto")
    return scheme, host, int(port)


def http2_greeting(host: str, port: int, timeout: float) -> str | None:
    """None when the server at `host:port` answers an HTTP/2 connection preface with its SETTINGS frame
    (as every gRPC server, and so Ray's GCS, does at once); else why not, in a few words."""
    deadline = time.monotonic() + timeout
    head = b""
    try:
        with socket.create_connection((host, port), timeout=timeout) as sock:
            sock.sendall(_H2_PREFACE)
            while len(head) < 9:
                left = deadline - time.monotonic()
                if left <= 0:
                    raise TimeoutError
                sock.settimeout(left)
                chunk = sock.recv(9 - len(head))
                if not chunk:
                    return "it closed the connection at once"
                head += chunk
    except OSError as err:
        if isinstance(err, TimeoutError):
            return f"nothing answered there within {timeout:.0f} s" if not head else "it stopped answering"
        return err.strerror or type(err).__name__
    if head[3] == 0x04 and head[4] & 0x01 == 0 and head[5:9] == b"\0\0\0\0":
        return None
    if head[:5] == b"HTTP/" or head[:1] == b"<":
        return "it answers in HTTP/1, as a web server does, not as a Ray GCS"
    return "it does not speak HTTP/2, as a Ray GCS (a gRPC server) does"


def gcs_answers(address: str, timeout: float) -> str | None:
    """None when Ray's own GCS client gets an answer from `address` (or, for "auto", the cluster Ray finds)
    within `timeout` s; else why not. Runs in a child process, killed at the deadline (Ray's client
    retries for minutes against a server that is not a GCS)."""
    import subprocess
    import sys

    env = {**os.environ, "RAY_BACKEND_LOG_LEVEL": "fatal"}
    try:
        done = subprocess.run([sys.executable, "-c", _GCS_CHECK, address, f"{max(0.5, timeout - 1.0):.1f}"],
                              capture_output=True, timeout=timeout, env=env, stdin=subprocess.DEVNULL)
    except subprocess.TimeoutExpired:
        return f"no Ray GCS answered within {timeout:.0f} s"
    out = done.stdout.decode("utf-8", "replace").strip().splitlines()
    if done.returncode == 0 and out and out[-1] == "ray-gcs-ok":
        return None
    return out[-1][:160] if out else f"the Ray GCS check failed (exit code {done.returncode})"


def probe_address(address: str, timeout: float = CONNECT_TIMEOUT, shown: str | None = None) -> None:
    """DataError naming `address` unless a Ray GCS answers there, all within `timeout` seconds.

    First a plain HTTP/2 greeting (at most `HANDSHAKE_TIMEOUT` s: a web server, a silent port or a
    closed one fail here at once), then Ray's own GCS client in a child process (a `ray://` Ray
    Client address gets the greeting only). An address that passed once in this process is not probed again.
    """
    if address in _PROBED:
        return
    shown = shown or f"--ray-address {address}"
    t0 = time.monotonic()
    if address != "auto":
        scheme, host, port = parse_address(address, shown)
        reason = http2_greeting(host, port, min(HANDSHAKE_TIMEOUT, timeout))
        if reason is None and scheme == "":
            reason = gcs_answers(f"{host}:{port}", timeout - (time.monotonic() - t0))
    else:
        reason = gcs_answers("auto", timeout)
    if reason is not None:
        raise DataError(f"{shown}: no Ray cluster there ({reason}; "
                        f"gave up after {time.monotonic() - t0:.1f} s of at most {timeout:.0f} s)")
    _PROBED.add(address)


#: A C++ log line of Ray's at INFO level, which Ray prints on the driver's stderr whatever `logging_level` says, e.g.
#: "[2026-12-24 23:02:18,452 I 5416 5416] authentication_token_loader.cc:421: Generated new authentication token and
#: saved to ~/.ray/auth_token" on a user's first Ray run: noise among depthkit's own lines.
_RAY_INFO = re.compile(r"^\[\d{4}-\d\d-\d\d \d\d:\d\d:\d\d,\d+ I \d+ \d+\] ")


@contextlib.contextmanager
def without_ray_info() -> Iterator[None]:
    """Run the block (`ray.init`) with stderr captured, and pass on every line but Ray's INFO lines."""
    from depthkit.io.native import native_stderr

    chatter = None
    try:
        with native_stderr((2,)) as chatter:
            yield
    finally:
        if chatter is not None:
            kept = "".join(ln for ln in chatter.err.splitlines(keepends=True) if not _RAY_INFO.match(ln))
            with contextlib.suppress(OSError, ValueError, AttributeError):  # AttributeError: sys.stderr is None
                sys.stderr.write(kept)
                sys.stderr.flush()


class RayBackend:
    """Frames as Ray tasks; outcomes in completion order."""

    name = "ray"

    def __init__(self, spec: RunSpec, out_dir: Path | None, address: str | None = None, num_cpus: int | None = None,
                 retries: int = 2, max_jobs: int | None = None) -> None:
        ray = import_ray()
        self.ray = ray
        t0 = time.perf_counter()
        self.owns_session = False
        given = address
        address = address or env_address()
        if not ray.is_initialized():
            env = {"env_vars": {v: "1" for v in THREAD_VARS}}
            kwargs: dict[str, Any] = {"runtime_env": env, "log_to_driver": False, "logging_level": logging.ERROR,
                                      "configure_logging": True, "include_dashboard": False}
            if address:
                probe_address(address, shown=shown_address(address, given))
                try:
                    with without_ray_info():
                        ray.init(address=address, **kwargs)
                except (ConnectionError, RuntimeError, TimeoutError, ValueError) as err:
                    raise DataError(f"{shown_address(address, given)}: cannot connect to a Ray cluster there "
                                    f"({str(err).splitlines()[0][:160]})") from None
            else:
                # "local": a new local Ray, never a `ray start` cluster Ray would find on this machine by itself
                with without_ray_info():
                    ray.init(address="local", num_cpus=num_cpus or os.cpu_count() or 1, **kwargs)
            self.owns_session = True
        self.address = address or "local"
        self.init_seconds = time.perf_counter() - t0
        self.jobs = max(1, int(ray.cluster_resources().get("CPU", 1)))
        if max_jobs is not None:  # no more warm workers than frames
            self.jobs = max(1, min(self.jobs, int(max_jobs)))
        self.token = uuid.uuid4().hex
        self.box = [ray.put((spec, driver_logging()))]
        self.out_dir = str(out_dir) if out_dir is not None else None
        self.spec = spec
        self.remote_run = ray.remote(num_cpus=1, max_retries=retries, retry_exceptions=False)(_run)
        warm = ray.remote(num_cpus=1, max_retries=retries)(_warm)
        try:
            started = ray.get([warm.remote(self.token, self.box, self.out_dir) for _ in range(self.jobs)])
        except ray.exceptions.RayTaskError as err:
            raise UsageError(str(err.cause) if getattr(err, "cause", None) else str(err).splitlines()[0]) from None
        for _, lines in started:
            _emit(lines)
        self.startup_seconds = time.perf_counter() - t0
        self.peak_rss_mb: dict[str, float] = {}

    def outcomes(self, indices: list[int], max_ahead: int | None = None) -> Iterator[FrameOutcome]:
        ray = self.ray
        window = max(2 * self.jobs, 2)
        if max_ahead:
            window = min(window, max_ahead)
        todo = list(indices)
        order = {i: k for k, i in enumerate(indices)}
        unfinished = set(indices)
        pending: dict[Any, int] = {}
        while todo or pending:
            low = min(order[i] for i in unfinished)
            while todo and len(pending) < window and order[todo[0]] < low + (max_ahead or len(indices)):
                i = todo.pop(0)
                pending[self.remote_run.remote(self.token, self.box, self.out_dir, i)] = i
            done, _ = ray.wait(list(pending), num_returns=1)
            for ref in done:
                index = pending.pop(ref)
                unfinished.discard(index)
                try:
                    out, lines = ray.get(ref)
                    _emit(lines)
                except ray.exceptions.RayError as err:
                    text = str(err).strip().splitlines()
                    out = FrameOutcome(index=index, name=self.spec.dataset.names[index], status="failed",
                                       stage="worker",
                                       reason=f"{type(err).__name__}: {text[0][:200] if text else ''}")
                self.peak_rss_mb[out.worker] = max(self.peak_rss_mb.get(out.worker, 0.0), out.peak_rss_mb)
                yield out

    def close(self) -> None:
        if self.owns_session and self.ray.is_initialized():
            self.ray.shutdown()
