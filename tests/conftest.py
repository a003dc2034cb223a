"""Shared fixtures: the real-data folder (DEPTHKIT_DATA, default ../shared/data) and small frames."""
from __future__ import annotations

import os
import subprocess
from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[1]
#: DEPTHKIT_DATA made absolute (a relative one is read from the folder pytest started in: tests run commands in
#: other folders); empty is unset.
DATA = Path(os.environ.get("DEPTHKIT_DATA") or REPO.parent / "shared" / "data").absolute()


def data_dir(name: str) -> Path:
    """Path of one dataset folder under DEPTHKIT_DATA, or skip the test with the reason."""
    path = DATA / name
    if not path.is_dir():
        pytest.skip(f"real data folder {path} is absent (set DEPTHKIT_DATA to the folder holding {name}/)")
    return path


@pytest.fixture(scope="session")  # a path (or a skip): module fixtures may share it
def nyu_dir() -> Path:
    return data_dir("nyu_depth_v2")


@pytest.fixture
def nyu_train_dir() -> Path:
    return data_dir("nyu_depth_v2_train")


@pytest.fixture
def kitti_dir() -> Path:
    return data_dir("kitti_depth_annotated")


@pytest.fixture
def tum_dir() -> Path:
    return data_dir("rgbd_dataset_freiburg1_rpy")


@pytest.fixture
def tum_frames_dir() -> Path:
    """The three single TUM-format frames (rgb/, depth/ at /5000, per-frame intrinsics.json)."""
    return data_dir("tum_rgbd")


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(0)


@pytest.fixture
def samples_dir() -> Path:
    return REPO / "samples"


@pytest.fixture(autouse=True)
def _quiet_torch_threads():
    """Keep torch to one thread in tests: the machine has 2 cores and tests run beside other work."""
    try:
        import torch
    except ImportError:  # pragma: no cover
        yield
        return
    old = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(old)


@pytest.fixture(scope="module")
def sigint_default():
    """Children started by the test get SIGINT at its default, even when pytest itself inherited it ignored.

    A pytest started in the background of a non-interactive shell (`pytest &`, nohup, some CI
    runners) has SIGINT ignored, and `exec` passes an ignored signal on to every child, where
    depthkit rightly leaves it ignored; a test that sends SIGINT to a child would then test
    nothing. A caught signal is reset to its default by `exec`, so catching it here (with
    Python's own handler) for the module's duration is enough (it must be set from the main
    thread, so not in the threads that start the children).
    """
    import signal

    old = signal.getsignal(signal.SIGINT)
    if old is signal.SIG_IGN:
        signal.signal(signal.SIGINT, signal.default_int_handler)
    yield
    signal.signal(signal.SIGINT, old)


@pytest.fixture
def small_disk(tmp_path: Path) -> Iterator[Callable[[str], Path]]:
    """`small_disk("300k")`: an empty tmpfs of that size (`read_only=True`: mounted read-only), unmounted
    afterwards."""
    mounted: list[Path] = []

    def make(size: str, read_only: bool = False) -> Path:
        where = tmp_path / f"disk{len(mounted)}"
        where.mkdir()
        options = f"size={size}" + (",ro" if read_only else "")
        try:
            done = subprocess.run(["mount", "-t", "tmpfs", "-o", options, "tmpfs", str(where)],
                                  capture_output=True, text=True)
        except OSError as err:  # no mount(8) here
            pytest.skip(f"cannot mount a small tmpfs here: {err}")
        if done.returncode != 0:
            pytest.skip(f"cannot mount a small tmpfs here (needs root): {done.stderr.strip()[:120]}")
        mounted.append(where)
        return where

    yield make
    for where in mounted:
        subprocess.run(["umount", "-l", str(where)], capture_output=True)


@pytest.fixture(scope="module")
def ray_session():
    """One local Ray (num_cpus=2, small object store, quiet) for the module's tests; skipped without Ray."""
    ray = pytest.importorskip("ray", reason="Ray is not installed (pip install 'depthkit[ray]')")
    from depthkit.runner.worker import THREAD_VARS

    ray.init(num_cpus=2, object_store_memory=80 * 1024 * 1024, include_dashboard=False, log_to_driver=False,
             logging_level="error", runtime_env={"env_vars": {v: "1" for v in THREAD_VARS}})
    yield ray
    ray.shutdown()
