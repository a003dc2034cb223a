"""`project.pinhole`: back-project each object's predicted depth to an Open3D point cloud.

Reads `labels` (optional: without them the whole frame is one object), `depth_pred`,
`intrinsics`, `rgb`, `sparse`; writes `clouds` {object id: PointCloud} in camera
coordinates (metres; x right, y down, z forward), coloured from the RGB.

Pixels with label 0 (no object) become object 0, "background", when
`background: object` (default), so every pixel with a valid prediction gets a
vertex later; with `background: none` they get no point (and end up with the
rasterizer's fallback). Pixels with depth_pred ≤ 0 get no point.

`frame.aux` entries written:
- `"cloud_pixels"`: {object id: (N,) int64 flat pixel index (v·W + u) of each point, in cloud order};
- `"anchors"`: {object id: ((K,) int64 point indices into that cloud, (K,) float32 sample depths, metres)}
  — the sparse samples that fall on the object's points;
- `"object_map"`: H×W int64, the object id owning each pixel's point, −1 where there is none.

`frame.log["project"]`: objects, points, samples assigned, samples on pixels without a
point (invalid prediction or unlabelled pixels with `background: none`).

Back-projection uses integer pixel centres (Open3D's `create_from_depth_image` convention
with `depth_scale=1.0` and `project_valid_depth_only=False`), computed in numpy so the
pixel↔point order is kept exactly.
"""
from __future__ import annotations

import numpy as np

from depthkit.camera import backproject_pixels
from depthkit.errors import DataError
from depthkit.frame import Frame
from depthkit.kernels import stable_order
from depthkit.meshing import object_map
from depthkit.plugin import Param, Plugin
from depthkit.registry import register

#: uint8 colour value -> float64 in [0, 1] (value / 255.0; a table look-up beats the conversion and division)
_UNIT_COLOUR = np.arange(256, dtype=np.float64) / 255.0


@register("project")
class PinholeProjector(Plugin):
    """Back-project each object's predicted depth to a coloured Open3D point cloud (pixel order kept)."""

    name = "pinhole"
    requires = ("depth_pred",)
    provides = ("clouds",)
    uses = ("labels",)  # one cloud per segment when there are labels
    lazy_imports = ("open3d",)
    params = (
        Param("background", str, "object", "label-0 pixels: 'object' (their own object, id 0) or 'none' (no points)",
              choices=("object", "none")),
    )

    def run(self, frame: Frame) -> None:
        import open3d as o3d

        if frame.depth_pred is None:
            raise DataError("project.pinhole: the frame has no depth_pred (add a predict stage first)")
        depth = frame.depth_pred
        objects = object_map(frame.labels, depth, background=self["background"] == "object")
        flat = objects.ravel()
        h, w = frame.shape
        sparse = frame.trusted_sparse.ravel()  # untrusted samples (frame.sample_weight < 0.5) anchor nothing
        valid = np.flatnonzero(flat >= 0)
        valid = valid[stable_order(flat[valid])]
        owners = flat[valid]
        starts = np.flatnonzero(np.diff(owners, prepend=owners[:1] - 1)) if owners.size else np.zeros(0, np.int64)
        ids = owners[starts]
        bounds = np.append(starts, valid.size)
        # every object's points are one contiguous run of these arrays (sorted by object, pixel order kept)
        points = backproject_pixels(depth.ravel()[valid], frame.intrinsics, valid)
        colors = _UNIT_COLOUR[frame.rgb.reshape(-1, 3)[valid]]  # = value / 255.0, as float64
        sampled = np.flatnonzero(sparse[valid] > 0)  # positions (into `valid`) of the points with a sample
        cut = np.searchsorted(sampled, bounds)
        clouds, cloud_pixels, anchors = {}, {}, {}
        for i, oid in enumerate(ids.tolist()):
            a, b = int(bounds[i]), int(bounds[i + 1])
            pix = valid[a:b]
            cloud = o3d.geometry.PointCloud()
            cloud.points = o3d.utility.Vector3dVector(points[a:b])
            cloud.colors = o3d.utility.Vector3dVector(colors[a:b])
            clouds[oid] = cloud
            cloud_pixels[oid] = pix
            k = sampled[cut[i]:cut[i + 1]] - a
            anchors[oid] = (k.astype(np.int64), sparse[pix[k]].astype(np.float32))
        n_samples = int(np.count_nonzero(sparse > 0))
        assigned = int(sum(len(a[0]) for a in anchors.values()))
        frame.clouds = clouds
        frame.aux["cloud_pixels"] = cloud_pixels
        frame.aux["anchors"] = anchors
        frame.aux["object_map"] = objects
        frame.log["project"] = {
            "objects": len(clouds),
            "objects_with_samples": int(sum(1 for a in anchors.values() if len(a[0]))),
            "points": int(valid.size),
            "pixels": h * w,
            "samples": n_samples,
            "samples_assigned": assigned,
            "samples_without_point": n_samples - assigned,
        }
