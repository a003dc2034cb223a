"""Randomised synthetic rooms for pre-training (issue 14): `depthkit.samplegen`'s raycaster, new room per frame.

Each frame is its own room, closed on all sides: floor, ceiling and four walls at random
distances (room 2–8 m wide, 3.3–8 m deep, 2.4–3.2 m high), 3–9 boxes standing on the floor
(furniture), 0–4 thin boxes on the walls (pictures, boards) and 0–2 boxes hanging from the
ceiling (lamps), every surface in its own muted random colour with `samplegen.shade`'s Lambertian
shading and smooth texture. The camera stands 1.0–1.6 m above the floor, 0.3–1 m from the near wall,
looking into the room (heading ±35°), pitched 0–30° down and rolled ±5°, with NYU-like intrinsics. Depth is
the ray-cast z-depth (every pixel hits a surface). Items are `depthkit.datasets.Sample`s, so
the trainer (prior cache included) takes the dataset as it takes NYU: `train(cfg, dataset=SyntheticRooms(600))`.

>>> ds = SyntheticRooms(2, width=64, height=48)
>>> s = ds[0]; s.rgb.shape, s.gt.shape, bool((s.gt > 0).all()), s.scene
((48, 64, 3), (48, 64), True, 'room_0000')
"""
from __future__ import annotations

import math

import numpy as np

from depthkit.datasets import Sample


def _box(size: tuple[float, float, float], centre: tuple[float, float, float], yaw_deg: float):
    """An Open3D box of `size` (x, y, z metres) centred at `centre` (world, y down), turned by `yaw_deg` about y."""
    import open3d as o3d

    mesh = o3d.geometry.TriangleMesh.create_box(*size)
    mesh.translate(-np.asarray(size) / 2.0)
    yaw = math.radians(yaw_deg)
    rot = np.array([[math.cos(yaw), 0, math.sin(yaw)], [0, 1, 0], [-math.sin(yaw), 0, math.cos(yaw)]])
    mesh.rotate(rot, center=np.zeros(3))
    mesh.translate(centre)
    return mesh


