"""BatchNorm statistics recomputed on whole crops ("precise BN", as fvcore's `update_bn_stats`).

A network trained on small patches (`patch`, for CPU budgets) keeps running BatchNorm
statistics of patches, and the exponential average weighs the last few batches most. In
eval mode on whole frames those statistics do not match: measured on EDNet-32 trained on
160×128 patches, its correction in eval mode was about 10× its train-mode correction on the
same 16 training frames (benchmarks/ednet_diagnosis.md §7). `recalibrate_batchnorm` replaces
the running mean and variance of every BatchNorm layer by their plain average over a set of
whole-crop batches (a forward pass in train mode, no gradients, weights untouched).
"""
from __future__ import annotations

from collections.abc import Iterable
from typing import Any


def batchnorm_layers(model: Any) -> list[Any]:
    """The BatchNorm1d/2d/3d modules of `model` (a DDP wrapper is looked through)."""
    import torch

    net = getattr(model, "module", model)
    return [m for m in net.modules() if isinstance(m, torch.nn.modules.batchnorm._BatchNorm)]


def recalibrate_batchnorm(model: Any, batches: Iterable[dict[str, Any]], device: str) -> int:
    """Reset every BatchNorm layer's running statistics to their average over `batches`; returns the batch count.

    `batches` are trainer batches (dicts of `rgb` B×3×H×W, `sparse` B×1×H×W metres, optional
    `prior` and `aux`), each batch weighing the same. The model's train/eval mode and the layers'
    momenta are restored; with no batches (or no BatchNorm layers) nothing changes.
    """
    import torch

    from depthkit.training.data import batch_inputs

    layers = batchnorm_layers(model)
    if not layers:
        return 0
    net = getattr(model, "module", model)
    was_training = net.training
    saved = [(m.momentum, m.running_mean.clone(), m.running_var.clone(), m.num_batches_tracked.clone()) for m in layers]
    for m in layers:
        m.reset_running_stats()
        m.momentum = None  # cumulative average: every batch weighs the same
    count = 0
    net.train()
    with torch.no_grad():
        for batch in batches:
            rgb, sparse, prior, aux = batch_inputs(batch, device)
            net(rgb, sparse, prior, aux=aux)
            count += 1
    for m, (momentum, mean, var, tracked) in zip(layers, saved, strict=True):
        m.momentum = momentum
        if count == 0:  # nothing seen: keep the old statistics
            m.running_mean.copy_(mean)
            m.running_var.copy_(var)
            m.num_batches_tracked.copy_(tracked)
    net.train(was_training)
    return count
