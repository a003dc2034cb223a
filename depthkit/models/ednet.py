"""EDNet: a fully convolutional encoder-decoder with EfficientNet compound scaling.

Input B×C×H×W (C = 4: RGB + sparse depth, or 5: + a dense prior), any H, W.

- Compound scaling (Tan & Le 2019) with coefficient φ: depth d = α^φ multiplies the
  residual blocks of every stage (rounded up), width w = β^φ multiplies every channel
  count (rounded to a multiple of 4), resolution r = γ^φ resizes the input inside the
  network (RGB/prior bilinear, sparse depth nearest so samples stay samples) before the
  encoder; the output is always H×W. Defaults α=1.2, β=1.1, γ=1.15.
- Encoder: stem 3×3 conv stride 2 + BN + ReLU, then four stages of residual blocks
  (two 3×3 conv + BN each, ResNet `BasicBlock`), each stage starting with stride 2:
  output stride 32, widths `base_width`·(1, 2, 4, 8)·w.
- Decoder: four 3×3 transposed convolutions (×2 each, halving the channels, BN, ReLU),
  a 3×3 conv to one channel, and a final bilinear upsampling to H×W.
- `skips=True` (not in the paper; off by default) adds each encoder stage's output, through
  a 1×1 convolution, to the decoder feature of the same resolution (U-Net-style, additive),
  so detail finer than the 1/32 bottleneck reaches the output.
- EDNet-N counts weight layers as ResNet names do: N = 1 (stem) + 2·blocks + 4
  (deconvolutions) + 1 (head), so at φ=0 EDNet-32/38/44 have 13/16/19 blocks
  (per stage 2-3-5-3, 3-4-6-3, 3-5-7-4).

>>> import torch
>>> net = EDNet(32, phi=0, base_width=8)
>>> net(torch.zeros(1, 4, 50, 70)).shape
torch.Size([1, 1, 50, 70])
>>> net.stage_blocks, net.widths
((2, 3, 5, 3), (8, 16, 32, 64))
"""
from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn

from depthkit.models.ma import DeconvDecoder, upsample_to
from depthkit.models.resnet import BasicBlock, init_weights, make_stage

#: EDNet-N -> residual blocks per encoder stage at φ = 0.
EDNET_BLOCKS: dict[int, tuple[int, int, int, int]] = {
    32: (2, 3, 5, 3),
    38: (3, 4, 6, 3),
    44: (3, 5, 7, 4),
}


def round_width(channels: float, divisor: int = 4) -> int:
    """EfficientNet's `round_filters`: nearest multiple of `divisor`, never below 90 % of the input."""
    out = max(divisor, int(channels + divisor / 2) // divisor * divisor)
    if out < 0.9 * channels:
        out += divisor
    return out


def compound_scale(phi: float, alpha: float = 1.2, beta: float = 1.1,
                   gamma: float = 1.15) -> tuple[float, float, float]:
    """(depth, width, resolution) multipliers α^φ, β^φ, γ^φ.

    >>> [round(v, 4) for v in compound_scale(1)]
    [1.2, 1.1, 1.15]
    """
    return alpha**phi, beta**phi, gamma**phi


class EDNet(nn.Module):
    """EDNet-`variant` scaled by φ; input B×`in_channels`×H×W → B×`out_channels`×H×W."""

    def __init__(self, variant: int = 32, phi: float = 0.0, in_channels: int = 4, base_width: int = 32,
                 alpha: float = 1.2, beta: float = 1.1, gamma: float = 1.15, skips: bool = False,
                 out_channels: int = 1) -> None:
        super().__init__()
        if variant not in EDNET_BLOCKS:
            raise ValueError(f"EDNet variant must be one of {sorted(EDNET_BLOCKS)}, got {variant}")
        d, w, r = compound_scale(phi, alpha, beta, gamma)
        self.resolution = r
        self.in_channels = in_channels
        self.stage_blocks = tuple(max(1, math.ceil(n * d - 1e-9)) for n in EDNET_BLOCKS[variant])
        self.widths = tuple(round_width(base_width * m * w) for m in (1, 2, 4, 8))
        stem_width = round_width(base_width * w)
        self.stem = nn.Sequential(
            nn.Conv2d(in_channels, stem_width, kernel_size=3, stride=2, padding=1, bias=False),
            nn.BatchNorm2d(stem_width),
            nn.ReLU(inplace=True),
        )
        stages, cin = [], stem_width
        for blocks, width in zip(self.stage_blocks, self.widths, strict=True):
            stage, cin = make_stage(BasicBlock, cin, width, blocks, stride=2)
            stages.append(stage)
        self.stages = nn.Sequential(*stages)
        self.decoder = DeconvDecoder(cin)
        self.skips: nn.ModuleList | None = None
        if skips:  # decoder layer i (1/16, 1/8, 1/4, 1/2) <- stage 3, 2, 1 output, stem output
            sources = [self.widths[2], self.widths[1], self.widths[0], stem_width]
            self.skips = nn.ModuleList(nn.Conv2d(c, cin >> (i + 1), kernel_size=1, bias=False)
                                       for i, c in enumerate(sources))
        self.head = nn.Conv2d(self.decoder.out_channels, out_channels, kernel_size=3, padding=1)
        init_weights(self)

    @property
    def weight_layers(self) -> int:
        """1 + 2·blocks + 4 + 1 (the N of EDNet-N at φ = 0)."""
        return 1 + 2 * sum(self.stage_blocks) + 4 + 1

    def rescale_input(self, x: torch.Tensor) -> torch.Tensor:
        """Resize by r = γ^φ: channel 3 (sparse depth) nearest, the others bilinear."""
        if abs(self.resolution - 1.0) < 1e-6:
            return x
        size = (max(1, round(x.shape[-2] * self.resolution)), max(1, round(x.shape[-1] * self.resolution)))
        smooth = F.interpolate(x, size=size, mode="bilinear", align_corners=False)
        sparse = F.interpolate(x[:, 3:4], size=size, mode="nearest")
        return torch.cat([smooth[:, :3], sparse, smooth[:, 4:]], dim=1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        feats = [self.stem(self.rescale_input(x))]
        for stage in self.stages:
            feats.append(stage(feats[-1]))
        y = feats[-1]
        for i, layer in enumerate(self.decoder.layers):
            y = layer(y)
            if self.skips is not None:  # decoder layer i meets encoder output 3 - i (stem output for i = 3)
                feat = feats[3 - i]
                # odd sizes: deconv overshoots by 1 px
                y = y[..., : feat.shape[-2], : feat.shape[-1]] + self.skips[i](feat)
        return upsample_to(self.head(y), x.shape[-2:])
