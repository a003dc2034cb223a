"""`predict.ednet`: dense depth from a trained EDNet checkpoint (RGB + sparse samples, any image size).

With `checkpoint` empty it uses the small model shipped in `samples/models/ednet32-nyu-small.pt`
(trained on 805 NYU training frames on a CPU; see samples/models/README.md).
"""
from __future__ import annotations

from pathlib import Path

from depthkit.models.inference import SHIPPED_EDNET, CheckpointPredictor
from depthkit.plugin import Param
from depthkit.registry import register


@register("predict")
class EDNetPredictor(CheckpointPredictor):
    """EDNet depth completion from a `depthkit train` checkpoint (default: the shipped small NYU model)."""

    name = "ednet"
    architecture = "ednet"
    params = (
        Param("checkpoint", str, "",
              "checkpoint written by `depthkit train`; empty = samples/models/ednet32-nyu-small.pt"),
        Param("device", str, "auto", "auto, cpu, cuda or cuda:N"),
    )

    def checkpoint_path(self) -> Path:
        return Path(self["checkpoint"]) if self["checkpoint"] else SHIPPED_EDNET
