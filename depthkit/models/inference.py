"""Running a trained checkpoint on one frame, and the shared body of the `ednet` / `ma` predict plugins.

A prior-fed model takes its prior from the frame when an earlier pipeline stage predicted
one (it must be the prior the model was trained with: `depthkit.models.prior.check_prior_source`),
else it computes that prior itself.

Loaded models are cached per (file, modification time, device), so a pipeline over many
frames reads the checkpoint once.
"""
from __future__ import annotations

import logging
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from depthkit.arrays import median_ratio
from depthkit.frame import Frame
from depthkit.plugin import Param, Plugin
from depthkit.shipped import shipped_root

_CACHE: dict[tuple[str, float, str, str | None], tuple[Any, dict[str, Any]]] = {}
#: The model shipped with depthkit (used when `checkpoint` is empty and the file exists): samples/models/ in a
#: checkout, depthkit/pipelines/models/ in an installed wheel (see depthkit.shipped).
SHIPPED_EDNET = shipped_root() / "models" / "ednet32-nyu-small.pt"


def cached_model(path: str | Path, expect: str | None, device: str) -> tuple[Any, dict[str, Any]]:
    """`load_model` once per (file, mtime, device)."""
    from depthkit.models.checkpoint import check_checkpoint_path, load_model

    p = Path(path)
    check_checkpoint_path(p)
    key = (str(p.resolve()), p.stat().st_mtime, device, expect)
    if key not in _CACHE:
        _CACHE[key] = load_model(p, expect, device)
    return _CACHE[key]


def predict_depth(model: Any, rgb: np.ndarray, sparse: np.ndarray, device: str = "cpu",
                  prior: np.ndarray | None = None) -> np.ndarray:
    """H×W float32 metres (≥ 0) from H×W×3 uint8 RGB and H×W sparse metres; any image size.

    Prior-fed models take `prior` (H×W metres, the output of the model's prior stages);
    when it is None it is computed here with `depthkit.models.prior.compute_prior`.
    """
    return predict_parts(model, rgb, sparse, device, prior)["depth"]


def predict_parts(model: Any, rgb: np.ndarray, sparse: np.ndarray, device: str = "cpu",
                  prior: np.ndarray | None = None) -> dict[str, np.ndarray]:
    """{"depth"}, for prior-fed models {"prior"} (the one it corrected) and, for confidence models, {"confidence"}:
    H×W float32 arrays (see `predict_depth`)."""
    import torch

    prior_t = None
    if getattr(model, "uses_prior", False):
        if prior is None:
            from depthkit.models.prior import build_prior, compute_prior

            prior = compute_prior(build_prior(model.prior), rgb, sparse)
        prior_t = torch.from_numpy(np.ascontiguousarray(prior, np.float32))[None, None].to(device)
    x = torch.from_numpy(np.ascontiguousarray(rgb.transpose(2, 0, 1))).float()[None].to(device) / 255.0
    s = torch.from_numpy(np.ascontiguousarray(sparse, np.float32))[None, None].to(device)
    with torch.no_grad():
        parts = model.forward_parts(x, s, prior_t, model.aux_for(s))
    out = {"depth": parts["depth"].clamp(min=0)[0, 0].float().cpu().numpy()}
    if prior is not None:
        out["prior"] = np.asarray(prior, np.float32)
    if "confidence" in parts:
        out["confidence"] = parts["confidence"][0, 0].float().cpu().numpy()
    return out


def keep_prior_where_lost(parts: dict[str, np.ndarray], where: str) -> np.ndarray:
    """The network's depth of `parts` (`predict_parts`), with the prior kept at pixels where the prior has depth and
    the network's is 0 (a correction deeper than the depth itself, clamped: samples spanning 1 mm to 100 m turned
    half the near object into pixels of no depth, holes in the dense map and its meshes, without a word).

    One warning line, starting with `where`, says how many pixels kept the prior, or have no depth at all.
    """
    depth = parts["depth"]
    lost = depth <= 0
    if not lost.any():
        return depth
    prior = parts.get("prior")
    kept = lost & (prior > 0) if prior is not None else np.zeros_like(lost)
    if prior is not None and kept.any():
        depth = np.where(kept, prior, depth).astype(np.float32)
    left = int(np.count_nonzero(lost & ~kept))
    fate = "they have no depth" if not kept.any() else \
        "they keep the prior's depth" + (f" ({left} without one have no depth)" if left else "")
    logging.getLogger("depthkit").warning(
        "%s: the network's depth is 0 or below at %d of %d pixels (a correction larger than the depth there: "
        "samples spanning orders of magnitude?); %s", where, int(lost.sum()), lost.size, fate)
    return depth


