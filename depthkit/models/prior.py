"""The weight-free dense prior fed to 5-channel models, and the check that a pipeline feeds the right one.

A model's `prior` (in its spec, so inside every checkpoint) is the list of weight-free
stages whose output is its fifth input channel, each with every parameter resolved:
```
[{"stage": "segment", "plugin": "felzenszwalb", "params": {"scale": 200.0, "sigma": 0.8, "min_size": 50}},
 {"stage": "predict", "plugin": "guided", "params": {"use": "labels", ...}}]
```
The last stage is a predictor (it writes `depth_pred`); earlier ones (segment, edge) give
it what it reads. `compute_prior` runs those stages on a fresh frame (the trainer's prior
cache and `predict.ednet` without an earlier predictor use it). In a pipeline, every
plugin records which stage wrote each field (`frame.aux["provenance"]`, see
`depthkit.plugin.Plugin.__call__`), and `check_prior_source` refuses, in one line naming
both, a frame whose `depth_pred` (or the labels / edges it was built from) came from
other stages or other parameters than the model was trained with.
"""
from __future__ import annotations

from typing import Any

import numpy as np

from depthkit.errors import DataError, UsageError

#: The prior of 5-channel models whose spec names none (every checkpoint before the `prior` key).
LINEAR_PRIOR: list[dict[str, Any]] = [{"stage": "predict", "plugin": "linear", "params": {}}]


def dense_prior(sparse: np.ndarray) -> np.ndarray:
    """H×W float32 metres: Delaunay-linear interpolation of the samples (sparse > 0), nearest outside.

    >>> s = np.zeros((3, 3), np.float32); s[0, 0] = s[0, 2] = 1; s[2, 0] = s[2, 2] = 3
    >>> dense_prior(s)[1].tolist()
    [2.0, 2.0, 2.0]
    """
    from depthkit.interpolation import linear_fill

    v, u = np.nonzero(sparse > 0)
    return linear_fill(u, v, sparse[v, u], sparse.shape)


#: Extra input channels a prior-fed model can compute from its own samples (`aux_inputs` in its spec):
#: the other weight-free predictions (metres) and the distance to the nearest sample.
AUX_INPUTS: tuple[str, ...] = ("linear", "nearest", "distance")
#: The aux inputs that are depths (divided by the model's depth scale; candidates of a `blend` head).
AUX_DEPTHS: tuple[str, ...] = ("linear", "nearest")


def aux_inputs(sparse: np.ndarray, names: list[str] | tuple[str, ...]) -> np.ndarray:
    """C×H×W float32 extra channels from the samples (sparse > 0, metres), one per name of `AUX_INPUTS`.

    `linear`: `dense_prior` (Delaunay-linear, nearest outside the hull), metres; `nearest`: the
    nearest sample's depth, metres; `distance`: pixels to the nearest sample divided by the mean
    sample spacing sqrt(H·W / N) (so ~1 between samples whatever N is).

    >>> s = np.zeros((3, 4), np.float32); s[0, 0] = 1; s[2, 3] = 3
    >>> a = aux_inputs(s, ["nearest", "distance"]); a.shape, a[0, 0, 1], a[0, 2, 2]
    ((2, 3, 4), 1.0, 3.0)
    """
    from scipy.ndimage import distance_transform_edt

    sparse = np.asarray(sparse, np.float32)
    mask = sparse > 0
    if not mask.any():
        raise DataError("aux inputs: no sparse samples")
    out = []
    if "nearest" in names or "distance" in names:
        dist, (iv, iu) = distance_transform_edt(~mask, return_indices=True)
    for name in names:
        if name == "linear":
            out.append(dense_prior(sparse))
        elif name == "nearest":
            out.append(sparse[iv, iu])
        elif name == "distance":
            spacing = np.sqrt(sparse.size / float(np.count_nonzero(mask)))
            out.append((dist / spacing).astype(np.float32))
        else:
            raise ValueError(f"unknown aux input {name!r} (accepted: {', '.join(AUX_INPUTS)})")
    return np.stack(out).astype(np.float32, copy=False)


