"""fit_fixed_batch: a residual model fits one fixed synthetic batch below its prior."""
from __future__ import annotations

import torch

from depthkit.models.net import DepthCompletionNet
from depthkit.training.config import config_from_dict
from depthkit.training.data import FrameBatches
from depthkit.training.losses import masked_l1
from depthkit.training.overfit import fit_fixed_batch
from depthkit.training.synthetic import SyntheticDataset


def test_fit_fixed_batch_fits_the_batch_and_reports_the_prior_and_eval_mode_l1():
    spec = {"name": "ednet", "variant": 32, "base_width": 4, "in_channels": 5, "residual": True,
            "normalisation": {"depth_scale": "median"}}
    cfg = config_from_dict({"data": "unused", "model": spec, "crop": [48, 32], "samples": 30, "augment": False,
                            "loss": "l1", "edges": None, "prior_draws": 0})
    items = FrameBatches(SyntheticDataset(2, width=56, height=40), [0, 1], cfg, False, None, True)
    batch = {k: torch.stack([items[i][k] for i in range(2)]) for k in ("rgb", "sparse", "gt", "prior")}
    torch.manual_seed(0)
    model = DepthCompletionNet(spec)
    prior_l1, fitted = fit_fixed_batch(model, batch, steps=60, lr=3e-3)
    assert prior_l1 == float(masked_l1(batch["prior"], batch["gt"])) > 0
    assert not model.training  # `fitted` is measured as a trained model is used (BN running statistics)
    with torch.no_grad():
        assert fitted == float(masked_l1(model(batch["rgb"], batch["sparse"], batch["prior"]), batch["gt"]))
        model.train()  # with the batch's own statistics the fitted batch is below its prior
        assert float(masked_l1(model(batch["rgb"], batch["sparse"], batch["prior"]), batch["gt"])) < 0.97 * prior_l1
