"""`depthkit train CONFIG.yaml`: the click command, its one-line errors and a real (tiny) run."""
from __future__ import annotations

import json

import numpy as np
import pytest
import yaml
from click.testing import CliRunner

from depthkit.cli.train import train_command


def _run(args):
    return CliRunner().invoke(train_command, args, catch_exceptions=False)


def test_unknown_key_is_one_line_exit_2(tmp_path):
    cfg = tmp_path / "c.yaml"
    cfg.write_text("data: x\nepoch: 3\n")
    r = _run([str(cfg)])
    assert r.exit_code == 2
    assert "unknown key 'epoch'" in r.output and "did you mean 'epochs'" in r.output
    assert len(r.output.strip().splitlines()) == 1


def test_override_that_is_not_yaml_is_one_line_exit_2(tmp_path):
    cfg = tmp_path / "c.yaml"
    cfg.write_text("data: x\n")
    r = _run([str(cfg), "--set", "model={name: ednet", "--out", str(tmp_path / "run")])
    assert r.exit_code == 2, r.output
    assert "model:" in r.output and len(r.output.strip().splitlines()) == 1
    assert not (tmp_path / "run").exists()


def test_cuda_request_without_cuda(tmp_path):
    import torch

    if torch.cuda.is_available():
        pytest.skip("this machine has CUDA")
    cfg = tmp_path / "c.yaml"
    cfg.write_text("data: x\n")
    r = _run([str(cfg), "--device", "cuda"])
    assert r.exit_code == 2 and "CUDA is not available" in r.output and len(r.output.strip().splitlines()) == 1
    # the line names where 'cuda' came from: --device (the config says nothing of it), as 'mps' in a config names it
    assert "--device cuda: device: 'cuda' requested" in r.output and str(cfg) not in r.output


def test_unmatched_dataset_folder_names_the_file(tmp_path):
    import cv2

    root = tmp_path / "data"
    (root / "rgb").mkdir(parents=True)
    (root / "depth").mkdir()
    cv2.imwrite(str(root / "rgb" / "a.png"), np.zeros((8, 8, 3), np.uint8))
    cv2.imwrite(str(root / "rgb" / "b.png"), np.zeros((8, 8, 3), np.uint8))
    cv2.imwrite(str(root / "depth" / "a.png"), np.ones((8, 8), np.uint16))
    (root / "intrinsics.json").write_text(json.dumps({"fx": 8.0, "fy": 8.0, "cx": 4.0, "cy": 4.0, "width": 8,
                                                      "height": 8, "depth_scale": 1000}))
    cfg = tmp_path / "c.yaml"
    cfg.write_text(yaml.safe_dump({"data": str(root), "out_dir": str(tmp_path / "run")}))
    r = _run([str(cfg)])
    assert r.exit_code == 1 and "b.png" in r.output, r.output
    assert len(r.output.strip().splitlines()) == 1


@pytest.mark.data
def test_two_batches_on_real_training_frames(nyu_train_dir, tmp_path):
    cfg = tmp_path / "c.yaml"
    cfg.write_text(yaml.safe_dump({
        "data": str(nyu_train_dir), "limit": 300, "val_limit": 2, "out_dir": str(tmp_path / "run"),
        "model": {"name": "ednet", "base_width": 4}, "loss": "l1", "edges": None, "crop": [96, 72],
        "batch_size": 2, "epochs": 1, "max_batches": 2, "progress": False, "device": "cpu"}))
    r = _run([str(cfg)])
    assert r.exit_code == 0, r.output
    meta = json.loads((tmp_path / "run" / "metrics.json").read_text())
    assert meta["val_frames"] == 2 and meta["epochs"][0]["val_mae"] > 0


def test_a_run_folder_another_train_is_writing_is_refused(tmp_path):
    """Two trainings in one folder would interleave their checkpoints: the second is refused while the first
    holds the folder's lock (flock: released however the holder ends), and the lock file goes with it."""
    from depthkit.io.outfolder import LOCK_NAME, folder_lock

    cfg = tmp_path / "c.yaml"
    cfg.write_text("data: x\n")
    run = tmp_path / "run"
    run.mkdir()
    with folder_lock(run, "depthkit train"):
        for extra in ([], ["--resume"], ["--overwrite"]):
            r = _run([str(cfg), "--out", str(run), *extra])
            assert r.exit_code == 1 and "another depthkit train is writing this folder" in r.output, r.output
            assert len(r.output.strip().splitlines()) == 1
    assert not (run / LOCK_NAME).exists()
    r = _run([str(cfg), "--out", str(run)])  # the lock is free: on to the next check (no such data)
    assert r.exit_code != 0 and "another" not in r.output and not (run / LOCK_NAME).exists()