def resolve_prior(stages: Any, where: str = "model.prior") -> list[dict[str, Any]]:
    """The prior's stages with every plugin parameter resolved (defaults filled, types checked).

    Accepts a list of `{stage, plugin, params}` mappings (or `"stage.plugin"` strings); the
    last must be a predict stage. Raises a one-line `UsageError` naming `where`.

    >>> resolve_prior(["predict.linear"])
    [{'stage': 'predict', 'plugin': 'linear', 'params': {}}]
    """
    from depthkit.registry import get

    if isinstance(stages, (str, dict)):
        stages = [stages]
    if not isinstance(stages, list) or not stages:
        raise UsageError(f"{where}: expected a list of stages ({{stage, plugin, params}}), got {stages!r}")
    out = []
    for i, entry in enumerate(stages, start=1):
        if isinstance(entry, str) and "." in entry:
            entry = {"stage": entry.split(".", 1)[0], "plugin": entry.split(".", 1)[1]}
        if (not isinstance(entry, dict) or not {"stage", "plugin"} <= set(entry)
                or set(entry) - {"stage", "plugin", "params"}):
            raise UsageError(f"{where}: stage {i} must be a mapping with stage, plugin and optional params, got "
                             f"{entry!r}")
        stage, plugin = str(entry["stage"]), str(entry["plugin"])
        if stage not in ("segment", "edge", "predict"):
            raise UsageError(f"{where}: stage {i} is a {stage} stage; a prior is built from segment, edge and predict "
                             "stages only")
        cls = get(stage, plugin)
        params = cls.validate_params(dict(entry.get("params") or {}))
        out.append({"stage": stage, "plugin": plugin, "params": params})
    if out[-1]["stage"] != "predict":
        raise UsageError(f"{where}: the last stage must be a predictor (it gives the prior), got "
                         f"{out[-1]['stage']}.{out[-1]['plugin']}")
    return out


def describe(entry: dict[str, Any] | None) -> str:
    """`stage.plugin(k=v, ...)` for messages; `nothing` for None.

    >>> describe({"stage": "predict", "plugin": "guided", "params": {"use": "labels"}})
    'predict.guided(use=labels)'
    """
    if entry is None:
        return "nothing"
    params = ", ".join(f"{k}={v}" for k, v in sorted((entry.get("params") or {}).items()))
    return f"{entry['stage']}.{entry['plugin']}({params})"


def describe_prior(stages: list[dict[str, Any]]) -> str:
    return " → ".join(describe(s) for s in stages)


def build_prior(stages: list[dict[str, Any]]) -> list[Any]:
    """The prior's plugins, instantiated once (reuse them across frames)."""
    from depthkit.registry import get

    return [get(s["stage"], s["plugin"])(**s["params"]) for s in stages]


def compute_prior(plugins: list[Any], rgb: np.ndarray, sparse: np.ndarray, intrinsics: Any = None) -> np.ndarray:
    """H×W float32 metres: the prior's plugins run on a fresh frame of `rgb` (H×W×3 uint8) and `sparse` (H×W metres)."""
    from depthkit.camera import Intrinsics
    from depthkit.frame import Frame

    h, w = sparse.shape
    if intrinsics is None or (intrinsics.height, intrinsics.width) != (h, w):
        # a placeholder camera (f = the longer side, ~53 degrees): `Intrinsics` refuses f below 1/1000 of the
        # longer side, so f = w failed a tall image (3x4000: fx=3) and a valid frame died in the prior
        f = float(max(w, h))
        intrinsics = Intrinsics(fx=f, fy=f, cx=w / 2.0, cy=h / 2.0, width=w, height=h)
    frame = Frame(rgb=np.ascontiguousarray(rgb), sparse=np.asarray(sparse, np.float32), intrinsics=intrinsics)
    for plugin in plugins:
        plugin(frame)
    if frame.depth_pred is None:
        raise DataError(f"prior: {plugins[-1].qualified_name()} produced no depth_pred")
    return frame.depth_pred


def _fields_of(entry: dict[str, Any]) -> tuple[str, ...]:
    from depthkit.registry import get

    return tuple(get(entry["stage"], entry["plugin"]).provides)


def check_prior_source(frame: Any, stages: list[dict[str, Any]], where: str) -> None:
    """Raise a one-line `DataError` unless the frame's `depth_pred` (and what it was built from) came from `stages`.

    Every field a prior stage provides (`labels` of its segmenter, `edges`, `depth_pred`) must
    have been written by that plugin with exactly those parameters.
    """
    provenance = frame.aux.get("provenance", {})
    for entry in stages:
        for name in _fields_of(entry):
            got = provenance.get(name)
            if (got is None or got["stage"] != entry["stage"] or got["plugin"] != entry["plugin"]
                    or got["params"] != entry["params"]):
                fed = describe(provenance.get("depth_pred"))
                if got is not None and name != "depth_pred":
                    fed = f"{fed} with {name} from {describe(got)}"
                raise DataError(f"{where}: was trained on the prior {describe_prior(stages)}, but the pipeline feeds "
                                f"it {fed}; use the prior it was trained with or retrain")
