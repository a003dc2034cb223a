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


def _thread_counts(value: str) -> bool:
    """True for what OpenMP accepts as OMP_NUM_THREADS: positive whole numbers, comma separated (`4` or `4,2`)."""
    return all(p.strip().isascii() and p.strip().isdigit() and int(p) > 0 for p in value.split(","))


#: Environment variables depthkit removed at import because their libraries would only complain about them
#: (the command line says so in one warning line). OMP_NUM_THREADS=0, -1 or abc: libgomp, loaded by torch and
#: Open3D, printed "libgomp: Invalid value for environment variable OMP_NUM_THREADS" and used its default.
IGNORED_ENV: dict[str, str] = {}
if not _thread_counts(_os.environ.get("OMP_NUM_THREADS", "1")):
    IGNORED_ENV["OMP_NUM_THREADS"] = _os.environ.pop("OMP_NUM_THREADS")

__version__ = "0.1.0"

#: Public names, imported on first use (PEP 562) so that `import depthkit.cli.main` stays light:
#: `depthkit --help` is fast and the command line installs its signal handlers within milliseconds.
_LAZY = {
    "Intrinsics": "depthkit.camera", "DataError": "depthkit.errors", "DepthkitError": "depthkit.errors",
    "UsageError": "depthkit.errors", "Frame": "depthkit.frame", "Pipeline": "depthkit.pipeline",
    "StageSpec": "depthkit.pipeline", "Param": "depthkit.plugin", "Plugin": "depthkit.plugin",
    "STAGES": "depthkit.registry", "get": "depthkit.registry", "list_plugins": "depthkit.registry",
    "register": "depthkit.registry", "fuse": "depthkit.fusion.sequence", "complete": "depthkit.api",
    "Completion": "depthkit.api",
    "open_dataset": "depthkit.datasets",
}

__all__ = ["__version__", *_LAZY]


def __getattr__(name: str):
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f"module 'depthkit' has no attribute {name!r}")
    import importlib

    value = getattr(importlib.import_module(module), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_LAZY))
