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

from typing import Callable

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


def make_loss(name: str, alpha: float = 100.0) -> Callable[[torch.Tensor, torch.Tensor, torch.Tensor | None], torch.Tensor]:
    """loss(pred, gt, edges) for `name` in `LOSSES`; `edge_l1` needs edges, the others ignore them."""
    if name == "l1":
        return lambda p, g, e=None: masked_l1(p, g)
    if name == "l2":
        return lambda p, g, e=None: masked_l2(p, g)
    if name == "edge_l1":
        def loss(p: torch.Tensor, g: torch.Tensor, e: torch.Tensor | None = None) -> torch.Tensor:
            if e is None:
                raise UsageError("loss: edge_l1 needs semantic edges (set 'edges' in the training config)")
            return edge_weighted_l1(p, g, e, alpha)
        return loss
    raise UsageError(f"loss: unknown loss '{name}' (accepted: {', '.join(LOSSES)})")