#: A learned prediction whose median ratio to the samples (at their pixels) lies beyond this factor either way
#: gets one warning line: the network takes the samples as input, so a trained one meets them within a few per cent.
SAMPLE_RATIO_WARN = 2.0


class CheckpointPredictor(Plugin):
    """Base of the checkpoint-driven predict plugins; subclasses set `name` and `architecture`."""

    architecture: ClassVar[str] = ""
    requires = ("rgb", "sparse")
    provides = ("depth_pred",)
    uses = ("depth_pred",)  # an earlier predictor's map is the prior of a model trained with one
    params = (
        Param("checkpoint", str, "",
              "checkpoint file written by `depthkit train` (architecture and normalisation inside)"),
        Param("device", str, "auto", "auto, cpu, cuda or cuda:N"),
    )

    def checkpoint_path(self) -> Path:
        if self["checkpoint"]:
            return Path(self["checkpoint"])
        from depthkit.errors import UsageError

        raise UsageError(f"{self.qualified_name()}: parameter 'checkpoint' is required (a file written by depthkit "
                         "train)")

    @classmethod
    def check_params(cls, params: dict[str, Any]) -> None:
        from depthkit.models.device import check_device_name

        check_device_name(params.get("device"), f"{cls.qualified_name()}: parameter 'device'")

    def check_files(self) -> None:
        """Load the checkpoint (once per process): a bad file is refused before any work."""
        self._model()

    def check_frame(self, frame: Frame) -> None:
        self._model()

    def _model(self) -> tuple[Any, dict[str, Any], str, Path]:
        """(model, checkpoint info, device, checkpoint path): loaded once per process (`cached_model`)."""
        from depthkit.models.device import resolve_device

        device = resolve_device(self["device"], f"{self.qualified_name()}: parameter 'device'")
        path = self.checkpoint_path()
        model, info = cached_model(path, self.architecture, device)
        return model, info, device, path

    def warm_up(self) -> None:
        """Import torch and load the checkpoint now, so the first frame does not pay them."""
        self._model()

    def run(self, frame: Frame) -> None:
        model, info, device, path = self._model()
        prior = None
        if model.uses_prior and frame.depth_pred is not None:  # fed by an earlier stage: must be the trained prior
            from depthkit.models.prior import check_prior_source

            check_prior_source(frame, model.prior, f"{self.qualified_name()}: checkpoint {path}")
            prior = frame.depth_pred
        # the trusted samples only, when an earlier (robust) stage weighed them (frame.sample_weight)
        parts = predict_parts(model, frame.rgb, frame.trusted_sparse, device, prior)
        for part, what in (("depth", "prediction"), ("confidence", "confidence map")):
            bad = int(np.count_nonzero(~np.isfinite(parts[part]))) if part in parts else 0
            if bad:  # finite weights can still overflow float32 on an input: name the checkpoint, not depth_pred
                from depthkit.errors import DataError

                raise DataError(f"{self.qualified_name()}: checkpoint {path}: the network's {what} holds {bad} NaN "
                                f"or infinite value(s) on frame {frame.name} (its weights overflow float32 on this "
                                "input); retrain it or use another checkpoint")
        frame.set_depth_pred(keep_prior_where_lost(parts, f"{frame.name}: {self.qualified_name()}: checkpoint {path}"))
        ratio = median_ratio(np.asarray(frame.depth_pred), frame.trusted_sparse)
        if ratio is not None:
            frame.log[f"{self.name}_sample_ratio"] = round(ratio, 4)
            if not 1 / SAMPLE_RATIO_WARN <= ratio <= SAMPLE_RATIO_WARN:
                logging.getLogger("depthkit").warning(
                    "%s: %s: checkpoint %s: the network's depth is a median %.3g times the samples' at their pixels "
                    "(a model trained on other scenes, in another depth unit or too briefly?); only the stages "
                    "after it that fit the samples correct that", frame.name, self.qualified_name(), path, ratio)
        if "confidence" in parts:
            frame.aux[f"{self.name}_confidence"] = parts["confidence"]
        frame.log[f"{self.name}_checkpoint"] = str(path)
        frame.log[f"{self.name}_epoch"] = int(info.get("epoch", 0))
