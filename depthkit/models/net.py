"""`DepthCompletionNet`: a network plus its input normalisation, built from a spec dict.

The spec (stored in every checkpoint, so a checkpoint alone rebuilds the model):
```
{"name": "ednet", "variant": 32, "phi": 0.0, "base_width": 32, "alpha": 1.2, "beta": 1.1, "gamma": 1.15,
 "in_channels": 4, "residual": False,
 "normalisation": {"rgb_mean": [...], "rgb_std": [...], "depth_scale": 10.0}}
{"name": "ma", "layers": 18, "in_channels": 4, ...}
```
Inputs: RGB B×3×H×W in [0, 1], sparse depth B×1×H×W metres (0 = no sample), with
`in_channels = 5` also a dense prior B×1×H×W metres: the output of the weight-free stages
named in `prior` (default `[predict.linear]`; e.g. `segment.felzenszwalb` → `predict.guided`),
stored with every parameter resolved so a pipeline that feeds another prior is refused
(`depthkit.models.prior`). The network sees (RGB − mean)/std, depth / depth_scale. Output
B×1×H×W metres; with `residual` the network predicts a correction added to the prior (its
last layer starts at zero, so an untrained model returns the prior). With `confidence` it
also outputs a per-pixel confidence w ∈ (0, 1) and the output is the blend
prior + w·correction, so where the network is unsure the prior is kept. `depth_scale: "median"` divides
each image's depths by the median of its own samples instead (and multiplies the output
back), so the network works in relative depth: scaling a scene's depths by k scales the
output by k.

`aux_inputs` (prior-fed models; a subset of `linear`, `nearest`, `distance`) adds channels the
model computes from its own samples (`depthkit.models.prior.aux_inputs`): the other weight-free
predictions and the normalised distance to the nearest sample, B×C×H×W after the prior.
`head: blend` (residual models, no confidence) outputs a per-pixel softmax blend of the prior
and the depth-valued aux inputs plus a correction: depth = Σ_k w_k·candidate_k + correction,
with the prior's logit fixed at 0 and the others starting at `BLEND_INIT` (w_prior ≈ 0.96 at start).
"""
from __future__ import annotations

import copy
import difflib
import math
from typing import Any

import torch
from torch import nn

from depthkit.errors import UsageError

DEFAULT_NORMALISATION: dict[str, Any] = {
    "rgb_mean": [0.485, 0.456, 0.406],  # ImageNet statistics (what torchvision weights expect)
    "rgb_std": [0.229, 0.224, 0.225],
    "depth_scale": 10.0,  # metres -> network units; or "median" (per image, of its samples)
}
COMMON_DEFAULTS: dict[str, Any] = {"in_channels": 4, "residual": False, "confidence": False, "prior": None,
                                   "aux_inputs": [], "head": "residual", "normalisation": DEFAULT_NORMALISATION}
#: Start logit of each non-prior candidate of a `blend` head (the prior's is 0).
BLEND_INIT = -4.0
ARCH_DEFAULTS: dict[str, dict[str, Any]] = {
    "ednet": {"variant": 32, "phi": 0.0, "base_width": 32, "alpha": 1.2, "beta": 1.1, "gamma": 1.15, "skips": False},
    "ma": {"layers": 18},
}


#: Largest `normalisation.depth_scale` (metres): far beyond any scene, and the float32 output stays finite.
MAX_DEPTH_SCALE = 1e6
#: Widest EDNet stem (channels): the shipped model has 32; 100000 asked torch for 40 GB.
MAX_BASE_WIDTH = 1024


def _unknown(key: str, accepted: list[str], where: str) -> UsageError:
    close = difflib.get_close_matches(key, accepted, n=1)
    hint = f"; did you mean '{close[0]}'?" if close else ""
    return UsageError(f"{where}: unknown key '{key}' (accepted: {', '.join(accepted)}){hint}")


