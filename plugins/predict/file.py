"""`predict.file`: load a prediction made elsewhere (any network) so it can feed the later stages.

`path` is a .npy (H×W float metres) or a 16-bit depth PNG (value / `scale` =
metres; scale is a number or nyu/mm/tum/kitti). `{name}` in the path is
replaced by the frame name, so one pipeline can evaluate a folder of
predictions over a dataset. Zeros are "no value": kept as 0, or filled from
the nearest valid pixel with `fill: true`. A prediction deeper than `max_depth`
(default 1000 m, as `--max-depth` for the samples) is refused: a .npy in
millimetres, or a PNG read at the wrong `scale`, usually.
"""
from __future__ import annotations

import numpy as np

from depthkit.errors import DataError
from depthkit.frame import Frame
from depthkit.io.images import DEFAULT_MAX_DEPTH
from depthkit.plugin import Param, Plugin
from depthkit.registry import register


@register("predict")
class FilePredictor(Plugin):
    """Load an external prediction (.npy metres or depth PNG with a scale); `{name}` = frame name."""

    name = "file"
    requires = ()
    provides = ("depth_pred",)
    params = (
        Param("path", str, "", "prediction file (.npy metres or 16-bit PNG); '{name}' = frame name"),
        Param("scale", str, "1000", "PNG value / scale = metres (number or nyu, mm, tum, kitti)"),
        Param("fill", bool, False, "fill zero (invalid) pixels from the nearest valid pixel"),
        Param("max_depth", float, DEFAULT_MAX_DEPTH, "refuse a prediction deeper than this many metres (a wrong "
              "unit or scale, usually)", minimum=0.001),
    )

    @classmethod
    def check_params(cls, params) -> None:
        from depthkit.errors import UsageError
        from depthkit.io.images import parse_scale

        where = cls.qualified_name()
        if not params.get("path"):
            raise UsageError(f"{where}: parameter 'path' is required (a .npy or depth PNG file)")
        parse_scale(params.get("scale"), option=f"{where}: parameter 'scale'")

    _held: tuple | None = None  # ((path, id(frame)), depth) read by check_frame for run

    def check_files(self) -> None:
        """A path without `{name}` is one file for every frame: read it once before a dataset run."""
        if "{name}" not in self["path"]:
            from depthkit.io.images import read_depth

            self._check_scale_applies(self["path"])
            self._check_range(self["path"], read_depth(self["path"], scale=self["scale"], what="prediction"))

    def _check_scale_applies(self, path: str) -> None:
        """A `UsageError` for a `scale` other than the default given with a float .npy (metres, read as they are):
        `scale: 5000` was ignored without a word."""
        from pathlib import Path

        from depthkit.errors import UsageError
        from depthkit.io.images import is_float_npy, parse_scale

        default = next(p.default for p in self.params if p.name == "scale")
        if parse_scale(self["scale"]) != parse_scale(default) and Path(path).is_file() and is_float_npy(Path(path)):
            raise UsageError(f"{self.qualified_name()}: parameter 'scale' ({self['scale']}) applies to a depth PNG or "
                             f"an integer .npy; {path} is a float .npy, whose values are metres (drop 'scale', or "
                             "save the depths in metres)")

    def _check_range(self, path: str, depth: np.ndarray) -> None:
        """A `DataError` naming `path` when it holds no depth, or a depth above `max_depth` (a wrong unit)."""
        where = self.qualified_name()
        if not (depth > 0).any():
            raise DataError(f"{where}: {path} holds no depth (every pixel is 0 = no value)"
                            + (", nothing to fill from" if self["fill"] else ""))
        deepest = float(depth.max())
        if deepest > self["max_depth"]:
            v, u = np.unravel_index(int(np.argmax(depth)), depth.shape)
            how = "a float .npy holds metres, an integer one value / 'scale'" if str(path).lower().endswith(".npy") \
                else f"read as PNG value / {self['scale']}, see parameter 'scale'"
            raise DataError(f"{where}: {path}: depth {deepest:.6g} m at pixel (u={u}, v={v}) is above max_depth "
                            f"{self['max_depth']:g} m ({how}); check its unit (millimetres?) or scale, or raise "
                            "max_depth")

    def check_frame(self, frame: Frame) -> None:
        """Read and check the frame's prediction file before any stage runs (`run` uses what was read)."""
        self._held = None
        self._read(frame)

    def _read(self, frame: Frame) -> tuple[str, np.ndarray]:
        from depthkit.io.images import read_depth

        path = self["path"].replace("{name}", frame.name)
        held = getattr(self, "_held", None)
        if held is not None and held[0] == (path, id(frame)):
            return path, held[1]
        from depthkit.io.frames import at_frame_size, resized_note

        self._check_scale_applies(path)
        # a prediction of the input size follows --max-side (nearest: no depth mixed across an edge)
        depth = at_frame_size(read_depth(path, scale=self["scale"], what="prediction"), frame.log.get("resized"),
                              frame.shape)
        if depth.shape != frame.shape:
            raise DataError(f"{self.qualified_name()}: {path} is {depth.shape[1]}x{depth.shape[0]}, "
                            f"the image is {frame.shape[1]}x{frame.shape[0]}{resized_note(frame.log.get('resized'))}")
        self._check_range(path, depth)
        self._held = ((path, id(frame)), depth)
        return path, depth

    def run(self, frame: Frame) -> None:
        path, depth = self._read(frame)
        self._held = None
        if self["fill"]:
            valid = depth > 0  # some pixel is valid: checked by _read
            if not valid.all():
                from depthkit.interpolation import nearest_fill

                vv, uu = np.nonzero(valid)
                depth = nearest_fill(uu, vv, depth[vv, uu], depth.shape)
        frame.set_depth_pred(depth)
        frame.log["prediction_file"] = str(path)
