"""BatchNorm statistics recomputed on whole crops: the layers' averages, restored state, and the trainer option."""
from __future__ import annotations

import pytest
import torch

from depthkit.errors import UsageError
from depthkit.models.net import DepthCompletionNet
from depthkit.training.batchnorm import batchnorm_layers, recalibrate_batchnorm
from depthkit.training.synthetic import SyntheticDataset
from depthkit.training.trainer import train

TINY = {"name": "ednet", "variant": 32, "base_width": 4}


def _batches(n: int, seed: int, h: int = 32, w: int = 48) -> list[dict[str, torch.Tensor]]:
    g = torch.Generator().manual_seed(seed)
    out = []
    for _ in range(n):
        sparse = torch.zeros(2, 1, h, w)
        sparse[:, :, ::5, ::7] = 1.0 + 3.0 * torch.rand(2, 1, (h + 4) // 5, (w + 6) // 7, generator=g)
        out.append({"rgb": torch.rand(2, 3, h, w, generator=g), "sparse": sparse})
    return out


def test_statistics_are_the_plain_average_over_the_batches() -> None:
    torch.manual_seed(0)
    net = DepthCompletionNet(TINY)
    layers = batchnorm_layers(net)
    assert layers
    first = layers[0]
    seen: list[torch.Tensor] = []
    hook = first.register_forward_hook(lambda m, inputs, output: seen.append(inputs[0].detach().clone()))
    for m in layers:  # stale statistics, as after training on patches
        m.running_mean.fill_(5.0)
        m.running_var.fill_(9.0)
    net.eval()
    momentum = first.momentum
    batches = _batches(3, seed=1)
    assert recalibrate_batchnorm(net, batches, "cpu") == 3
    hook.remove()
    assert not net.training and first.momentum == momentum  # mode and momentum restored
    means = torch.stack([x.mean(dim=(0, 2, 3)) for x in seen])
    variances = torch.stack([x.var(dim=(0, 2, 3), unbiased=True) for x in seen])
    assert torch.allclose(first.running_mean, means.mean(0), atol=1e-5)
    assert torch.allclose(first.running_var, variances.mean(0), rtol=1e-4, atol=1e-6)
    # the stale statistics are gone
    assert not torch.allclose(first.running_mean, torch.full_like(first.running_mean, 5.0))


def test_no_batches_keep_the_old_statistics() -> None:
    net = DepthCompletionNet(TINY)
    first = batchnorm_layers(net)[0]
    first.running_mean.fill_(2.0)
    assert recalibrate_batchnorm(net, [], "cpu") == 0
    assert torch.all(first.running_mean == 2.0) and first.momentum is not None


def test_the_trainer_recalibrates_before_validation(tmp_path) -> None:
    data = SyntheticDataset(8, width=56, height=40)
    cfg = {"out_dir": str(tmp_path / "run"), "model": TINY, "loss": "l1", "edges": None, "crop": [48, 32],
           "patch": [24, 16], "samples": 30, "batch_size": 4, "epochs": 1, "optimizer": "adam", "lr": 3e-3,
           "device": "cpu", "progress": False, "seed": 0}
    plain = train(cfg, dataset=data)
    cal = train({**cfg, "out_dir": str(tmp_path / "cal"), "bn_recalibrate": 4}, dataset=data)
    # the same weights (recalibration trains nothing), other statistics, so another validation score
    assert cal["weights_checksum"] == pytest.approx(plain["weights_checksum"], rel=1e-9)
    assert cal["rows"][0]["val_mae"] != plain["rows"][0]["val_mae"]
    with pytest.raises(UsageError, match="bn_recalibrate") as err:
        train({**cfg, "bn_recalibrate": -1}, dataset=data)
    assert "\n" not in str(err.value)
