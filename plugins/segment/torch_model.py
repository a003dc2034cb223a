"""`segment.torch-model`: run a user-supplied segmentation network (no code to write).

`path` is either a TorchScript file (`torch.jit.save`), an exported program
(`torch.export.save`, a `.pt2` file; export it for the image size you run), or
— with `arch` — a
weights file (a `state_dict` saved with `torch.save`) for a
`torchvision.models.segmentation` architecture (e.g. `deeplabv3_resnet50`,
`lraspp_mobilenet_v3_large`) built with `num_classes`.

The network gets a 1×3×H×W float tensor (RGB in [0, 1], then `(x - mean) / std`)
and must return per-class scores 1×K×h×w (a tensor, a dict with `out` as
torchvision models do, or a tuple whose first item is that); scores of another
size are resized bilinearly to H×W. A 1×h×w / h×w integer class map is also
accepted (resized nearest). Class index c becomes object id c + 1 (so every
class is an object) except the `background` class, which becomes 0 (no
object); `names` / `names_file` map class index -> name and end up as
`frame.label_names` keyed by object id. `frame.aux["label_classes"]` maps
object id -> class index.
"""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from depthkit.errors import DataError, UsageError, cause_line
from depthkit.frame import Frame
from depthkit.plugin import Param, Plugin
from depthkit.registry import register

_CACHE: dict[tuple, object] = {}
#: Most classes a network may have: object ids are class + 1 and a label PNG holds up to 65535.
MAX_CLASSES = 65535


def _one_line(err: BaseException) -> str:
    text = cause_line(err)
    return text if len(text) <= 200 else text[:197] + "..."


def load_network(path: str, arch: str | None, num_classes: int, device: str, where: str):
    """The network in eval mode on `device` (cached per file, architecture and device)."""
    import torch

    p = Path(path)
    if p.is_dir():
        raise DataError(f"{where}: network file {p} is a folder, not a file")
    if not p.is_file():
        raise DataError(f"{where}: network file {p} not found")
    key = (str(p.resolve()), p.stat().st_mtime, arch, num_classes, device)
    if key in _CACHE:
        return _CACHE[key]
    if arch is None and p.suffix.lower() == ".pt2":
        import logging
        import zipfile

        if not zipfile.is_zipfile(p):  # torch.export.load would log a whole traceback before raising
            raise DataError(f"{where}: {p} is not a torch.export program (not a .pt2 zip archive)")
        export_log = logging.getLogger("torch.export")
        level = export_log.level
        export_log.setLevel(logging.CRITICAL)
        try:
            net = torch.export.load(str(p)).module().to(device)
        except Exception as err:
            raise DataError(f"{where}: {p} is not a torch.export program [{_one_line(err)}]") from None
        finally:
            export_log.setLevel(level)
        _CACHE.clear()
        _CACHE[key] = net
        return net
    if arch is None:
        import warnings

        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", DeprecationWarning)
                net = torch.jit.load(str(p), map_location=device)
        except Exception as err:  # torch raises RuntimeError/ValueError/pickle errors for non-TorchScript files
            raise DataError(f"{where}: {p} is not a TorchScript network (save one with torch.jit.save, "
                            f"or give arch: for a weights file) [{_one_line(err)}]") from None
    else:
        try:
            import torchvision.models.segmentation as tvseg
        except ImportError:
            raise UsageError(f"{where}: arch '{arch}' needs torchvision, which is not installed "
                             "(pass a TorchScript file without arch instead)") from None
        builder = getattr(tvseg, arch, None)
        if builder is None or not callable(builder) or arch.startswith("_"):
            known = [n for n in dir(tvseg) if n[0].islower() and "_" in n and callable(getattr(tvseg, n))]
            raise UsageError(f"{where}: unknown torchvision segmentation architecture '{arch}' "
                             f"(known: {', '.join(sorted(known))})")
        try:
            net = builder(weights=None, weights_backbone=None, num_classes=num_classes, aux_loss=None)
        except TypeError:
            net = builder(weights=None, weights_backbone=None, num_classes=num_classes)
        try:
            state = torch.load(str(p), map_location=device, weights_only=True)
            if isinstance(state, dict) and "state_dict" in state and isinstance(state["state_dict"], dict):
                state = state["state_dict"]
            net.load_state_dict(state, strict=False) if _only_aux_missing(net, state) else net.load_state_dict(state)
        except Exception as err:
            raise DataError(f"{where}: {p} does not hold weights for {arch} with {num_classes} classes "
                            f"[{_one_line(err)}]") from None
        net = net.to(device)
    net.eval()
    _CACHE.clear()  # keep one network in memory
    _CACHE[key] = net
    return net


