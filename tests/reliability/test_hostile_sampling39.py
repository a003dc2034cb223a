"""Hostile sampling settings, TUM associations, `sfm` and `pipelines show` leftovers (round 39): each case was a
defect before (the docstring of each test says how), through the command line in process (CliRunner) or the Python
API; a refusal is one line naming the option, file or argument, no --out left and the inputs unchanged.

- `--sampler dataset` on a TUM sequence (or any dataset without its own sparse input): the line said "expected
  velodyne_raw/ or sparse/", folders a TUM sequence never has; it now says what fits the dataset kind (for TUM: a
  point map with --sparse-map, posed by groundtruth.txt or --poses);
"""
from __future__ import annotations

import hashlib
from pathlib import Path

import pytest
from cli_result import one_line
from click.testing import CliRunner
from tiny_inputs import write_gradient_frames, write_sequence

from depthkit.cli.main import main
from depthkit.datasets import open_dataset
from depthkit.errors import DataError


def digest(folder: Path) -> dict[str, str]:
    return {str(p.relative_to(folder)): hashlib.sha1(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*")) if p.is_file()}


def invoke(tmp_path: Path, *args):
    (tmp_path / "linear.yaml").write_text("- {stage: predict, plugin: linear}\n")
    return CliRunner().invoke(main, ["-q", *[str(a) for a in args]])


def refused(tmp_path: Path, inputs: Path, code: int, args: list, *needles: str) -> str:
    """The one line of a command refused with exit `code`, which leaves no --out and `inputs` as they were."""
    before = digest(inputs)
    line = one_line(invoke(tmp_path, *args), code, *needles)
    assert not (tmp_path / "out").exists() and digest(inputs) == before
    return line


def batch(tmp_path: Path, dataset: Path, *extra) -> list:
    return ["batch", tmp_path / "linear.yaml", "--dataset", dataset, "--no-meshes", "--out", tmp_path / "out", *extra]


# -- (1) --sampler dataset on a dataset without its own sparse input ---------------------------------------------
def test_sampler_dataset_on_a_tum_sequence_names_the_point_map_not_velodyne(tmp_path):
    """Was "has no sparse input of its own (expected velodyne_raw/ or sparse/ …)" for a TUM sequence, which gets its
    samples from a point map (--sparse-map MAP --poses …) or a sampler; a frame folder still hears sparse/."""
    seq, _ = write_sequence(tmp_path)
    line = refused(tmp_path, seq, 1, batch(tmp_path, seq, "--sampler", "dataset"),
                   "--sampler dataset:", "TUM RGB-D sequence", "--sparse-map MAP.ply", "--poses FILE",
                   "--sampler random, lidar or keypoints")
    assert "velodyne" not in line
    folder = write_gradient_frames(tmp_path / "ds", 2)
    line = refused(tmp_path, folder, 1, batch(tmp_path, folder, "--sampler", "dataset"), "expected a sparse/ folder")
    assert "velodyne" not in line and "--sparse-map" not in line
    with pytest.raises(DataError, match=r"^--sampler dataset: .* \(a TUM RGB-D sequence holds dense depth only\); "
                                        r"project a point map with --sparse-map"):
        open_dataset(seq)[0].to_frame(sampler="dataset")
