"""Ma & Karaman "Sparse-to-Dense" (ICRA 2018) baseline: ResNet-18/50 encoder + DeConv3 decoder.

Layout as in their `models.py`: torchvision ResNet (first convolution re-made for
`in_channels`), `conv2` 1×1 halving the channels + `bn2`, four 3×3 transposed
convolutions (stride 2, each halving the channels, BN, ReLU), `conv3` 3×3 to one
channel, bilinear upsampling (align_corners=True) to the input size. Their
published figures used ImageNet-pretrained encoders; none can be downloaded here,
so this trains from scratch (a torchvision state_dict can be loaded into `encoder`).

>>> import torch
>>> MaResNet(18, in_channels=4)(torch.zeros(1, 4, 57, 75)).shape
torch.Size([1, 1, 57, 75])
"""
from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from depthkit.models.resnet import ResNetEncoder, init_weights


def deconv3(cin: int, cout: int) -> nn.Sequential:
    """×2 upsampling: 3×3 ConvTranspose2d (stride 2, padding 1, output_padding 1), BN, ReLU."""
    return nn.Sequential(
        nn.ConvTranspose2d(cin, cout, kernel_size=3, stride=2, padding=1, output_padding=1, bias=False),
        nn.BatchNorm2d(cout),
        nn.ReLU(inplace=True),
    )


class DeconvDecoder(nn.Module):
    """Four `deconv3` layers: C → C/2 → C/4 → C/8 → C/16 channels, ×16 resolution."""

    def __init__(self, channels: int) -> None:
        super().__init__()
        self.layers = nn.Sequential(*[deconv3(channels >> i, channels >> (i + 1)) for i in range(4)])
        self.out_channels = channels >> 4

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.layers(x)


def upsample_to(x: torch.Tensor, size: tuple[int, ...]) -> torch.Tensor:
    """Bilinear resize to (H, W) with align_corners=True (Ma et al.'s final layer)."""
    if tuple(x.shape[-2:]) == tuple(size):
        return x
    return F.interpolate(x, size=size, mode="bilinear", align_corners=True)


class MaResNet(nn.Module):
    """ResNet-`layers` encoder-decoder; input B×C×H×W (any H, W) → B×`out_channels`×H×W."""

    def __init__(self, layers: int = 18, in_channels: int = 4, out_channels: int = 1) -> None:
        super().__init__()
        self.encoder = ResNetEncoder(layers, in_channels)
        c = self.encoder.out_channels
        self.conv2 = nn.Conv2d(c, c // 2, kernel_size=1, bias=False)
        self.bn2 = nn.BatchNorm2d(c // 2)
        self.decoder = DeconvDecoder(c // 2)
        self.conv3 = nn.Conv2d(self.decoder.out_channels, out_channels, kernel_size=3, padding=1, bias=False)
        for m in (self.conv2, self.bn2, self.decoder, self.conv3):
            init_weights(m)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = self.bn2(self.conv2(self.encoder(x)))
        return upsample_to(self.conv3(self.decoder(y)), x.shape[-2:])