def _only_aux_missing(net, state) -> bool:
    """True when the checkpoint only lacks/has the auxiliary classifier head (torchvision aux_loss)."""
    if not isinstance(state, dict):
        return False
    have, want = set(state), set(net.state_dict())
    return bool(have) and all(k.startswith("aux_classifier.") for k in have ^ want)


def class_map(output, shape: tuple[int, int], where: str, scored: list[int] | None = None) -> np.ndarray:
    """H×W int class indices from a network output (scores 1×K×h×w or an integer class map); K is appended to
    `scored` (when given) for scores."""
    import torch

    if isinstance(output, dict):
        if "out" not in output:
            raise DataError(f"{where}: the network returned a dict without 'out' (keys: {', '.join(map(str, output))})")
        output = output["out"]
    if isinstance(output, (tuple, list)) and output:
        output = output[0]
    if not isinstance(output, torch.Tensor):
        raise DataError(f"{where}: the network returned {type(output).__name__}, expected a tensor of class scores")
    out = output.detach()
    h, w = shape
    if out.dtype in (torch.int8, torch.int16, torch.int32, torch.int64, torch.uint8):
        if out.dim() == 3 and out.shape[0] == 1:
            out = out[0]
        if out.dim() != 2:
            raise DataError(f"{where}: an integer class map must be 1×H×W or H×W, got {tuple(out.shape)}")
        out = torch.nn.functional.interpolate(out[None, None].float(), size=(h, w), mode="nearest")[0, 0]
        return out.round().to(torch.int64).cpu().numpy()
    if out.dim() != 4 or out.shape[0] != 1 or out.shape[1] < 1:
        raise DataError(f"{where}: expected class scores of shape 1×K×H×W, the network returned {tuple(out.shape)}")
    out = out.float()
    if scored is not None:
        scored.append(int(out.shape[1]))
    if not torch.isfinite(out).all():
        raise DataError(f"{where}: the network returned NaN or infinite scores")
    if tuple(out.shape[2:]) != (h, w):
        out = torch.nn.functional.interpolate(out, size=(h, w), mode="bilinear", align_corners=False)
    return out[0].argmax(0).cpu().numpy()


