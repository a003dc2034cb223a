"""A TSDF volume on Open3D's tensor `VoxelBlockGrid`, with a hard voxel-block budget.

Measured Open3D 0.20 facts this follows (see /work/shared/NOTES.md):
- the legacy `ScalableTSDFVolume` integrates to an empty mesh in 0.20, so the tensor
  `VoxelBlockGrid` is used;
- `extract_triangle_mesh(weight_threshold=w)` keeps only voxels whose weight (the number
  of frames that updated them) is *greater* than w: its default 3.0 hides every surface
  seen in fewer than 4 frames. Here the threshold is `min_views − 0.5`, with `min_views`
  (default 2: a surface must be seen in two fused frames) capped by the frames fused, so
  a single frame still gives its surface;
- float32 depth must come with float32 colour (uint8 colour needs uint16 depth).

Memory: each block holds `block_resolution`³ voxels of tsdf (float32), weight
(uint16) and colour (3 × uint16), 12 bytes a voxel: 6 KiB a block at the default
resolution 8 (8 cm blocks at 1 cm voxels). The hash map is grown by this class,
never by Open3D, so memory stays below `max_blocks` blocks; a frame that would
need more is a `DataError` naming the frame, before anything is allocated.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from depthkit.camera import Intrinsics
from depthkit.errors import DataError
from depthkit.poses import invert

#: Bytes a voxel takes: tsdf float32 + weight uint16 + colour 3 × uint16.
VOXEL_BYTES = 4 + 2 + 3 * 2
#: Default voxel-block budget: 200,000 blocks of 8³ voxels = 1.23 GB.
DEFAULT_MAX_BLOCKS = 200_000
#: Voxel sizes accepted (metres): below 1 mm is finer than any depth sensor or completion resolves (and its
#: truncation band, 8 voxels, thinner than their noise: nothing survives fusion), above 1 m no room shows.
VOXEL_RANGE = (0.001, 1.0)


#: Open3D 0.20's `compute_unique_block_coordinates` looks at every 4th pixel in each direction and aborts
#: with "No block is touched in TSDF volume" when none of those holds depth (measured: one valid pixel at
#: (0, 0) or (4, 4) integrates, at (1, 1) or (2, 3) it raises). A sparse confidence pass can be such a frame.
TOUCH_STRIDE = 4


def physical_memory() -> int | None:
    """Bytes of memory of this machine (None where the system does not say)."""
    import os

    try:
        return int(os.sysconf("SC_PAGE_SIZE")) * int(os.sysconf("SC_PHYS_PAGES"))
    except (ValueError, OSError, AttributeError):
        return None


def _gib(n: float) -> str:
    return f"{n / 2**30:,.1f} GiB"


@dataclass(frozen=True)
class TSDFSettings:
    """Voxel size and truncation in metres; `depth_max` metres; `min_views` frames a surface must be seen in."""

    voxel: float = 0.01
    depth_max: float = 3.0
    trunc_voxels: float = 8.0
    block_resolution: int = 8
    max_blocks: int = DEFAULT_MAX_BLOCKS
    min_views: int = 2

    def check(self) -> TSDFSettings:
        from depthkit.errors import UsageError

        lo, hi = VOXEL_RANGE
        for name, value in (("--voxel", self.voxel), ("--depth-max", self.depth_max)):
            if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, float, np.integer, np.floating)):
                raise UsageError(f"{name}: expected a number of metres, got {value!r}")
        if not (np.isfinite(self.voxel) and lo <= self.voxel <= hi):
            raise UsageError(f"--voxel: expected a voxel size from {lo:g} to {hi:g} metres, got {self.voxel!r}")
        if not (np.isfinite(self.depth_max) and self.depth_max > 0):
            raise UsageError(f"--depth-max: expected a positive depth in metres, got {self.depth_max!r}")
        if self.depth_max < self.voxel:  # nothing nearer than one voxel can be fused: a run that ends in nothing
            raise UsageError(f"--depth-max {self.depth_max:g}: less than one --voxel ({self.voxel:g}); no surface "
                             f"could be fused (give a --depth-max of metres, e.g. 3)")
        trunc = self.trunc_voxels
        if isinstance(trunc, (bool, np.bool_)) or not isinstance(trunc, (int, float, np.integer, np.floating)) \
                or not (np.isfinite(trunc) and trunc >= 1):  # thinner: most voxels behind the surface are missed
            raise UsageError(f"trunc_voxels: expected a finite number of voxels, at least 1 (a truncation band "
                             f"thinner than one voxel leaves holes), got {trunc!r}")
        if isinstance(self.block_resolution, (bool, np.bool_)) or not isinstance(self.block_resolution,
                                                                                 (int, np.integer)) \
                or self.block_resolution not in (4, 8, 16, 32):
            raise UsageError(f"block_resolution: expected 4, 8, 16 or 32, got {self.block_resolution!r}")
        if (isinstance(self.max_blocks, bool) or not isinstance(self.max_blocks, (int, np.integer))
                or self.max_blocks < 1):
            raise UsageError(f"--max-blocks: expected a positive integer, got {self.max_blocks!r}")
        memory = physical_memory()
        if memory is not None and self.budget_bytes > memory:  # the budget is what keeps fusion from an OOM kill
            raise UsageError(f"--max-blocks {self.max_blocks}: a budget of {_gib(self.budget_bytes)} of voxel blocks "
                             f"({self.block_bytes // 1024} KiB each) is more than this machine's {_gib(memory)} of "
                             f"memory; give at most {memory // self.block_bytes} blocks")
        if isinstance(self.min_views, bool) or not isinstance(self.min_views, (int, np.integer)) or self.min_views < 1:
            raise UsageError(f"--min-views: expected a positive integer, got {self.min_views!r}")
        return self

    @property
    def truncation(self) -> float:
        """The truncation distance of the signed distances, metres."""
        return float(self.trunc_voxels * self.voxel)

    @property
    def block_bytes(self) -> int:
        return VOXEL_BYTES * self.block_resolution ** 3

    @property
    def budget_bytes(self) -> int:
        return self.block_bytes * int(self.max_blocks)


def tie_break(v: np.ndarray, t: np.ndarray) -> np.ndarray:
    """N×6: per vertex, the smallest (by value) positions of the other two corners of a triangle it is in, in
    winding order (inf for a vertex in none). Marching cubes puts several vertices at one position where the
    surface passes through a voxel corner (one per edge); sorted by position alone, their order (and so the
    triangles' indices) followed Open3D's varying block order, and two identical fusions wrote different files."""
    signature = np.full((len(v), 6), np.inf)
    if len(t) == 0:
        return signature
    corners = np.concatenate([t[:, [0, 1, 2]], t[:, [1, 2, 0]], t[:, [2, 0, 1]]])
    key = np.concatenate([v[corners[:, 1]], v[corners[:, 2]]], axis=1)
    o = np.lexsort((*key.T[::-1], corners[:, 0]))
    first = o[np.unique(corners[o, 0], return_index=True)[1]]
    signature[corners[first, 0]] = key[first]
    return signature


def canonical_mesh(mesh):
    """The same mesh with vertices sorted by position and triangles sorted (winding kept), welded (`weld`) and
    with unit normals.

    Open3D's parallel hash map hands blocks out in a varying order, so the raw
    extraction lists the same vertices in a different order from run to run;
    sorting makes the output files byte-identical.
    """
    import open3d as o3d

    v = np.asarray(mesh.vertices)
    t = np.asarray(mesh.triangles, dtype=np.int64)
    if len(v) == 0:
        return mesh
    order = np.lexsort((*tie_break(v, t).T[::-1], v[:, 2], v[:, 1], v[:, 0]))
    rank = np.empty_like(order)
    rank[order] = np.arange(len(order))
    t = rank[t]
    shift = np.argmin(t, axis=1)  # rotate each triangle to start at its smallest index: same winding
    t = np.take_along_axis(t, (shift[:, None] + np.arange(3)) % 3, axis=1)
    t = t[np.lexsort((t[:, 2], t[:, 1], t[:, 0]))]
    keep, t = weld(v[order], t)
    out = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(v[order][keep]),
                                    o3d.utility.Vector3iVector(t.astype(np.int32)))
    if mesh.has_vertex_colors():
        out.vertex_colors = o3d.utility.Vector3dVector(np.asarray(mesh.vertex_colors)[order][keep])
    if mesh.has_vertex_normals():
        n = np.asarray(mesh.vertex_normals)[order][keep]
        length = np.linalg.norm(n, axis=1, keepdims=True)
        # Open3D interpolates the voxels' unit gradients along each edge and does not normalise again (lengths
        # 0.998 came out): a unit normal, or +z where the gradient vanished
        n = np.where(length > 0, n / np.where(length > 0, length, 1.0), [0.0, 0.0, 1.0])
        out.vertex_normals = o3d.utility.Vector3dVector(n)
    return out


def weld(v: np.ndarray, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(vertices to keep, triangles re-indexed) of a mesh whose vertices `v` are sorted by position.

    Marching cubes puts one vertex per edge where the surface passes through a voxel corner, so several vertices
    share a position and the triangles between them have zero area (1,104 of 53,072 in a 3-frame fusion), which
    other tools count as broken faces. Vertices at one position become the first of them; triangles left with a
    repeated vertex or zero area, and repeated triangles (same vertices, either winding), are dropped; vertices no
    triangle uses then go. Triangles stay sorted.
    """
    if len(v) == 0:
        return np.zeros(0, np.int64), t
    first = np.ones(len(v), bool)
    first[1:] = np.any(v[1:] != v[:-1], axis=1)
    t = (np.cumsum(first) - 1)[t]
    pos = v[first]
    area2 = np.linalg.norm(np.cross(pos[t[:, 1]] - pos[t[:, 0]], pos[t[:, 2]] - pos[t[:, 0]]), axis=1)
    ok = (t[:, 0] != t[:, 1]) & (t[:, 1] != t[:, 2]) & (t[:, 0] != t[:, 2]) & (area2 > 0)
    t = t[ok]
    _, once = np.unique(np.sort(t, axis=1), axis=0, return_index=True)
    t = t[np.sort(once)]
    used = np.zeros(len(pos), bool)
    used[t.ravel()] = True
    t = (np.cumsum(used) - 1)[t]
    shift = np.argmin(t, axis=1)
    t = np.take_along_axis(t, (shift[:, None] + np.arange(3)) % 3, axis=1)
    t = t[np.lexsort((t[:, 2], t[:, 1], t[:, 0]))]
    return np.flatnonzero(first)[used], t


class TSDFVolume:
    """Integrate metric depth + colour frames with camera-to-world poses; extract a coloured mesh (world frame)."""

    def __init__(self, settings: TSDFSettings | None = None):
        import open3d as o3d
        import open3d.core as o3c

        self.settings = (settings or TSDFSettings()).check()
        s = self.settings
        self._o3d, self._o3c = o3d, o3c
        self.device = o3c.Device("CPU:0")
        self.grid = o3d.t.geometry.VoxelBlockGrid(
            attr_names=("tsdf", "weight", "color"), attr_dtypes=(o3c.float32, o3c.uint16, o3c.uint16),
            attr_channels=((1), (1), (3)), voxel_size=float(s.voxel), block_resolution=int(s.block_resolution),
            block_count=int(min(s.max_blocks, 1024)), device=self.device)
        self.frames = 0
        self.view_weight = 1  # the weight one frame's pixel of full confidence adds (weighted integration: more)

    # -- bookkeeping ----------------------------------------------------------------------------
    @property
    def blocks(self) -> int:
        """Voxel blocks in use."""
        return int(self.grid.hashmap().size())

    @property
    def capacity(self) -> int:
        """Voxel blocks allocated."""
        return int(self.grid.hashmap().capacity())

    def memory_bytes(self) -> int:
        """Bytes of voxel storage allocated (capacity × block size)."""
        return self.capacity * self.settings.block_bytes

    def _reserve(self, blocks, frame_name: str) -> None:
        hm = self.grid.hashmap()
        _, found = hm.find(blocks)
        new = int(blocks.shape[0]) - int(found.to(self._o3c.int64).sum().item())
        need = int(hm.size()) + new
        s = self.settings
        if need > s.max_blocks:
            raise DataError(
                f"frame {frame_name}: the TSDF needs {need} voxel blocks, over the budget of {s.max_blocks} "
                f"({s.budget_bytes / 2**20:,.0f} MiB at {s.voxel * 100:g} cm voxels); raise --max-blocks, "
                f"use a larger --voxel or a smaller --depth-max")
        if need > hm.capacity():
            hm.reserve(int(min(s.max_blocks, max(2 * hm.capacity(), need))))

    # -- integration ----------------------------------------------------------------------------
    def integrate(self, depth: np.ndarray, rgb: np.ndarray, intrinsics: Intrinsics, pose: np.ndarray,
                  name: str = "frame", weights: np.ndarray | None = None, full_weight: int = 1) -> None:
        """Fuse one frame: `depth` H×W float32 metres (0 = skip), `rgb` H×W×3 uint8, camera-to-world `pose`.

        `weights` (H×W integers 0..L, e.g. `depthkit.fusion.confidence.integration_weights`) make a
        pixel count w times in the running averages of distance and colour: Open3D's integration
        adds weight 1 per pixel, so the frame is integrated L times, the k-th time with the pixels
        of weight ≥ k. A voxel's weight is then the summed weight of the frames that saw it, and
        the extraction threshold counts views of `full_weight` (the weight of a view of typical
        confidence; `weight_threshold`). A frame with nothing to fuse is not counted.
        """
        if weights is None:
            if self._integrate_once(depth, rgb, intrinsics, pose, name):
                self.frames += 1
            return
        w = np.asarray(weights)
        self.view_weight = max(self.view_weight, int(full_weight))
        done = False
        for k in range(1, int(w.max(initial=0)) + 1):
            done |= self._integrate_once(np.where(w >= k, depth, 0.0), rgb, intrinsics, pose, name)
        if done:
            self.frames += 1

    def _integrate_once(self, depth: np.ndarray, rgb: np.ndarray, intrinsics: Intrinsics, pose: np.ndarray,
                        name: str) -> bool:
        o3d, o3c = self._o3d, self._o3c
        s = self.settings
        depth = np.ascontiguousarray(depth, dtype=np.float32)
        valid = (depth > 0) & (depth <= np.float32(min(float(s.depth_max), float(np.finfo(np.float32).max))))
        if not valid[::TOUCH_STRIDE, ::TOUCH_STRIDE].any():
            return False  # Open3D would abort ("No block is touched"): these pixels allocate no block
        d = o3d.t.geometry.Image(o3c.Tensor(depth))
        c = o3d.t.geometry.Image(o3c.Tensor(np.ascontiguousarray(rgb, dtype=np.float32) / 255.0))
        k = o3c.Tensor(intrinsics.matrix)
        ext = o3c.Tensor(invert(np.asarray(pose, dtype=np.float64)))
        blocks = self.grid.compute_unique_block_coordinates(d, k, ext, 1.0, float(s.depth_max), float(s.trunc_voxels))
        if self._stride_leaves_gaps(depth[valid], intrinsics):
            blocks = self._every_pixel_blocks(blocks, depth, valid, intrinsics, pose)
        self._reserve(blocks, name)
        self.grid.integrate(blocks, d, c, k, k, ext, 1.0, float(s.depth_max), float(s.trunc_voxels))
        return True

    def _stride_leaves_gaps(self, depths: np.ndarray, intrinsics: Intrinsics) -> bool:
        """Whether Open3D's block allocation, from every `TOUCH_STRIDE`-th pixel, leaves holes between its blocks.

        Where the sampled points lie farther apart (at the frame's median depth) than a block's side (a coarse
        frame, a fine voxel), the blocks are islands: a 48×36 frame at f = 45 px fused at 1 cm voxels covered a
        fifth of what it saw, at 5 mm the frames shared no block and the scene came out empty.
        """
        s = self.settings
        gap = TOUCH_STRIDE * float(np.median(depths)) / min(intrinsics.fx, intrinsics.fy)
        return gap > s.voxel * s.block_resolution

    def _every_pixel_blocks(self, blocks, depth: np.ndarray, valid: np.ndarray, intrinsics: Intrinsics,
                            pose: np.ndarray):
        """`blocks` and the blocks around the world point of every valid pixel (unique block coordinates)."""
        from depthkit.camera import backproject

        o3c = self._o3c
        pts = backproject(depth, intrinsics)[valid]
        pose = np.asarray(pose, dtype=np.float64)
        world = pts @ pose[:3, :3].T + pose[:3, 3]
        cloud = self._o3d.t.geometry.PointCloud(o3c.Tensor(world.astype(np.float32)))
        more = self.grid.compute_unique_block_coordinates(cloud, float(self.settings.trunc_voxels))
        both = np.unique(np.concatenate([blocks.cpu().numpy(), more.cpu().numpy()]), axis=0)
        return o3c.Tensor(np.ascontiguousarray(both, dtype=np.int32))

    # -- extraction -----------------------------------------------------------------------------
    def weight_threshold(self, min_views: int | None = None) -> float:
        """Open3D's extraction threshold for "seen in at least min(min_views, frames fused) frames".

        With weighted integration a view counts its weight, so the threshold is that many views of
        typical weight, less half a view: a surface needs min_views views of typical confidence,
        fewer surer ones or more less sure ones.
        """
        views = self.settings.min_views if min_views is None else int(min_views)
        return (max(1, min(views, self.frames)) - 0.5) * self.view_weight

    def extract_mesh(self, min_views: int | None = None):
        """Legacy `o3d.geometry.TriangleMesh` of the zero crossing (world frame, vertex colours 0..1)."""
        o3d = self._o3d
        w = self.weight_threshold(min_views)
        if self.blocks == 0:
            return o3d.geometry.TriangleMesh()
        mesh = self.grid.extract_triangle_mesh(weight_threshold=w).to_legacy()
        if mesh.has_vertex_colors():
            mesh.vertex_colors = o3d.utility.Vector3dVector(np.clip(np.asarray(mesh.vertex_colors), 0.0, 1.0))
        return canonical_mesh(mesh)

    def stats(self) -> dict[str, float | int]:
        """Blocks used/allocated, bytes, settings (no timing)."""
        s = self.settings
        return {"voxel_m": s.voxel, "depth_max_m": s.depth_max, "trunc_voxels": s.trunc_voxels,
                "block_resolution": s.block_resolution, "max_blocks": int(s.max_blocks), "blocks_used": self.blocks,
                "blocks_allocated": self.capacity, "bytes_allocated": self.memory_bytes(),
                "budget_bytes": s.budget_bytes, "min_views": s.min_views, "frames": self.frames}
