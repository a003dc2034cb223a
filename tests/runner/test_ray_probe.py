"""The `--ray-address` probe (depthkit.runner.ray_backend.probe_address) against real servers that are not Ray,
and the --jobs cap (depthkit.runner.run.usable_jobs).

The whole command line is tested in tests/reliability (runner_cases.py: a web server, a silent port,
a real local Ray cluster reached by its address).
"""
from __future__ import annotations

import contextlib
import logging
import os
import socket
import subprocess
import sys
import threading
import time

import pytest

from depthkit.errors import DataError, UsageError
from depthkit.runner.ray_backend import gcs_answers, http2_greeting, parse_address, probe_address, without_ray_info
from depthkit.runner.run import usable_jobs


def _port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture
def web_server():
    port = _port()
    proc = subprocess.Popen([sys.executable, "-m", "http.server", str(port), "--bind", "127.0.0.1"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    for _ in range(200):
        try:
            socket.create_connection(("127.0.0.1", port), timeout=1).close()
            break
        except OSError:
            time.sleep(0.05)
    yield port
    proc.terminate()
    proc.wait(timeout=10)


@pytest.fixture
def http2_speaker():
    """A loopback server that answers the HTTP/2 preface with a SETTINGS frame, as any gRPC server does,
    and then says nothing more: it speaks HTTP/2 but is no Ray GCS."""
    srv = socket.socket()
    srv.bind(("127.0.0.1", 0))
    srv.listen(8)
    conns = []

    def serve():
        while True:
            try:
                conn, _ = srv.accept()
            except OSError:
                return
            conns.append(conn)
            with contextlib.suppress(OSError):
                conn.sendall(b"\x00\x00\x00\x04\x00\x00\x00\x00\x00")

    threading.Thread(target=serve, daemon=True).start()
    yield srv.getsockname()[1]
    srv.close()
    for c in conns:
        c.close()


def test_parse_address():
    assert parse_address("10.0.0.1:6379") == ("", "10.0.0.1", 6379)
    assert parse_address("ray://head:10001") == ("ray", "head", 10001)
    assert parse_address("[::1]:6379") == ("", "::1", 6379)
    for bad in ("head", "head:", ":6379", "head:0", "head:70000", "http://head:80"):
        with pytest.raises(UsageError, match="expected HOST:PORT"):
            parse_address(bad)


def test_a_web_server_is_not_a_ray_gcs(web_server):
    assert "HTTP/1" in http2_greeting("127.0.0.1", web_server, 4.0)
    t0 = time.monotonic()
    with pytest.raises(DataError, match=f"127.0.0.1:{web_server}: no Ray cluster there .*HTTP/1"):
        probe_address(f"127.0.0.1:{web_server}")
    assert time.monotonic() - t0 < 4


def test_a_silent_port_is_not_a_ray_gcs():
    with socket.socket() as srv:  # the kernel accepts connections; nothing ever answers
        srv.bind(("127.0.0.1", 0))
        srv.listen(8)
        port = srv.getsockname()[1]
        t0 = time.monotonic()
        assert "nothing answered" in http2_greeting("127.0.0.1", port, 0.5)
        assert time.monotonic() - t0 < 2
        with pytest.raises(DataError, match="no Ray cluster there"):
            probe_address(f"127.0.0.1:{port}", timeout=1.0)


def test_an_http2_server_that_is_not_a_ray_gcs_is_found_out_in_time(http2_speaker):
    pytest.importorskip("ray")
    assert http2_greeting("127.0.0.1", http2_speaker, 2.0) is None  # it passes the greeting ...
    t0 = time.monotonic()
    reason = gcs_answers(f"127.0.0.1:{http2_speaker}", 4.0)  # ... but Ray's own client gets no answer
    assert reason is not None and time.monotonic() - t0 < 6, reason
    with pytest.raises(DataError, match="no Ray cluster there"):
        probe_address(f"127.0.0.1:{http2_speaker}", timeout=4.0)


def test_jobs_are_capped_at_frames_and_cores(caplog):
    with caplog.at_level(logging.WARNING, logger="depthkit"):
        assert usable_jobs(100, 4, cores=2) == 2
        assert usable_jobs(3, 2, cores=8) == 2
        assert usable_jobs(2, 0, cores=2) == 1
    assert [r.getMessage() for r in caplog.records] == [
        "--jobs 100: running 2 workers (4 frames to run, 2 usable cores)",
        "--jobs 3: running 2 workers (2 frames to run, 8 usable cores)",
        "--jobs 2: running 1 worker (0 frames to run, 2 usable cores)"]
    caplog.clear()
    with caplog.at_level(logging.WARNING, logger="depthkit"):
        assert usable_jobs(1, 4, cores=2) == 1 and usable_jobs(2, 4, cores=2) == 2
    assert caplog.records == []


def test_ray_info_lines_on_stderr_are_dropped_and_the_rest_kept(capfd) -> None:
    """A user's first Ray run printed Ray's C++ INFO line "[… I pid pid] authentication_token_loader.cc:421: Generated
    new authentication token …" among depthkit's lines (fd 2, from ray.init); other lines are passed on."""
    with without_ray_info():
        os.write(2, b"[2026-12-24 23:02:18,452 I 5416 5416] authentication_token_loader.cc:421: Generated new "
                    b"authentication token and saved to /root/.ray/auth_token\n")
        os.write(2, b"[2026-12-24 23:02:19,001 W 5416 5416] gcs_client.cc:1: a warning stays\n")
        os.write(2, b"ray: something the user must see\n")
    assert capfd.readouterr().err == ("[2026-12-24 23:02:19,001 W 5416 5416] gcs_client.cc:1: a warning stays\n"
                                      "ray: something the user must see\n")
    with pytest.raises(RuntimeError), without_ray_info():  # what a failing ray.init printed is kept too
        os.write(2, b"ray.init failed: why\n")
        raise RuntimeError("ray.init")
    assert capfd.readouterr().err == "ray.init failed: why\n"
