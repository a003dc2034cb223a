"""One fused scene: a TSDF volume for the surface and colour, a label map for the objects.

    fusion = SceneFusion(FusionSettings(voxel=0.01, depth_max=3.0))
    for frame, pose in ...:                      # completed frames, camera-to-world poses
        fusion.add_frame(frame, pose)
    mesh = fusion.scene_mesh()                   # coloured, world frame
    objects = fusion.object_meshes()             # {id: (name, mesh)}

It reads only a frame's final results (`result_depth()`, `rgb`, `intrinsics`,
`labels`, `label_names`), never plugin internals.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from depthkit.camera import Intrinsics, backproject
from depthkit.errors import DataError
from depthkit.fusion.confidence import (
    MAX_ANGLE_DEG,
    VIEW_WEIGHT,
    check_max_angle,
    fusion_depth,
    integration_weights,
)
from depthkit.fusion.tsdf import TSDFSettings, TSDFVolume

#: Metres from the world origin beyond which the fusion works about the first camera's centre (rounded to a metre):
#: the TSDF's float32 voxel coordinates lose whole voxels far out (a trajectory in UTM metres, 5e6 m, fused to a
#: fifth of its surface, and the label map holds only ±10 km); the meshes are moved back into the world after.
RECENTRE_BEYOND = 1000.0


@dataclass(frozen=True)
class FusionSettings:
    """TSDF settings plus: `max_angle_deg` view-angle filter (None = off); objects: on/off, pixel
    stride of the object votes, smallest object mesh kept (triangles)."""

    voxel: float = 0.01
    depth_max: float = 3.0
    trunc_voxels: float = 8.0
    block_resolution: int = 8
    max_blocks: int = 200_000
    min_views: int = 2
    max_angle_deg: float | None = MAX_ANGLE_DEG
    objects: bool = True
    object_stride: int = 2
    min_object_triangles: int = 200
    confidence_weight: bool = True

    def tsdf(self) -> TSDFSettings:
        return TSDFSettings(self.voxel, self.depth_max, self.trunc_voxels, self.block_resolution, self.max_blocks,
                            self.min_views)

    def check(self) -> FusionSettings:
        """UsageError naming the first setting out of range or of a wrong kind (the TSDF's, then `max_angle_deg`,
        the object settings and the two switches)."""
        from depthkit.errors import UsageError

        self.tsdf().check()
        check_max_angle(self.max_angle_deg)
        for name, value, low in (("object_stride", self.object_stride, 1),
                                 ("min_object_triangles", self.min_object_triangles, 0)):
            if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, np.integer)) or value < low:
                raise UsageError(f"{name}: expected an integer of at least {low}, got {value!r}")
        for name, flag in (("objects", self.objects), ("confidence_weight", self.confidence_weight)):
            if not isinstance(flag, (bool, np.bool_)):  # "no" or 0.0 would be read as on / off
                raise UsageError(f"{name}: expected True or False, got {flag!r}")
        return self

    def to_dict(self) -> dict[str, Any]:
        from dataclasses import asdict

        return asdict(self)


@dataclass
class FrameReport:
    """What one frame contributed: pixels fused, objects and their fused ids."""

    name: str
    pixels: int
    objects: dict[int, int] = field(default_factory=dict)


class SceneFusion:
    """Fuses completed frames with camera-to-world poses (see the module docstring)."""

    def __init__(self, settings: FusionSettings | None = None):
        from depthkit.fusion.objects import ObjectTracker

        self.settings = (settings or FusionSettings()).check()
        self.volume = TSDFVolume(self.settings.tsdf())
        self.tracker = ObjectTracker(self.settings.voxel) if self.settings.objects else None
        self.reports: list[FrameReport] = []
        self.origin: np.ndarray | None = None  # world position of the fusion's own origin (set by the first frame)

    def _local(self, pose: np.ndarray) -> np.ndarray:
        """`pose` about the fusion's origin (see `RECENTRE_BEYOND`)."""
        if self.origin is None:
            t = pose[:3, 3]
            self.origin = np.round(t) if float(np.linalg.norm(t)) > RECENTRE_BEYOND else np.zeros(3)
        out = pose.copy()
        out[:3, 3] -= self.origin
        return out

    def add(self, depth: np.ndarray, rgb: np.ndarray, intrinsics: Intrinsics, pose: np.ndarray,
            labels: np.ndarray | None = None, label_names: dict[int, str] | None = None,
            name: str = "frame", confidence: np.ndarray | None = None) -> FrameReport:
        """Fuse one frame: depth H×W metres, rgb H×W×3 uint8, labels H×W ids (0 = none) or None.

        `confidence` (H×W expected absolute error in metres, `depthkit.confidence`) sets each pixel's
        integration weight (`integration_weights`) when the settings say so (`confidence_weight`).
        """
        from depthkit.poses import check_rigid

        pose = self._local(check_rigid(pose, f"frame {name}: pose"))
        if depth.shape != (intrinsics.height, intrinsics.width):
            raise DataError(f"frame {name}: depth is {depth.shape[1]}x{depth.shape[0]} but the intrinsics are "
                            f"{intrinsics.width}x{intrinsics.height}")
        s = self.settings
        d = fusion_depth(depth, intrinsics, s.depth_max, s.max_angle_deg)
        weights = None
        if confidence is not None and s.confidence_weight:
            weights = integration_weights(confidence, self.volume.settings.truncation)
        self.volume.integrate(d, rgb, intrinsics, pose, name, weights=weights, full_weight=VIEW_WEIGHT)
        report = FrameReport(name, int(np.count_nonzero(d)))
        if self.tracker is not None and labels is not None:
            st = max(1, int(s.object_stride))
            sub_d = d[::st, ::st]
            sub_l = np.asarray(labels)[::st, ::st]
            v, u = np.nonzero((sub_d > 0) & (sub_l > 0))
            if v.size:
                cam = backproject(sub_d[v, u], intrinsics, u * st, v * st)
                world = cam @ pose[:3, :3].T + pose[:3, 3]
                report.objects = self.tracker.add(world, sub_l[v, u], label_names)
        self.reports.append(report)
        return report

    def add_frame(self, frame, pose: np.ndarray) -> FrameReport:
        """Fuse a completed `depthkit.frame.Frame` (its final depth, colour and labels)."""
        depth = frame.result_depth()
        if depth is None:
            raise DataError(f"frame {frame.name}: the pipeline produced no depth map (add a predict or rasterize "
                            "stage)")
        return self.add(depth, frame.rgb, frame.intrinsics, pose, frame.labels, frame.label_names, frame.name)

    # -- results ----------------------------------------------------------------------------------
    def scene_mesh(self):
        """The fused surface: legacy `o3d.geometry.TriangleMesh`, world frame, vertex colours."""
        mesh = self.volume.extract_mesh()
        if self.origin is not None and np.any(self.origin):
            mesh.translate(self.origin)
        return mesh

    def object_meshes(self, mesh=None) -> dict[int, tuple[str, Any]]:
        """{fused object id: (name, mesh)} cut out of the scene mesh by the voxel labels."""
        from depthkit.fusion.objects import split_mesh

        if self.tracker is None:
            return {}
        mesh = self.scene_mesh() if mesh is None else mesh
        if len(mesh.vertices) == 0:
            return {}
        origin = np.zeros(3) if self.origin is None else self.origin
        labels = self.tracker.vertex_labels(np.asarray(mesh.vertices) - origin)
        parts = split_mesh(mesh, labels, self.settings.min_object_triangles)
        return {gid: (self.tracker.name(gid), part) for gid, part in sorted(parts.items())}

    def stats(self) -> dict[str, Any]:
        out: dict[str, Any] = {"tsdf": self.volume.stats(), "settings": self.settings.to_dict()}
        if self.tracker is not None:
            out["labels"] = self.tracker.stats()
        return out
