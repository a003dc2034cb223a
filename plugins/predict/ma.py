"""`predict.ma`: dense depth from a trained Ma & Karaman (ResNet-18/50 + DeConv3) checkpoint."""
from __future__ import annotations

from depthkit.models.inference import CheckpointPredictor
from depthkit.registry import register


@register("predict")
class MaPredictor(CheckpointPredictor):
    """Ma et al. sparse-to-dense ResNet baseline from a `depthkit train` checkpoint."""

    name = "ma"
    architecture = "ma"
