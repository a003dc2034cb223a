"""Training losses over valid ground-truth pixels (gt > 0), in metres.

The semantic edge-weighted L1 of Zhou et al. (AAAI 2021):
`L = mean over valid pixels of (1 − E)·|D − D'| + α·E·|D − D'|`, E ∈ {0, 1} the
semantic-edge map, α the edge weight (the paper's best: 100).

>>> import torch
>>> d, g = torch.tensor([[1.0, 2.0], [3.0, 0.5]]), torch.tensor([[1.5, 2.0], [2.0, 0.0]])
>>> e = torch.tensor([[0.0, 0.0], [1.0, 0.0]])
>>> float(edge_weighted_l1(d, g, e, alpha=10.0))  # (0.5 + 0 + 10·1) / 3 valid
3.5
"""
from __future__ import annotations

from collections.abc import Callable

import torch

from depthkit.errors import UsageError

LOSSES: tuple[str, ...] = ("l1", "l2", "edge_l1")


def _valid(gt: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    mask = (gt > 0).to(gt.dtype)
    return mask, mask.sum().clamp(min=1.0)


def masked_l1(pred: torch.Tensor, gt: torch.Tensor) -> torch.Tensor:
    """Mean |pred − gt| over pixels with gt > 0 (0 when none is valid)."""
    mask, n = _valid(gt)
    return ((pred - gt).abs() * mask).sum() / n


def masked_l2(pred: torch.Tensor, gt: torch.Tensor) -> torch.Tensor:
    """Mean (pred − gt)² over pixels with gt > 0."""
    mask, n = _valid(gt)
    return ((pred - gt) ** 2 * mask).sum() / n


def edge_weighted_l1(pred: torch.Tensor, gt: torch.Tensor, edges: torch.Tensor, alpha: float = 100.0) -> torch.Tensor:
    """Mean over gt > 0 of (1 − E)·|D − D'| + α·E·|D − D'|; `edges` E same shape, 0/1 (or soft in [0, 1])."""
    mask, n = _valid(gt)
    e = edges.to(pred.dtype)
    weight = (1.0 - e) + alpha * e
    return (weight * (pred - gt).abs() * mask).sum() / n


def make_loss(name: str,
              alpha: float = 100.0) -> Callable[[torch.Tensor, torch.Tensor, torch.Tensor | None], torch.Tensor]:
    """loss(pred, gt, edges) for `name` in `LOSSES`; `edge_l1` needs edges, the others ignore them."""
    if name == "l1":
        def l1(p: torch.Tensor, g: torch.Tensor, e: torch.Tensor | None = None) -> torch.Tensor:
            return masked_l1(p, g)
        return l1
    if name == "l2":
        def l2(p: torch.Tensor, g: torch.Tensor, e: torch.Tensor | None = None) -> torch.Tensor:
            return masked_l2(p, g)
        return l2
    if name == "edge_l1":
        def loss(p: torch.Tensor, g: torch.Tensor, e: torch.Tensor | None = None) -> torch.Tensor:
            if e is None:
                raise UsageError("loss: edge_l1 needs semantic edges (set 'edges' in the training config)")
            return edge_weighted_l1(p, g, e, alpha)
        return loss
    raise UsageError(f"loss: unknown loss '{name}' (accepted: {', '.join(LOSSES)})")


def confidence_bce(confidence: torch.Tensor, correction: torch.Tensor, prior: torch.Tensor,
                   gt: torch.Tensor) -> torch.Tensor:
    """Mean over gt > 0 of the binary cross-entropy of `confidence` against "the full correction helps here".

    The target is 1 where |prior + correction − gt| < |prior − gt| (the correction, detached,
    moves the pixel closer to the truth), else 0: the confidence learns where to trust the
    network and where to keep the prior.
    """
    mask, n = _valid(gt)
    with torch.no_grad():
        helps = ((prior + correction - gt).abs() < (prior - gt).abs()).to(confidence.dtype)
    c = confidence.clamp(1e-6, 1 - 1e-6)
    bce = -(helps * torch.log(c) + (1 - helps) * torch.log(1 - c))
    return (bce * mask).sum() / n


def training_loss(parts: dict[str, torch.Tensor], gt: torch.Tensor, edges: torch.Tensor | None,
                  loss_fn: Callable[..., torch.Tensor], prior: torch.Tensor | None = None,
                  loss_space: str = "depth", confidence_weight: float = 0.0) -> torch.Tensor:
    """The trainer's loss on a model's `forward_parts` output.

    `loss_space` "depth" applies `loss_fn` to metres; "relative" to depth / the frame's depth
    scale (`parts["scale"]`, the sample median for relative models), so each frame counts the
    same whatever its depth range: for a residual model that is the loss on the correction in
    the network's own units. With `confidence_weight` > 0, `confidence_bce` is added.
    """
    pred = parts["depth"].float()
    if loss_space == "relative":
        scale = parts["scale"]
        pred, gt = pred / scale, gt / scale
    loss = loss_fn(pred, gt, edges)
    if confidence_weight > 0 and "confidence" in parts and prior is not None:
        loss = loss + confidence_weight * confidence_bce(parts["confidence"].float(), parts["correction"].float(),
                                                         prior,
                                                         gt * (parts["scale"] if loss_space == "relative" else 1.0))
    return loss
