"""EDNet and the Ma baseline: output shapes at 304×228 and odd sizes, compound scaling, torchvision layout."""
from __future__ import annotations

import pytest
import torch

from depthkit.errors import UsageError
from depthkit.models.ednet import EDNET_BLOCKS, EDNet, compound_scale
from depthkit.models.net import DepthCompletionNet, count_parameters, normalise_spec
from depthkit.models.resnet import ResNetEncoder


@pytest.mark.parametrize("variant", sorted(EDNET_BLOCKS))
@pytest.mark.parametrize("in_channels", [4, 5])
@pytest.mark.parametrize("size", [(228, 304), (37, 53)])
def test_ednet_output_shape_every_variant(variant, in_channels, size):
    torch.manual_seed(0)
    net = EDNet(variant, phi=0, in_channels=in_channels, base_width=8).eval()
    with torch.no_grad():
        y = net(torch.rand(2, in_channels, *size))
    assert y.shape == (2, 1, *size)
    assert torch.isfinite(y).all()


def test_ednet_block_counts_give_the_variant_name():
    for variant in EDNET_BLOCKS:
        net = EDNet(variant, phi=0, base_width=4)
        assert net.weight_layers == variant
        assert sum(net.stage_blocks) == (variant - 6) // 2


def test_parameters_grow_with_phi_and_phi_scales_depth_width_resolution():
    counts = [count_parameters(EDNet(32, phi=phi, base_width=8)) for phi in (0, 1, 2, 3)]
    assert counts == sorted(counts) and len(set(counts)) == 4
    d, w, r = compound_scale(2)
    assert (d, w, r) == pytest.approx((1.44, 1.21, 1.3225))
    net = EDNet(32, phi=2, base_width=8)
    assert net.resolution == pytest.approx(1.3225)
    assert all(b >= b0 for b, b0 in zip(net.stage_blocks, EDNET_BLOCKS[32], strict=True))
    with torch.no_grad():  # the internal resize by r still returns the input size
        assert net.eval()(torch.rand(1, 4, 31, 45)).shape == (1, 1, 31, 45)


@pytest.mark.parametrize("layers,channels", [(18, 512), (50, 2048)])
def test_ma_resnet_shapes(layers, channels):
    model = DepthCompletionNet({"name": "ma", "layers": layers}).eval()
    assert model.net.encoder.out_channels == channels
    with torch.no_grad():
        out = model(torch.rand(1, 3, 57, 75), torch.zeros(1, 1, 57, 75))
    assert out.shape == (1, 1, 57, 75)


def test_resnet_encoder_matches_torchvision_layout():
    # torchvision resnet18 has 11,689,512 parameters, of which fc is 512*1000 + 1000;
    # resnet50 has 25,557,032 with fc 2048*1000 + 1000.
    assert count_parameters(ResNetEncoder(18, 3)) == 11_689_512 - 513_000
    assert count_parameters(ResNetEncoder(50, 3)) == 25_557_032 - 2_049_000
    keys = ResNetEncoder(18, 3).state_dict()
    assert keys["layer2.0.downsample.0.weight"].shape == (128, 64, 1, 1)
    assert keys["layer4.1.conv2.weight"].shape == (512, 512, 3, 3)
    assert "layer1.0.bn1.running_mean" in keys


@pytest.mark.parametrize("size", [(228, 304), (37, 53), (31, 33)])
def test_ednet_skips_keep_the_output_shape_and_reach_the_encoder(size):
    torch.manual_seed(0)
    net = EDNet(32, phi=0.5, in_channels=4, base_width=8, skips=True)
    x = torch.rand(2, 4, *size)
    net(x).sum().backward()
    assert net(x).shape == (2, 1, *size)
    assert all(s.weight.grad is not None and s.weight.grad.abs().sum() > 0 for s in net.skips)
    assert count_parameters(net) > count_parameters(EDNet(32, phi=0.5, in_channels=4, base_width=8))
    assert normalise_spec({"name": "ednet"})["skips"] is False  # the paper's decoder by default


def test_residual_model_starts_at_the_prior():
    model = DepthCompletionNet({"name": "ednet", "base_width": 8, "in_channels": 5, "residual": True}).eval()
    prior = torch.rand(1, 1, 40, 50) * 3 + 1
    with torch.no_grad():
        out = model(torch.rand(1, 3, 40, 50), torch.zeros(1, 1, 40, 50), prior)
    assert torch.allclose(out, prior)


def test_median_normalisation_makes_the_model_scale_equivariant():
    """depth_scale: median — multiplying every depth by k multiplies the output by k."""
    torch.manual_seed(0)
    spec = {"name": "ednet", "base_width": 8, "in_channels": 5, "residual": True,
            "normalisation": {"depth_scale": "median"}}
    model = DepthCompletionNet(spec).eval()
    torch.nn.init.normal_(model.net.head.weight, std=0.01)  # a non-trivial correction
    rgb, sparse, prior = torch.rand(2, 3, 40, 50), torch.zeros(2, 1, 40, 50), torch.rand(2, 1, 40, 50) * 3 + 1
    sparse[:, :, ::7, ::9] = torch.rand(2, 1, 6, 6) * 3 + 1
    with torch.no_grad():
        out = model(rgb, sparse, prior)
        scaled = model(rgb, 2.5 * sparse, 2.5 * prior)
    assert not torch.allclose(out, prior)
    assert torch.allclose(scaled, 2.5 * out, rtol=1e-4, atol=1e-5)
    with pytest.raises(UsageError, match="depth_scale"):
        normalise_spec({"name": "ednet", "normalisation": {"depth_scale": "mean"}})


@pytest.mark.parametrize("spec,word", [
    ({"name": "ednet", "widht": 3}, "widht"),
    ({"name": "ednet", "variant": 33}, "variant"),
    ({"name": "nope"}, "nope"),
    ({"name": "ma", "in_channels": 5, "residual": False, "layers": 19}, "layers"),
    ({"name": "ednet", "residual": True}, "residual"),
    ({"name": "ednet", "normalisation": {"depth_scal": 1}}, "depth_scal"),
])
def test_bad_model_spec_is_a_one_line_usage_error(spec, word):
    with pytest.raises(UsageError) as err:
        normalise_spec(spec)
    assert word in str(err.value) and "\n" not in str(err.value)