@register("segment")
class TorchModel(Plugin):
    """A user's segmentation network: TorchScript file, or torchvision architecture + weights file."""

    name = "torch-model"
    requires = ("rgb",)
    provides = ("labels",)
    lazy_imports = ("torch",)
    params = (
        Param("path", str, "", "TorchScript file, a torch.export program (.pt2), or a state_dict file when 'arch' "
                                "is given"),
        Param("arch", str, None, "torchvision.models.segmentation builder (e.g. deeplabv3_resnet50)", optional=True),
        Param("num_classes", int, 21, "classes of the architecture (with arch)", minimum=1, maximum=MAX_CLASSES),
        Param("names", dict, None, "class index -> name", optional=True),
        Param("names_file", str, None, "JSON file of class index -> name", optional=True),
        Param("background", int, None, "class index that means 'no object' (label 0)", optional=True, minimum=0,
              maximum=MAX_CLASSES),
        Param("components", bool, False, "split each class into connected components (one object each)"),
        Param("min_size", int, 1, "with components: drop components smaller than this (pixels)", minimum=1,
              maximum=10**9),
        Param("mean", list, [0.485, 0.456, 0.406], "per-channel mean subtracted from RGB in [0, 1]"),
        Param("std", list, [0.229, 0.224, 0.225], "per-channel divisor after the mean"),
        Param("device", str, "cpu", "torch device: cpu, cuda, cuda:N or auto"),
    )

    @classmethod
    def check_params(cls, params) -> None:
        from depthkit.segmentation import check_min_size, parse_label_names

        where = cls.qualified_name()
        if not params.get("path"):
            raise UsageError(f"{where}: parameter 'path' is required (a TorchScript or weights file)")
        check_min_size(params, where)
        default = next(p.default for p in cls.params if p.name == "num_classes")
        if params.get("arch") is None and params["num_classes"] != default:
            raise UsageError(f"{where}: parameter 'num_classes' ({params['num_classes']}) applies with arch only (a "
                             "TorchScript network has its own classes); set arch, or leave num_classes out")
        if params.get("arch") is not None and params.get("background") is not None \
                and params["background"] >= params["num_classes"]:
            raise UsageError(f"{where}: parameter 'background' ({params['background']}) is not a class of the "
                             f"network: classes are 0 to {params['num_classes'] - 1} (num_classes "
                             f"{params['num_classes']})")
        cls._norm(params, where)
        parse_label_names(params.get("names"), None, where)
        from depthkit.models.device import check_device_name

        check_device_name(params.get("device"), f"{where}: parameter 'device'")

    def check_files(self) -> None:
        """Load the network (once per process): a bad file is refused before any work."""
        self._network()

    def check_frame(self, frame: Frame) -> None:
        self._network()

    def _network(self):
        from depthkit.models.device import resolve_device

        where = self.qualified_name()
        device = resolve_device(self["device"], f"{where}: parameter 'device'")
        return load_network(self["path"], self["arch"], self["num_classes"], device, where), device

    def run(self, frame: Frame) -> None:
        import torch

        from depthkit.segmentation import objects_from_classes, parse_label_names

        where = self.qualified_name()
        mean, std = self._norm(self.params_values, where)
        net, device = self._network()
        x = torch.from_numpy(np.ascontiguousarray(frame.rgb)).to(device).permute(2, 0, 1)[None].float() / 255.0
        x = (x - torch.tensor(mean, device=device).view(1, 3, 1, 1)) / torch.tensor(std, device=device).view(1, 3, 1, 1)
        try:
            with torch.inference_mode():
                output = net(x)
        except Exception as err:
            raise DataError(f"{where}: running the network on a 1×3×{frame.shape[0]}×{frame.shape[1]} image failed "
                            f"[{_one_line(err)}]") from None
        scored: list[int] = []
        classes = class_map(output, frame.shape, where, scored)
        if scored and self["background"] is not None and self["background"] >= scored[0]:  # it changed nothing
            raise DataError(f"{where}: parameter 'background' ({self['background']}) is not a class of the network: "
                            f"it scores {scored[0]} classes (0 to {scored[0] - 1})")
        if classes.min() < 0:
            raise DataError(f"{where}: the network returned negative class indices")
        ids = classes.astype(np.int64) + 1
        if self["background"] is not None:
            ids[classes == self["background"]] = 0
        names = parse_label_names(self["names"], self["names_file"], where)
        objects, object_names = objects_from_classes(ids.astype(np.int32), {c + 1: n for c, n in names.items()},
                                                     self["components"], self["min_size"])
        frame.set_labels(objects, object_names)
        present = np.unique(objects)
        flat_ids = ids.ravel()
        first = {int(o): int(flat_ids[np.flatnonzero(objects.ravel() == o)[0]]) - 1 for o in present if o > 0}
        frame.aux["label_classes"] = first
        frame.log["objects"] = len(first)

    @staticmethod
    def _norm(params: dict, where: str) -> tuple[list[float], list[float]]:
        out = []
        for key in ("mean", "std"):
            vals = params[key]
            try:
                if isinstance(vals, str) or any(isinstance(x, bool) or not isinstance(x, (int, float)) for x in vals):
                    raise TypeError
                vals = [float(x) for x in vals]
            except (TypeError, ValueError):
                raise UsageError(f"{where}: '{key}' must be three numbers") from None
            if not all(math.isfinite(x) for x in vals):
                raise UsageError(f"{where}: '{key}' must be three finite numbers, got {vals}")
            if len(vals) != 3 or (key == "std" and min(vals) <= 0):
                raise UsageError(f"{where}: '{key}' must be three numbers{' > 0' if key == 'std' else ''}")
            out.append(vals)
        return out[0], out[1]
