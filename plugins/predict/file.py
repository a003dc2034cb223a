"""`predict.file`: load a prediction made elsewhere (any network) so it can feed the later stages.

`path` is a .npy (H×W float metres) or a 16-bit depth PNG (value / `scale` =
metres; scale is a number or nyu/mm/tum/kitti). `{name}` in the path is
replaced by the frame name, so one pipeline can evaluate a folder of
predictions over a dataset. Zeros are "no value": kept as 0, or filled from
the nearest valid pixel with `fill: true`.
"""
from __future__ import annotations

import numpy as np

from depthkit.errors import DataError
from depthkit.frame import Frame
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

            read_depth(self["path"], scale=self["scale"], what="prediction")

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
        depth = read_depth(path, scale=self["scale"], what="prediction")
        if depth.shape != frame.shape:
            raise DataError(f"{self.qualified_name()}: {path} is {depth.shape[1]}x{depth.shape[0]}, "
                            f"the image is {frame.shape[1]}x{frame.shape[0]}")
        if self["fill"] and not (depth > 0).any():
            raise DataError(f"{self.qualified_name()}: {path} holds no valid (non-zero) depth to fill from")
        self._held = ((path, id(frame)), depth)
        return path, depth

    def run(self, frame: Frame) -> None:
        where = self.qualified_name()
        path, depth = self._read(frame)
        self._held = None
        if self["fill"]:
            valid = depth > 0
            if not valid.any():
                raise DataError(f"{where}: {path} holds no valid (non-zero) depth to fill from")
            if not valid.all():
                from depthkit.interpolation import nearest_fill

                vv, uu = np.nonzero(valid)
                depth = nearest_fill(uu, vv, depth[vv, uu], depth.shape)
        frame.set_depth_pred(depth)
        frame.log["prediction_file"] = str(path)
