"""`--backend ray`: frames as Ray tasks on a local or remote Ray cluster.

Each frame is one task (`num_cpus=1`, `max_retries` for a worker process that dies).
Ray reuses its worker processes, and each process keeps one `FrameWorker` for the run
(keyed by a run token), so plugins are built once per worker process, as in the local pool.
A frame that fails in code comes back as a failed outcome (never retried); a task that
still dies after its retries is recorded as failed at stage "worker".

`address=None` starts a local Ray (all cores, or `num_cpus`); an address (`HOST:PORT` of a
running cluster's head, `ray://HOST:PORT`, or `auto`) connects to it after a TCP probe of at
most `CONNECT_TIMEOUT` seconds, so an unreachable address fails in one line instead of hanging.
If Ray is already initialised in this process (tests, notebooks), that session is used and
left running.
"""
from __future__ import annotations

import logging
import os
import socket
import time
import uuid
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from depthkit.errors import DataError, UsageError
from depthkit.runner.spec import RunSpec
from depthkit.runner.worker import THREAD_VARS, FrameOutcome, FrameWorker

#: Seconds the TCP probe of `--ray-address` waits before giving up.
CONNECT_TIMEOUT = 10.0
INSTALL_HINT = "--backend ray needs Ray: pip install 'depthkit[ray]' (or: pip install 'ray>=2.9')"

_WORKERS: dict[str, FrameWorker] = {}


def import_ray() -> Any:
    try:
        import ray
    except ImportError:
        raise UsageError(INSTALL_HINT) from None
    return ray


def _worker(token: str, box: list, out_dir: str | None) -> FrameWorker:
    worker = _WORKERS.get(token)
    if worker is None:
        import ray

        _WORKERS.clear()  # one run at a time per worker process
        worker = FrameWorker(ray.get(box[0]), out_dir)
        _WORKERS[token] = worker
    return worker


def _warm(token: str, box: list, out_dir: str | None) -> float:
    return _worker(token, box, out_dir).startup_seconds


def _run(token: str, box: list, out_dir: str | None, index: int) -> FrameOutcome:
    return _worker(token, box, out_dir).process(index)


def probe_address(address: str, timeout: float = CONNECT_TIMEOUT) -> None:
    """DataError naming `address` when nothing accepts a TCP connection there within `timeout` s."""
    if address == "auto":
        return
    text = address.split("://", 1)[-1]
    host, sep, port = text.rpartition(":")
    if not sep or not port.isdigit() or not host:
        raise UsageError(f"--ray-address {address}: expected HOST:PORT, ray://HOST:PORT or auto")
    try:
        with socket.create_connection((host.strip("[]"), int(port)), timeout=timeout):
            pass
    except OSError as err:
        reason = "timed out" if isinstance(err, socket.timeout) else (err.strerror or type(err).__name__)
        raise DataError(f"--ray-address {address}: cannot reach a Ray cluster there ({reason}; "
                        f"gave up after at most {timeout:.0f} s)") from None


class RayBackend:
    """Frames as Ray tasks; outcomes in completion order."""

    name = "ray"

    def __init__(self, spec: RunSpec, out_dir: Path | None, address: str | None = None, num_cpus: int | None = None,
                 retries: int = 2) -> None:
        ray = import_ray()
        self.ray = ray
        t0 = time.perf_counter()
        self.owns_session = False
        if not ray.is_initialized():
            env = {"env_vars": {v: "1" for v in THREAD_VARS}}
            kwargs: dict[str, Any] = {"runtime_env": env, "log_to_driver": False, "logging_level": logging.ERROR,
                                      "configure_logging": True, "include_dashboard": False}
            if address:
                probe_address(address)
                try:
                    ray.init(address=address, **kwargs)
                except (ConnectionError, RuntimeError, TimeoutError, ValueError) as err:
                    raise DataError(f"--ray-address {address}: cannot connect to a Ray cluster there "
                                    f"({str(err).splitlines()[0][:160]})") from None
            else:
                ray.init(num_cpus=num_cpus or os.cpu_count() or 1, **kwargs)
            self.owns_session = True
        self.address = address or "local"
        self.init_seconds = time.perf_counter() - t0
        self.jobs = max(1, int(ray.cluster_resources().get("CPU", 1)))
        self.token = uuid.uuid4().hex
        self.box = [ray.put(spec)]
        self.out_dir = str(out_dir) if out_dir is not None else None
        self.spec = spec
        self.remote_run = ray.remote(num_cpus=1, max_retries=retries, retry_exceptions=False)(_run)
        warm = ray.remote(num_cpus=1, max_retries=retries)(_warm)
        try:
            ray.get([warm.remote(self.token, self.box, self.out_dir) for _ in range(self.jobs)])
        except ray.exceptions.RayTaskError as err:
            raise UsageError(str(err.cause) if getattr(err, "cause", None) else str(err).splitlines()[0]) from None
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
                    out = ray.get(ref)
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
