"""The Ray backend under hostile or unusual input (round 44). One local Ray (2 CPUs) serves the module.
Each case was a defect before (the docstring of each test says how):

- `--backend ray` (batch, evaluate, fuse) with a stage that warns in the worker (`--sampler keypoints` on frames with
  few corners: "sampling: only 4 FAST corners have valid depth ..."): every worker line was lost, even without -q
  (Ray ran with `log_to_driver=False`); each task now returns its depthkit log lines with its result and the driver
  logs them at its own level: the warning once per frame without -q, nothing with -q (the local pool's behaviour).
- `--jobs 3` with a running Ray cluster (`--ray-address`, or `RAY_ADDRESS`): ignored without a word (the cluster's
  CPUs decide how many frames run at once); now one warning names --jobs, the address and the frames at once.
- `ray_address=6379` (or bytes) through the Python API: AttributeError / TypeError; now a UsageError naming
  --ray-address and the type it got;
- `--ray-address 127.0.0.1:٣` (a port in non-ASCII digits): read as port 3 and probed there; now refused as no
  HOST:PORT (exit 2).
"""
from __future__ import annotations

import json
import logging
from pathlib import Path

import numpy as np
import pytest
from cli_frames import refused
from tiny_inputs import write_gradient_frames

from depthkit.datasets import open_dataset
from depthkit.errors import UsageError
from depthkit.evaluation import run_evaluation
from depthkit.pipeline import Pipeline

LINEAR = [{"stage": "predict", "plugin": "linear"}]
CORNERS = "only 4 FAST corners have valid depth"


def _few_corners(ds: Path, count: int = 2) -> Path:
    """`ds` as a frame folder of flat grey 48×36 frames with one bright square (4 FAST corners), a wall at 2 m."""
    from depthkit.io.images import write_depth_png, write_png

    (ds / "rgb").mkdir(parents=True)
    (ds / "depth").mkdir()
    for i in range(count):
        rgb = np.full((36, 48, 3), 120, np.uint8)
        rgb[10:20, 15:25] = 250
        write_png(ds / "rgb" / f"{i:04d}.png", rgb)
        write_depth_png(ds / "depth" / f"{i:04d}.png", np.full((36, 48), 2.0, np.float32))
    (ds / "intrinsics.json").write_text(json.dumps({"fx": 40.0, "fy": 40.0, "cx": 23.5, "cy": 17.5, "width": 48,
                                                    "height": 36, "depth_scale": 1000.0}))
    return ds


def test_worker_warnings_reach_the_driver_at_its_level(ray_session, tmp_path, caplog) -> None:
    """Before: no 'only 4 FAST corners' line at all with --backend ray; now one per frame, none at -q's level."""
    data = open_dataset(_few_corners(tmp_path / "ds"))
    sampling = {"sampler": "keypoints"}
    for level, expected in ((logging.WARNING, 2), (logging.ERROR, 0)):
        caplog.clear()
        caplog.set_level(level, logger="depthkit")
        summary, _ = run_evaluation(Pipeline.from_data(LINEAR), data, sampling, tmp_path / f"out{level}",
                                    progress=False, backend="ray")
        assert summary["backend"] == "ray" and not summary["failed"]
        lines = [r for r in caplog.records if CORNERS in r.getMessage()]
        assert len(lines) == expected, (level, [r.getMessage() for r in caplog.records])
        assert all(r.name == "depthkit" and r.levelno == logging.WARNING for r in lines)


def test_jobs_with_a_running_cluster_is_named_as_ignored(ray_session, tmp_path, caplog) -> None:
    """Before: `--jobs 3 --ray-address HOST:PORT` ran as many frames at once as the cluster has CPUs, the --jobs
    ignored without a word; now one warning says so (the cluster here: this module's Ray, through its GCS)."""
    address = ray_session.get_runtime_context().gcs_address
    data = open_dataset(write_gradient_frames(tmp_path / "ds", 3))
    caplog.set_level(logging.WARNING, logger="depthkit")
    summary, _ = run_evaluation(Pipeline.from_data(LINEAR), data, {}, tmp_path / "out", progress=False,
                                backend="ray", jobs=3, ray_address=address)
    assert summary["frames"] == 3 and summary["jobs"] == 2 and not summary["failed"]
    lines = [r.getMessage() for r in caplog.records if r.getMessage().startswith("--jobs 3: ignored")]
    assert lines == [f"--jobs 3: ignored with a running Ray cluster (--ray-address {address}): its CPUs decide how "
                     f"many frames run at once (2 here)"], [r.getMessage() for r in caplog.records]


@pytest.mark.parametrize("address", [6379, b"auto"])
def test_a_ray_address_that_is_no_str_is_refused(tmp_path, address) -> None:
    """Before: `run_evaluation(..., backend="ray", ray_address=6379)` was AttributeError "'int' object has no
    attribute 'strip'" (bytes: TypeError); now a UsageError naming --ray-address and what it got, no --out."""
    data = open_dataset(write_gradient_frames(tmp_path / "ds", 1))
    with pytest.raises(UsageError, match=r"^--ray-address: expected HOST:PORT, ray://HOST:PORT or auto as a str, got "
                                         + type(address).__name__):
        run_evaluation(Pipeline.from_data(LINEAR), data, {}, tmp_path / "out", progress=False, backend="ray",
                       ray_address=address)
    assert not (tmp_path / "out").exists()


def test_a_port_in_other_digits_is_refused(tmp_path) -> None:
    """Before: `--ray-address 127.0.0.1:٣` (an Arabic-Indic three) was read as port 3 and probed there ('Connection
    refused', exit 1); now the usage line, exit 2, no --out."""
    ds = write_gradient_frames(tmp_path / "ds", 1)
    refused(tmp_path, ds, 2, ["evaluate", tmp_path / "linear.yaml", "--dataset", ds, "--out", tmp_path / "out",
                              "--backend", "ray", "--ray-address", "127.0.0.1:\u0663"],
            "--ray-address 127.0.0.1:\u0663: expected HOST:PORT")
