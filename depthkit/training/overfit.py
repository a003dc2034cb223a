"""Fit one fixed batch: the check that a model, its head and its gradients can learn at all.

Used by the 4-frame overfit test and `benchmarks/ednet_overfit.py`.
"""
from __future__ import annotations

from typing import Any


def fit_fixed_batch(model: Any, batch: dict[str, Any], steps: int, lr: float) -> tuple[float, float]:
    """(prior L1, fitted L1) in metres after `steps` full-batch Adam steps of masked L1 on `batch`.

    `batch` holds `rgb` B×3×H×W, `sparse`, `gt`, `prior` B×1×H×W tensors; the fitted L1 is measured
    in eval mode (BatchNorm running statistics), as a trained model is used.
    """
    import torch

    from depthkit.training.losses import masked_l1

    opt = torch.optim.Adam(model.parameters(), lr=lr)
    prior_l1 = float(masked_l1(batch["prior"], batch["gt"]))
    model.train()
    for _ in range(steps):
        opt.zero_grad()
        loss = masked_l1(model(batch["rgb"], batch["sparse"], batch["prior"]), batch["gt"])
        loss.backward()
        opt.step()
    model.eval()
    with torch.no_grad():
        fitted = float(masked_l1(model(batch["rgb"], batch["sparse"], batch["prior"]), batch["gt"]))
    return prior_l1, fitted
