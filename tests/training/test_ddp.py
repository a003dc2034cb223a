"""Two CPU processes (gloo) train one model with DistributedDataParallel."""
from __future__ import annotations

import json

import pytest

from depthkit.models.checkpoint import load_model
from depthkit.training.ddp import spawn_cpu
from depthkit.training.synthetic import SyntheticDataset


@pytest.mark.slow
def test_two_process_ddp_run(tmp_path):
    cfg = {"out_dir": str(tmp_path / "ddp"), "model": {"name": "ednet", "base_width": 4}, "loss": "l1", "edges": None,
           "crop": [48, 32], "samples": 30, "batch_size": 2, "epochs": 2, "optimizer": "sgd", "lr": 0.01,
           "device": "cpu", "progress": False, "threads": 1}
    ranks = spawn_cpu(cfg, SyntheticDataset(10, width=56, height=40, scenes=5), world_size=2)
    assert [r["rank"] for r in ranks] == [0, 1]
    assert ranks[0]["weights_checksum"] == pytest.approx(ranks[1]["weights_checksum"], rel=1e-9)  # ranks stay in sync
    meta = json.loads((tmp_path / "ddp" / "metrics.json").read_text())
    assert meta["world_size"] == 2 and meta["train_frames"] == 8 and len(meta["epochs"]) == 2
    model, info = load_model(tmp_path / "ddp" / "last.pt", expect="ednet")
    assert info["epoch"] == 2