def normalise_spec(spec: dict[str, Any], where: str = "model") -> dict[str, Any]:
    """The full spec with defaults filled in; unknown keys or bad values raise `UsageError` naming them.

    >>> normalise_spec({"name": "ma"})["layers"]
    18
    """
    if not isinstance(spec, dict):
        raise UsageError(f"{where}: expected a mapping with at least 'name', got {spec!r}")
    name = spec.get("name", "ednet")
    if name not in ARCH_DEFAULTS:
        raise UsageError(f"{where}: unknown architecture '{name}' (accepted: {', '.join(ARCH_DEFAULTS)})")
    out: dict[str, Any] = {"name": name, **copy.deepcopy(COMMON_DEFAULTS), **ARCH_DEFAULTS[name]}
    accepted = list(out)
    for key, value in spec.items():
        if key not in out:
            raise _unknown(key, accepted, where)
        if key == "normalisation":
            norm = dict(DEFAULT_NORMALISATION)
            for k, v in (value or {}).items():
                if k not in norm:
                    raise _unknown(k, list(norm), f"{where}.normalisation")
                norm[k] = v
            value = norm
        out[key] = value
    scale = out["normalisation"]["depth_scale"]
    # NaN passed `scale <= 0` and gave NaN predictions; past 1e6 m the float32 output overflows
    if scale != "median" and (isinstance(scale, bool) or not isinstance(scale, (int, float))
                              or not 0 < scale <= MAX_DEPTH_SCALE):
        raise UsageError(f"{where}.normalisation: depth_scale must be a positive number of metres up to "
                         f"{MAX_DEPTH_SCALE:g}, or 'median', got {scale!r}")
    for key in ("rgb_mean", "rgb_std"):  # a list of another length was torch's RuntimeError building the buffer
        value = out["normalisation"][key]
        if not (isinstance(value, (list, tuple)) and len(value) == 3 and all(
                isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)
                and (key == "rgb_mean" or x > 0) for x in value)):
            what = "three finite numbers (R, G, B)" + (", each above 0" if key == "rgb_std" else "")
            raise UsageError(f"{where}.normalisation: {key} must be {what}, got {value!r}")
    for key in ("residual", "confidence"):
        if not isinstance(out[key], bool):
            raise UsageError(f"{where}: {key} must be true or false, got {out[key]!r}")
    if isinstance(out["in_channels"], bool) or out["in_channels"] not in (4, 5):
        raise UsageError(f"{where}: in_channels must be 4 (RGB + sparse) or 5 (+ dense prior), got "
                         f"{out['in_channels']!r}")
    if out["residual"] and out["in_channels"] != 5:
        raise UsageError(f"{where}: residual: true needs in_channels: 5 (the prior it corrects)")
    if out["confidence"] and not out["residual"]:
        raise UsageError(f"{where}: confidence: true needs residual: true (it blends the correction into the prior)")
    from depthkit.models.prior import AUX_DEPTHS, AUX_INPUTS

    aux = out["aux_inputs"]
    if not isinstance(aux, list) or len(set(map(str, aux))) != len(aux) or any(a not in AUX_INPUTS for a in aux):
        raise UsageError(f"{where}: aux_inputs must be a list of distinct names among {', '.join(AUX_INPUTS)}, got "
                         f"{aux!r}")
    if aux and out["in_channels"] != 5:
        raise UsageError(f"{where}: aux_inputs need in_channels: 5 (they come after the prior)")
    if out["head"] not in ("residual", "blend"):
        raise UsageError(f"{where}: head must be residual or blend, got {out['head']!r}")
    if out["head"] == "blend" and (not out["residual"] or out["confidence"] or not any(a in AUX_DEPTHS for a in aux)):
        raise UsageError(f"{where}: head: blend needs residual: true, confidence: false and at least one of "
                         f"{', '.join(AUX_DEPTHS)} in aux_inputs (the candidates it blends with the prior)")
    if out["in_channels"] == 5:
        from depthkit.models.prior import LINEAR_PRIOR, resolve_prior

        out["prior"] = resolve_prior(LINEAR_PRIOR if out["prior"] is None else out["prior"], f"{where}.prior")
    elif out["prior"] is not None:
        raise UsageError(f"{where}: prior needs in_channels: 5 (the prior is the fifth input channel)")
    if name == "ednet":
        from depthkit.models.ednet import EDNET_BLOCKS

        if out["variant"] not in EDNET_BLOCKS:
            raise UsageError(f"{where}: variant must be one of {', '.join(map(str, EDNET_BLOCKS))}, got "
                             f"{out['variant']!r}")
        width = out["base_width"]
        if isinstance(width, bool) or not isinstance(width, int) or not 1 <= width <= MAX_BASE_WIDTH:
            raise UsageError(f"{where}: base_width must be an integer from 1 to {MAX_BASE_WIDTH}, got {width!r}")
        for key, low, high in (("phi", 0.0, 8.0), ("alpha", 1.0, 4.0), ("beta", 1.0, 4.0), ("gamma", 1.0, 4.0)):
            value = out[key]
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not low <= value <= high:
                raise UsageError(f"{where}: {key} must be a number from {low:g} to {high:g}, got {value!r}")
        depth, widen, resolution = (out[k] ** out["phi"] for k in ("alpha", "beta", "gamma"))
        if width * widen > MAX_BASE_WIDTH or depth > 16 or resolution > 16:
            raise UsageError(f"{where}: the compound scaling makes the network too large (base_width × beta^phi = "
                             f"{width * widen:.0f} channels, at most {MAX_BASE_WIDTH}; alpha^phi = {depth:.3g} and "
                             f"gamma^phi = {resolution:.3g}, at most 16)")
        if not isinstance(out["skips"], bool):
            raise UsageError(f"{where}: skips must be true or false, got {out['skips']!r}")
    if name == "ma" and out["layers"] not in (18, 34, 50):
        raise UsageError(f"{where}: layers must be 18, 34 or 50, got {out['layers']!r}")
    return out


