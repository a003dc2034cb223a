"""Training config values of the wrong type or out of range: one UsageError before torch or any frame is touched.

Each was, before, an internal error after the data was read (a TypeError, numpy's "Number of samples, -1", torch's
"set_num_threads expects a positive integer", a 40 GB allocation), a silent acceptance (epochs: true trained one
epoch, amp: maybe was truthy) or a hang (workers: 100000 forked hundreds of processes; beams: 1e9).
"""
from __future__ import annotations

import pytest

from depthkit.errors import UsageError
from depthkit.training.config import config_from_dict, load_config

BASE = {"data": "data", "model": {"name": "ednet", "base_width": 4}, "loss": "l1", "edges": None, "crop": [32, 24],
        "batch_size": 2, "epochs": 1, "device": "cpu", "progress": False}


@pytest.mark.parametrize("change,needle", [
    ({"epochs": True}, "epochs must be a positive integer"),
    ({"batch_size": True}, "batch_size must be a positive integer"),
    ({"val_fraction": "abc"}, "val_fraction must be a number in"),
    ({"val_fraction": None}, "val_fraction must be a number in"),
    ({"limit": -5}, "limit must be a positive integer or null"),
    ({"val_limit": 0}, "val_limit must be a positive integer"),
    ({"max_batches": "x"}, "max_batches must be a positive integer"),
    ({"threads": 0}, "threads must be an integer from 1"),
    ({"workers": 100000}, "workers must be an integer from 0 to 64"),
    ({"workers": -1}, "workers must be an integer from 0"),
    ({"prior_draws": 10**9}, "prior_draws must be an integer from 0 to 1000"),
    ({"amp": "maybe"}, "amp must be true or false"),
    ({"val_scenes": 5}, "val_scenes must be a list"),
    ({"data": 5}, "data must be a folder path"),
    ({"out_dir": ["a"]}, "out_dir must be a folder path"),
    ({"device": "cudaX"}, "device: expected auto, cpu, cuda or cuda:N"),
    ({"samples": 10**9}, "samples must be at most"),
    ({"sampler": {"sampler": "lidar", "beams": 10**9}}, "beams in 1..4096"),
    ({"augment": {"scale": "x"}}, "augment: scale must be \\[low, high\\]"),
    ({"augment": {"scale": [5, 1]}}, "augment: scale must be"),
    ({"augment": {"flip_p": 2}}, "augment: flip_p must be a number in \\[0, 1\\]"),
    ({"loss": "edge_l1", "edges": {"segment": "felzenszwalb", "segment_params": [1], "edge": "canny"}},
     "segment_params must be a mapping"),
    ({"model": {"name": "ednet", "base_width": 100000}}, "base_width must be an integer from 1 to 1024"),
    ({"model": {"name": "ednet", "base_width": True}}, "base_width must be an integer"),
    ({"model": {"name": "ednet", "phi": "x"}}, "phi must be a number"),
    ({"model": {"name": "ednet", "base_width": 512, "phi": 8, "beta": 2}}, "too large"),
    ({"model": {"name": "ednet", "residual": "yes"}}, "residual must be true or false"),
])
def test_bad_value_is_one_usage_error(change, needle) -> None:
    with pytest.raises(UsageError, match=needle):
        config_from_dict({**BASE, **change}, "t.yaml")


def test_the_shipped_configs_still_load() -> None:
    from depthkit.shipped import catalogue

    configs = [e["path"] for e in catalogue() if e["kind"] == "training"]
    assert configs
    for path in configs:
        load_config(path)


def test_hostile_yaml_in_a_training_config(tmp_path) -> None:
    path = tmp_path / "t.yaml"
    path.write_text("epochs: 1\nepochs: 5\n")
    with pytest.raises(UsageError, match="duplicate key 'epochs' at line 2"):  # PyYAML kept 5 silently
        load_config(path)
    path.write_text("[" * 3000 + "]" * 3000)
    with pytest.raises(UsageError, match="nested too deeply"):  # was a RecursionError
        load_config(path)


def test_out_dir_that_is_or_holds_the_dataset_is_refused(tmp_path) -> None:
    """Checkpoints were written into the dataset folder itself, beside rgb/ and depth/."""
    data = tmp_path / "data"
    data.mkdir()
    for out, word in ((data, "is"), (tmp_path, "holds")):
        with pytest.raises(UsageError, match=f"out_dir {out} {word} the dataset folder"):
            config_from_dict({**BASE, "data": str(data), "out_dir": str(out)}, "t.yaml")
    assert config_from_dict({**BASE, "data": str(data), "out_dir": str(data / "runs")}, "t.yaml")