def room_frame(rng: np.random.Generator, width: int, height: int) -> dict:
    """One random room seen from a random camera: {"rgb" H×W×3 uint8, "depth" H×W float32 m, "labels", "intrinsics"}."""
    from depthkit.samplegen import _quad, camera_rotation_xyz, cast_scene, default_intrinsics, shade

    cam_h = rng.uniform(1.0, 1.6)                      # camera height above the floor (world y down: floor at +cam_h)
    top = cam_h - rng.uniform(2.4, 3.2)                # ceiling (negative: above the camera)
    x0, x1 = -rng.uniform(1.0, 4.0), rng.uniform(1.0, 4.0)
    z0, z1 = -rng.uniform(0.3, 1.0), rng.uniform(3.0, 7.0)
    quads = {
        1: [[x0, cam_h, z0], [x1, cam_h, z0], [x1, cam_h, z1], [x0, cam_h, z1]],   # floor
        2: [[x0, top, z0], [x0, top, z1], [x1, top, z1], [x1, top, z0]],           # ceiling
        3: [[x0, top, z1], [x1, top, z1], [x1, cam_h, z1], [x0, cam_h, z1]],       # walls
        4: [[x1, top, z0], [x0, top, z0], [x0, cam_h, z0], [x1, cam_h, z0]],
        5: [[x0, top, z0], [x0, top, z1], [x0, cam_h, z1], [x0, cam_h, z0]],
        6: [[x1, top, z1], [x1, top, z0], [x1, cam_h, z0], [x1, cam_h, z1]],
    }
    meshes = {k: _quad(v) for k, v in quads.items()}
    next_id = 7
    for _ in range(int(rng.integers(3, 10))):          # furniture on the floor
        size = (rng.uniform(0.3, 1.6), rng.uniform(0.3, 1.8), rng.uniform(0.3, 1.2))
        centre = (rng.uniform(x0 + 0.3, x1 - 0.3), cam_h - size[1] / 2, rng.uniform(1.0, z1 - 0.3))
        meshes[next_id] = _box(size, centre, rng.uniform(-45, 45))
        next_id += 1
    for _ in range(int(rng.integers(0, 5))):           # pictures and boards on the walls
        w_, h_ = rng.uniform(0.3, min(1.5, 0.5 * (x1 - x0) - 0.1)), rng.uniform(0.3, 1.0)
        y = rng.uniform(top + 0.3 + h_ / 2, cam_h - 0.8)
        side = int(rng.integers(4))
        if side == 0:
            centre, size = (rng.uniform(x0 + w_, x1 - w_), y, z1 - 0.02), (w_, h_, 0.04)
        elif side == 1:
            centre, size = (rng.uniform(x0 + w_, x1 - w_), y, z0 + 0.02), (w_, h_, 0.04)
        elif side == 2:
            centre, size = (x0 + 0.02, y, rng.uniform(z0 + w_, z1 - w_)), (0.04, h_, w_)
        else:
            centre, size = (x1 - 0.02, y, rng.uniform(z0 + w_, z1 - w_)), (0.04, h_, w_)
        meshes[next_id] = _box(size, centre, 0.0)
        next_id += 1
    for _ in range(int(rng.integers(0, 3))):           # lamps under the ceiling
        size = (rng.uniform(0.2, 0.8), rng.uniform(0.1, 0.4), rng.uniform(0.2, 0.8))
        centre = (rng.uniform(x0 + 0.5, x1 - 0.5), top + size[1] / 2 + rng.uniform(0.0, 0.5),
                  rng.uniform(z0 + 0.5, z1 - 0.5))
        meshes[next_id] = _box(size, centre, rng.uniform(-45, 45))
        next_id += 1
    # the camera near the near wall, looking into the room (the furniture stands 1 m ahead and beyond)
    cx = rng.uniform(0.5 * x0, 0.5 * x1)
    for mesh in meshes.values():
        mesh.translate((-cx, 0.0, 0.0))
    yaw = math.radians(rng.uniform(-35, 35))
    pitch_deg, roll_deg = rng.uniform(0, 30), rng.uniform(-5, 5)
    r_yaw = np.array([[math.cos(yaw), 0, -math.sin(yaw)], [0, 1, 0], [math.sin(yaw), 0, math.cos(yaw)]])
    k = default_intrinsics(width, height)
    cast = cast_scene(meshes, camera_rotation_xyz(pitch_deg, roll_deg) @ r_yaw, k)
    # muted indoor colours: a brightness 0.2–0.9, tinted by at most half of a random hue
    colours = {i: tuple(rng.uniform(0.2, 0.9) * (1.0 - rng.uniform(0.0, 0.5) * rng.uniform(0.0, 1.0, 3)))
               for i in meshes}
    rgb = shade(cast["labels"], cast["normals"], cast["directions"], int(rng.integers(2**31)), colours)
    return {"rgb": rgb, "depth": cast["depth"], "labels": cast["labels"], "intrinsics": k}


class SyntheticRooms:
    """`n` deterministic random rooms of `width`×`height` pixels (frame i = room i, its own scene)."""

    def __init__(self, n: int = 600, width: int = 320, height: int = 240, seed: int = 0) -> None:
        self.n, self.width, self.height, self.seed = n, width, height, seed

    def __len__(self) -> int:
        return self.n

    def __getitem__(self, i: int) -> Sample:
        if not 0 <= i < self.n:
            raise IndexError(i)
        for attempt in range(10):  # a camera inside furniture sees a box face at a few cm: draw again
            frame = room_frame(np.random.default_rng([self.seed, i, attempt]), self.width, self.height)
            depth = frame["depth"]
            if np.all(depth > 0) and np.mean(depth < 0.4) < 0.05:
                break
        return Sample(name=f"room{i:04d}", rgb=frame["rgb"], gt=depth.astype(np.float32),
                      intrinsics=frame["intrinsics"],
                      scene=f"room_{i:04d}", gt_labels=frame["labels"])