def build_network(spec: dict[str, Any]) -> nn.Module:
    """The bare network of a normalised spec: B×C×H×W (normalised) → B×1×H×W (B×2×H×W with `confidence`)."""
    outputs = 1 + (1 if spec["confidence"] else 0) + len(blend_candidates(spec))
    channels = int(spec["in_channels"]) + len(spec["aux_inputs"])
    if spec["name"] == "ednet":
        from depthkit.models.ednet import EDNet

        return EDNet(int(spec["variant"]), float(spec["phi"]), channels, int(spec["base_width"]),
                     float(spec["alpha"]), float(spec["beta"]), float(spec["gamma"]), bool(spec["skips"]), outputs)
    from depthkit.models.ma import MaResNet

    return MaResNet(int(spec["layers"]), channels, outputs)


def blend_candidates(spec: dict[str, Any]) -> list[int]:
    """Indices into `aux_inputs` of the depth-valued candidates a `blend` head weighs against the prior."""
    from depthkit.models.prior import AUX_DEPTHS

    if spec.get("head") != "blend":
        return []
    return [i for i, a in enumerate(spec["aux_inputs"]) if a in AUX_DEPTHS]


def _last_conv(net: nn.Module) -> nn.Conv2d:
    convs = [m for m in net.modules() if isinstance(m, nn.Conv2d)]
    return convs[-1]


