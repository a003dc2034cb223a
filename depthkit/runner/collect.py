"""`iter_frames`: run a pipeline over a dataset on any backend and get each finished frame back, in dataset order.

For commands that need the frames themselves rather than files (e.g. `fuse`)::

    >>> from depthkit.datasets import open_dataset                      # doctest: +SKIP
    >>> from depthkit.pipeline import Pipeline
    >>> from depthkit.runner import RunSpec, iter_frames
    >>> ds = open_dataset("../shared/data/tum_rgbd/...", protocol="none")
    >>> pipe = Pipeline.from_file("samples/nyu.yaml")
    >>> spec = RunSpec(ds, pipe.resolved_data(), {"samples": 200, "seed": 0},
    ...                available=("rgb", "sparse", "intrinsics", "gt"), task="collect",
    ...                collect=("depth", "rgb", "labels", "label_names", "intrinsics", "aux"))
    >>> for res in iter_frames(spec, jobs=2):          # or backend="ray"
    ...     if res.ok:
    ...         integrate(res.depth, res.rgb, res.intrinsics, res.aux.get("pose"))
    ...     else:
    ...         print(res.name, res.stage, res.reason)

Frames come back strictly in dataset order (a reorder buffer of at most `window` frames holds
the ones that finish early), so memory stays bounded on long sequences. Meshes (when asked
for) come back as `{object id: o3d.geometry.TriangleMesh}`.
"""
from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from depthkit.runner.spec import RunSpec


@dataclass
class FrameResult:
    """One finished frame handed back to the driver: `ok`, its name and index, and the asked-for fields.

    Depths H×W float32 metres (0 = none); `rgb` H×W×3 uint8; `labels` H×W int32; `intrinsics` a
    `depthkit.camera.Intrinsics`; `aux` the frame's aux entries that are plain data (pose 4×4,
    timestamp, scene, ...); `meshes` `{id: TriangleMesh}`. A failed frame has `ok=False`,
    `stage` and `reason`, and no fields.
    """

    index: int
    name: str
    ok: bool = True
    stage: str = ""
    reason: str = ""
    depth: np.ndarray | None = None
    depth_pred: np.ndarray | None = None
    rgb: np.ndarray | None = None
    sparse: np.ndarray | None = None
    confidence: np.ndarray | None = None
    gt: np.ndarray | None = None
    labels: np.ndarray | None = None
    label_names: dict[int, str] = field(default_factory=dict)
    intrinsics: Any = None
    aux: dict[str, Any] = field(default_factory=dict)
    meshes: dict[int, Any] = field(default_factory=dict)
    timings: dict[str, Any] = field(default_factory=dict)


def _plain_aux(aux: dict[str, Any]) -> dict[str, Any]:
    """Aux entries that pickle cheaply (numbers, strings, small arrays); Open3D objects are left out."""
    out: dict[str, Any] = {}
    for k, v in aux.items():
        if v is None or isinstance(v, (int, float, str, bool, np.ndarray, np.generic)) or isinstance(
                v, (dict, list, tuple)) and all(
                isinstance(x, (int, float, str, bool, np.generic)) for x in (v.values() if isinstance(v, dict) else v)):
            out[k] = v
    return out


def collect_fields(frame: Any, fields: tuple[str, ...]) -> dict[str, Any]:
    """The asked-for fields of a finished frame as picklable data (meshes as vertex/triangle/colour arrays)."""
    out: dict[str, Any] = {}
    for name in fields:
        if name == "depth":
            out["depth"] = frame.result_depth()
        elif name == "aux":
            out["aux"] = _plain_aux(frame.aux)
        elif name == "meshes":
            meshes = frame.meshes_deformed or frame.meshes
            out["meshes"] = {int(k): (np.asarray(m.vertices), np.asarray(m.triangles),
                                      np.asarray(m.vertex_colors) if m.has_vertex_colors() else None)
                             for k, m in meshes.items()}
        else:
            out[name] = getattr(frame, name)
    return out


def _to_result(out: Any) -> FrameResult:
    res = FrameResult(index=out.index, name=out.name, ok=out.status != "failed", stage=out.stage, reason=out.reason,
                      timings=out.timings)
    for k, v in (out.result or {}).items():
        if k == "meshes":
            import open3d as o3d

            meshes = {}
            for oid, (verts, tris, cols) in v.items():
                m = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(verts), o3d.utility.Vector3iVector(tris))
                if cols is not None:
                    m.vertex_colors = o3d.utility.Vector3dVector(cols)
                meshes[oid] = m
            v = meshes
        setattr(res, k, v)
    return res


def iter_frames(spec: RunSpec, backend: str = "local", jobs: int | str = 1, ray_address: str | None = None,
                retries: int = 2, window: int | None = None, progress: bool = False,
                label: str = "frames") -> Iterator[FrameResult]:
    """Yield a `FrameResult` per frame of `spec.dataset`, in dataset order (see the module docstring).

    `jobs` is capped at the frames and the usable cores (`depthkit.runner.run.make_backend`).
    """
    from depthkit.progress import RunProgress
    from depthkit.runner.run import make_backend
    from depthkit.signals import handle_signals

    if spec.task != "collect":
        spec = RunSpec(**{**spec.__dict__, "task": "collect"})
    names = spec.names
    engine = None
    bar = RunProgress(len(names), label, enabled=progress)
    try:
        with handle_signals():
            engine = make_backend(spec, None, backend, jobs, ray_address, retries)
            window = window or max(2 * engine.jobs, 2)
            buffer: dict[int, Any] = {}
            nxt = 0
            for out in engine.outcomes(list(range(len(names))), max_ahead=window):
                bar.step(out.status, out.name)
                buffer[out.index] = out
                while nxt in buffer:
                    yield _to_result(buffer.pop(nxt))
                    nxt += 1
    finally:
        bar.close()
        if engine is not None:
            engine.close()
