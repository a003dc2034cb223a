"""depthkit: sparse depth completion with semantic mesh deformation on Open3D.

An RGB image plus a few hundred sparse depth samples become a dense metric depth
map and one 3-D mesh per object, through registered stage plugins:
segment → edge → predict → project → triangulate → deform → rasterize.
"""
from __future__ import annotations

__version__ = "0.1.0"

from depthkit.camera import Intrinsics
from depthkit.errors import DataError, DepthkitError, UsageError
from depthkit.frame import Frame
from depthkit.pipeline import Pipeline, StageSpec
from depthkit.plugin import Param, Plugin
from depthkit.registry import STAGES, get, list_plugins, register

__all__ = [
    "__version__", "Intrinsics", "Frame", "Pipeline", "StageSpec", "Param", "Plugin",
    "STAGES", "get", "list_plugins", "register", "DepthkitError", "DataError", "UsageError",
]
