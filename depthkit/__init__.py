"""depthkit: sparse depth completion with semantic mesh deformation on Open3D.

An RGB image plus a few hundred sparse depth samples become a dense metric depth
map and one 3-D mesh per object, through registered stage plugins:
segment → edge → predict → project → triangulate → deform → rasterize.
"""
from __future__ import annotations

import os as _os

# OpenBLAS (numpy's and scipy's) wakes its thread pool on small LAPACK calls, e.g. inside
# scipy's Delaunay.find_simplex, and the spinning workers cost 3-8x the CPU of the call on a
# small shared machine (measured: linear interpolation of 200 samples at 304x228, 34 ms CPU
# threaded vs 6.6 ms single-threaded). depthkit's maths is single-threaded by design; set the
# variable yourself before importing depthkit to override. Must run before numpy is imported.
_os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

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