class DepthCompletionNet(nn.Module):
    """Normalisation + network + (optional) residual over the prior; metres in, metres out."""

    rgb_mean: torch.Tensor  # buffers (register_buffer), 1×3×1×1
    rgb_std: torch.Tensor

    def __init__(self, spec: dict[str, Any]) -> None:
        super().__init__()
        self.spec = normalise_spec(spec)
        self.net = build_network(self.spec)
        norm = self.spec["normalisation"]
        self.register_buffer("rgb_mean", torch.tensor(norm["rgb_mean"], dtype=torch.float32).view(1, 3, 1, 1))
        self.register_buffer("rgb_std", torch.tensor(norm["rgb_std"], dtype=torch.float32).view(1, 3, 1, 1))
        self.relative = norm["depth_scale"] == "median"
        self.depth_scale = 1.0 if self.relative else float(norm["depth_scale"])
        self.residual = bool(self.spec["residual"])
        self.confidence = bool(self.spec["confidence"])
        self.uses_prior = int(self.spec["in_channels"]) == 5
        self.prior = self.spec["prior"]
        self.aux_inputs = list(self.spec["aux_inputs"])
        self.candidates = blend_candidates(self.spec)
        if self.residual:
            last = _last_conv(self.net)
            nn.init.zeros_(last.weight)
            if last.bias is not None:
                nn.init.zeros_(last.bias)
                if self.candidates:
                    with torch.no_grad():
                        last.bias[1:] = BLEND_INIT

    def aux_for(self, sparse: torch.Tensor) -> torch.Tensor | None:
        """B×C×H×W aux inputs of B×1×H×W sparse metres (`depthkit.models.prior.aux_inputs` per image); None without."""
        if not self.aux_inputs:
            return None
        from depthkit.models.prior import aux_inputs

        images = sparse.detach().float().cpu().numpy()[:, 0]
        return torch.stack([torch.from_numpy(aux_inputs(s, self.aux_inputs)) for s in images]).to(sparse.device)

    def forward(self, rgb: torch.Tensor, sparse: torch.Tensor, prior: torch.Tensor | None = None,
                parts: bool = False, aux: torch.Tensor | None = None) -> Any:
        """rgb B×3×H×W in [0, 1]; sparse, prior B×1×H×W metres → B×1×H×W metres (`parts`: `forward_parts`' dict).

        `aux` B×C×H×W: `depthkit.models.prior.aux_inputs` of the samples, for models with `aux_inputs`.
        """
        out = self.forward_parts(rgb, sparse, prior, aux)
        return out if parts else out["depth"]

    def forward_parts(self, rgb: torch.Tensor, sparse: torch.Tensor, prior: torch.Tensor | None = None,
                      aux: torch.Tensor | None = None) -> dict[str, torch.Tensor]:
        """{"depth", "scale"} and, for residual models, "correction" (metres) and "confidence" (0-1, with `confidence`)
        or "blend" (B×K×H×W weights of the prior and the candidates, with `head: blend`).

        `scale` (B×1×1×1 or a float) is what depths were divided by: the per-image sample
        median for relative models, else `depth_scale`.
        """
        scale = sample_median(sparse) if self.relative else self.depth_scale
        parts = [(rgb - self.rgb_mean) / self.rgb_std, sparse / scale]
        if self.uses_prior:
            if prior is None:
                raise ValueError("this model takes a dense prior (in_channels = 5)")
            parts.append(prior / scale)
        if self.aux_inputs:
            if aux is None or aux.shape[1] != len(self.aux_inputs):
                raise ValueError(f"this model takes aux inputs {self.aux_inputs} (B×{len(self.aux_inputs)}×H×W)")
            from depthkit.models.prior import AUX_DEPTHS

            parts += [aux[:, i:i + 1] / scale if a in AUX_DEPTHS else aux[:, i:i + 1]
                      for i, a in enumerate(self.aux_inputs)]
        y = self.net(torch.cat(parts, dim=1))
        if not self.residual:
            return {"depth": y * scale, "scale": scale}
        correction = y[:, :1] * scale
        if self.candidates:
            assert prior is not None and aux is not None  # blend heads take both (normalise_spec)
            cands = torch.cat([prior] + [aux[:, i:i + 1] for i in self.candidates], dim=1)
            weights = torch.softmax(torch.cat([torch.zeros_like(y[:, :1]), y[:, 1:]], dim=1), dim=1)
            return {"depth": (weights * cands).sum(dim=1, keepdim=True) + correction, "correction": correction,
                    "blend": weights, "scale": scale}
        if not self.confidence:
            return {"depth": prior + correction, "correction": correction, "scale": scale}
        weight = torch.sigmoid(y[:, 1:2])
        return {"depth": prior + weight * correction, "correction": correction, "confidence": weight, "scale": scale}


def sample_median(sparse: torch.Tensor) -> torch.Tensor:
    """B×1×1×1 median of each image's samples (sparse > 0), metres; 1 for an image without samples.

    >>> s = torch.zeros(2, 1, 2, 2); s[0, 0, 0, :] = torch.tensor([2.0, 4.0]); s[0, 0, 1, 0] = 3.0
    >>> sample_median(s).flatten().tolist()
    [3.0, 1.0]
    """
    values = torch.where(sparse > 0, sparse, torch.full_like(sparse, float("nan"))).flatten(1)
    return values.nanmedian(dim=1).values.nan_to_num(nan=1.0).view(-1, 1, 1, 1)


def count_parameters(model: nn.Module) -> int:
    """Number of trainable parameters."""
    return sum(p.numel() for p in model.parameters() if p.requires_grad)


#: Most parameters a training run builds: EDNet-44 at base_width 1024 has 7.4 G (30 GB of float32 weights before
#: gradients and optimiser state), an out-of-memory kill; the shipped models have 0.1 to 32 M.
MAX_TRAIN_PARAMETERS = 500_000_000


def meta_model(spec: dict[str, Any]) -> DepthCompletionNet:
    """The model of `spec` on torch's meta device: every parameter's shape, no memory (checks before building)."""
    import torch

    with torch.device("meta"):
        return DepthCompletionNet(spec)


def check_trainable_size(spec: dict[str, Any], where: str = "model") -> int:
    """The parameter count of `spec`'s model; a `UsageError` above `MAX_TRAIN_PARAMETERS`."""
    n = count_parameters(meta_model(spec))
    if n > MAX_TRAIN_PARAMETERS:
        raise UsageError(f"{where}: the network has {n / 1e6:,.0f} M parameters, above the "
                         f"{MAX_TRAIN_PARAMETERS / 1e6:.0f} M a training run allows ({n * 16 / 1e9:,.0f} GB for its "
                         "weights, gradients and optimiser state); lower base_width, variant or phi")
    return n
