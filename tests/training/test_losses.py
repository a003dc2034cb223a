"""L1, L2 and the semantic edge-weighted L1 on a hand-computed toy example."""
from __future__ import annotations

import pytest
import torch

from depthkit.errors import UsageError
from depthkit.training.losses import edge_weighted_l1, make_loss, masked_l1, masked_l2

# 2×3 toy: gt 0 marks the one invalid pixel; E marks two edge pixels.
PRED = torch.tensor([[1.0, 2.0, 3.0], [4.0, 5.0, 6.0]])
GT = torch.tensor([[1.5, 2.0, 1.0], [4.0, 0.0, 7.0]])
EDGES = torch.tensor([[0.0, 1.0, 1.0], [0.0, 1.0, 0.0]])
# |D − D'| at the valid pixels: 0.5, 0, 2, 0, (invalid), 1 → 5 valid pixels.


def test_l1_and_l2_by_hand():
    assert float(masked_l1(PRED, GT)) == pytest.approx((0.5 + 0 + 2 + 0 + 1) / 5)
    assert float(masked_l2(PRED, GT)) == pytest.approx((0.25 + 0 + 4 + 0 + 1) / 5)


@pytest.mark.parametrize("alpha", [1.0, 10.0, 100.0])
def test_edge_weighted_l1_by_hand(alpha):
    # non-edge valid pixels: 0.5 + 0 + 1; edge valid pixels: 0 + 2 (the invalid edge pixel is ignored)
    expected = ((0.5 + 0.0 + 1.0) + alpha * (0.0 + 2.0)) / 5
    assert float(edge_weighted_l1(PRED, GT, EDGES, alpha)) == pytest.approx(expected)


def test_alpha_one_is_plain_l1_and_gradients_flow():
    pred = PRED.clone().requires_grad_(True)
    loss = edge_weighted_l1(pred, GT, EDGES, 1.0)
    assert loss.item() == pytest.approx(float(masked_l1(PRED, GT)))
    loss.backward()
    assert pred.grad[1, 1] == 0 and pred.grad[0, 2] == pytest.approx(1 / 5)


def test_make_loss():
    assert (float(make_loss("edge_l1", 10.0)(PRED, GT, EDGES))
            == pytest.approx(float(edge_weighted_l1(PRED, GT, EDGES, 10.0))))
    assert float(make_loss("l2")(PRED, GT, None)) == pytest.approx(float(masked_l2(PRED, GT)))
    with pytest.raises(UsageError):
        make_loss("huber")
    with pytest.raises(UsageError):
        make_loss("edge_l1")(PRED, GT, None)
