"""Aux inputs (other weight-free predictions as extra channels) and the blend head of prior-fed models."""
from __future__ import annotations

import numpy as np
import pytest
import torch

from depthkit.errors import UsageError
from depthkit.models.net import BLEND_INIT, DepthCompletionNet, normalise_spec
from depthkit.models.prior import aux_inputs, dense_prior
from depthkit.sampling import sample_sparse

SPEC = {"name": "ednet", "base_width": 8, "in_channels": 5, "residual": True,
        "aux_inputs": ["linear", "nearest", "distance"], "normalisation": {"depth_scale": "median"}}


def _sparse(seed: int = 0, n: int = 60, shape: tuple[int, int] = (40, 50)) -> np.ndarray:
    rng = np.random.default_rng(seed)
    gt = (1.0 + rng.random(shape) * 3).astype(np.float32)
    return sample_sparse(gt, n, seed=seed)


def test_aux_inputs_are_linear_nearest_and_normalised_distance():
    sparse = _sparse()
    aux = aux_inputs(sparse, ["linear", "nearest", "distance"])
    assert aux.shape == (3, 40, 50) and aux.dtype == np.float32
    np.testing.assert_array_equal(aux[0], dense_prior(sparse))
    at = sparse > 0
    np.testing.assert_array_equal(aux[1][at], sparse[at])  # nearest and distance at a sample: itself, 0
    assert np.all(aux[2][at] == 0) and np.all(aux[2][~at] > 0)
    assert set(np.unique(aux[1])) <= set(np.unique(sparse[at]))
    # distance is in units of the mean sample spacing sqrt(H·W/N): about 0.5 on average for random samples
    assert 0.2 < float(aux[2].mean()) < 1.0


def test_residual_model_with_aux_inputs_starts_at_the_prior_and_uses_them():
    torch.manual_seed(0)
    model = DepthCompletionNet(SPEC).eval()
    sparse = torch.from_numpy(_sparse())[None, None]
    aux = torch.from_numpy(aux_inputs(sparse[0, 0].numpy(), SPEC["aux_inputs"]))[None]
    prior = torch.rand(1, 1, 40, 50) * 3 + 1
    rgb = torch.rand(1, 3, 40, 50)
    with torch.no_grad():
        assert torch.allclose(model(rgb, sparse, prior, aux=aux), prior)
    torch.nn.init.normal_(model.net.head.weight, std=0.01)
    with torch.no_grad():
        a, b = model(rgb, sparse, prior, aux=aux), model(rgb, sparse, prior, aux=aux * 1.5)
    assert not torch.allclose(a, b)  # the aux channels reach the output
    with pytest.raises(ValueError, match="aux inputs"):
        model(rgb, sparse, prior)


def test_blend_head_starts_near_the_prior_and_can_pick_a_candidate():
    spec = {**SPEC, "head": "blend"}
    model = DepthCompletionNet(spec).eval()
    sparse = torch.from_numpy(_sparse())[None, None]
    aux = torch.from_numpy(aux_inputs(sparse[0, 0].numpy(), spec["aux_inputs"]))[None]
    prior = torch.full((1, 1, 40, 50), 2.0)
    rgb = torch.rand(1, 3, 40, 50)
    with torch.no_grad():
        parts = model.forward_parts(rgb, sparse, prior, aux)
    w0 = 1.0 / (1.0 + 2.0 * np.exp(BLEND_INIT))
    assert parts["blend"].shape == (1, 3, 40, 50)  # prior, linear, nearest
    assert torch.allclose(parts["blend"][:, 0], torch.full((1, 40, 50), w0), atol=1e-6)
    assert torch.allclose(parts["depth"], w0 * prior + (1 - w0) / 2 * (aux[:, :1] + aux[:, 1:2]), atol=1e-5)
    with torch.no_grad():  # a large logit for linear: the output becomes linear interpolation
        model.net.head.bias[1] = 30.0
        out = model(rgb, sparse, prior, aux=aux)
    assert torch.allclose(out, aux[:, :1], atol=1e-4)


@pytest.mark.parametrize("extra,word", [
    ({"aux_inputs": ["linear", "linear"]}, "aux_inputs"),
    ({"aux_inputs": ["bilinear"]}, "aux_inputs"),
    ({"in_channels": 4, "residual": False, "aux_inputs": ["linear"]}, "in_channels"),
    ({"head": "blend", "aux_inputs": ["distance"]}, "blend"),
    ({"head": "blend", "confidence": True}, "blend"),
    ({"head": "mix"}, "head"),
])
def test_bad_aux_or_head_is_a_one_line_usage_error(extra, word):
    with pytest.raises(UsageError) as err:
        normalise_spec({**SPEC, **extra})
    assert word in str(err.value) and "\n" not in str(err.value)
