"""A small synthetic room rendered with Open3D's raycaster: the demo scene in `samples/room/`.

`make_room_scene(out_dir)` builds a floor, a back wall and a side wall with two
boxes, a sphere and a cylinder standing on the floor (each object its own
instance id), casts one ray per pixel with `open3d.t.geometry.RaycastingScene`
and writes:

| file              | content                                                                 |
|-------------------|-------------------------------------------------------------------------|
| `rgb.png`         | H×W×3 uint8: base colour × Lambertian shading + seeded smooth texture    |
| `depth.png`       | ground-truth z-depth, uint16 millimetres (0 = nothing hit)               |
| `labels.png`      | uint16 instance ids, 0 only where no surface was hit                     |
| `labels.json`     | {"id": "class name"} ("floor", "wall", "box", "sphere", "cylinder")     |
| `intrinsics.json` | plain fx, fy, cx, cy, width, height (pixel-centre convention of camera.py) |
| `sparse.csv`      | u,v,depth of `n_samples` points drawn by `sample_sparse` from depth.png  |
| `sparse.png`      | the same samples as a uint16 millimetre PNG                             |
| `scene.json`      | camera pose, object list and the floor plane in camera coordinates      |

Camera frame: OpenCV (x right, y down, z forward), metres. The scene is built in
camera coordinates and cast with an identity extrinsic, so `t_hit` is the
z-depth: `create_rays_pinhole` makes un-normalised directions K⁻¹[u+0.5, v+0.5, 1]
whose z component is 1. `Intrinsics.raycast_intrinsic_matrix()` shifts the
principal point by +0.5 so that pixel (u, v)'s ray passes through the point
`depthkit.camera.backproject` gives for that pixel.
"""
from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

from depthkit.camera import Intrinsics

#: Camera height above the floor (m) and downward pitch (degrees).
CAMERA_HEIGHT = 1.3
CAMERA_PITCH_DEG = 18.0

#: (instance id, class name, base RGB colour 0..1).
OBJECTS: tuple[tuple[int, str, tuple[float, float, float]], ...] = (
    (1, "floor", (0.62, 0.52, 0.40)),
    (2, "wall", (0.80, 0.80, 0.74)),
    (3, "wall", (0.70, 0.76, 0.82)),
    (4, "box", (0.80, 0.25, 0.20)),
    (5, "box", (0.20, 0.45, 0.80)),
    (6, "sphere", (0.25, 0.70, 0.30)),
    (7, "cylinder", (0.85, 0.70, 0.15)),
)


def camera_rotation(pitch_deg: float = CAMERA_PITCH_DEG) -> np.ndarray:
    """3×3 world→camera rotation of a camera pitched down by `pitch_deg` (world: x right, y down, z ahead)."""
    t = math.radians(pitch_deg)
    c, s = math.cos(t), math.sin(t)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def _quad(corners: list[list[float]]):
    """Two-triangle mesh of a planar quad given its 4 corners in order."""
    import open3d as o3d

    mesh = o3d.geometry.TriangleMesh()
    mesh.vertices = o3d.utility.Vector3dVector(np.asarray(corners, dtype=np.float64))
    mesh.triangles = o3d.utility.Vector3iVector(np.array([[0, 1, 2], [0, 2, 3]], dtype=np.int32))
    return mesh


def _on_floor(mesh, x: float, z: float, yaw_deg: float = 0.0):
    """Move a mesh so its bottom sits on the floor (world y = CAMERA_HEIGHT) centred at (x, z), rotated about y."""
    box = mesh.get_axis_aligned_bounding_box()
    lo, hi = box.get_min_bound(), box.get_max_bound()
    mesh.translate(-np.array([(lo[0] + hi[0]) / 2, hi[1], (lo[2] + hi[2]) / 2]))  # bottom centre -> origin (y down)
    yaw = math.radians(yaw_deg)
    rot = np.array([[math.cos(yaw), 0, math.sin(yaw)], [0, 1, 0], [-math.sin(yaw), 0, math.cos(yaw)]])
    mesh.rotate(rot, center=np.zeros(3))
    mesh.translate([x, CAMERA_HEIGHT, z])
    return mesh


def room_meshes() -> dict[int, Any]:
    """{instance id: o3d TriangleMesh} of the room in world coordinates (metres, y down, camera at origin)."""
    import open3d as o3d

    h, back, left, right, top = CAMERA_HEIGHT, 4.2, -1.9, 3.5, -1.6
    meshes: dict[int, Any] = {
        1: _quad([[left, h, 0.0], [right, h, 0.0], [right, h, back], [left, h, back]]),
        2: _quad([[left, top, back], [right, top, back], [right, h, back], [left, h, back]]),
        3: _quad([[left, top, 0.0], [left, top, back], [left, h, back], [left, h, 0.0]]),
        4: _on_floor(o3d.geometry.TriangleMesh.create_box(0.7, 0.55, 0.6), 0.45, 2.9, 25.0),
        5: _on_floor(o3d.geometry.TriangleMesh.create_box(0.45, 0.9, 0.45), -1.05, 3.3, -10.0),
        6: _on_floor(o3d.geometry.TriangleMesh.create_sphere(0.33, resolution=40), 1.0, 2.6),
        7: _on_floor(o3d.geometry.TriangleMesh.create_cylinder(0.2, 0.75, resolution=48, split=1)
                     .rotate(o3d.geometry.get_rotation_matrix_from_xyz((math.pi / 2, 0, 0)), center=(0, 0, 0)),
                     -0.45, 2.1),
    }
    return meshes


def default_intrinsics(width: int = 320, height: int = 240) -> Intrinsics:
    """A NYU-like camera for a width×height image (fx = fy = 0.875·width)."""
    f = 0.875 * width
    return Intrinsics(f, f, (width - 1) / 2.0, (height - 1) / 2.0, width, height)


def cast_scene(meshes: dict[int, Any], rotation: np.ndarray, intrinsics: Intrinsics) -> dict[str, np.ndarray]:
    """Cast one ray per pixel into world-frame `meshes` {instance id: mesh} seen through `rotation` (world→camera).

    Returns {"depth": H×W float32 z-depth (0 = miss), "labels": H×W int32 ids (0 = miss),
    "normals": H×W×3 hit normals, "directions": H×W×3 ray directions (z = 1)}. The meshes are rotated in place.
    """
    import open3d as o3d

    scene = o3d.t.geometry.RaycastingScene()
    geometry_to_id: dict[int, int] = {}
    for obj_id, mesh in meshes.items():
        mesh.rotate(rotation, center=np.zeros(3))  # world -> camera coordinates
        gid = scene.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(mesh))
        geometry_to_id[int(gid)] = obj_id
    w, h = intrinsics.width, intrinsics.height
    rays = scene.create_rays_pinhole(
        o3d.core.Tensor(intrinsics.raycast_intrinsic_matrix()), o3d.core.Tensor(np.eye(4)), w, h)
    hit = scene.cast_rays(rays)
    t = hit["t_hit"].numpy().astype(np.float64)
    directions = rays.numpy()[..., 3:6].astype(np.float64)
    ok = np.isfinite(t)
    depth = np.where(ok, t * directions[..., 2], 0.0).astype(np.float32)  # direction z is 1: t_hit = z-depth
    gids = hit["geometry_ids"].numpy().astype(np.int64)
    lut = np.zeros(max(geometry_to_id) + 2, dtype=np.int32)
    for gid, obj_id in geometry_to_id.items():
        lut[gid] = obj_id
    labels = np.where(ok, lut[np.clip(gids, 0, len(lut) - 1)], 0).astype(np.int32)
    return {"depth": depth, "labels": labels, "normals": hit["primitive_normals"].numpy().astype(np.float64),
            "directions": directions}


def render_room(intrinsics: Intrinsics, seed: int = 0) -> dict[str, Any]:
    """Cast the room: {"depth": H×W float32 m (0 = miss), "labels": H×W int32, "rgb": H×W×3 uint8, ...}."""
    rot = camera_rotation()
    cast = cast_scene(room_meshes(), rot, intrinsics)
    rgb = shade(cast["labels"], cast["normals"], cast["directions"], seed)
    return {"depth": cast["depth"], "labels": cast["labels"], "rgb": rgb, "rotation": rot}


def shade(labels: np.ndarray, normals: np.ndarray, directions: np.ndarray, seed: int,
          colours: dict[int, tuple[float, float, float]] | None = None) -> np.ndarray:
    """H×W×3 uint8: base colour × (ambient + Lambertian) + a seeded low-frequency texture per object.

    `colours` {instance id: RGB 0..1}; default the demo room's `OBJECTS`.
    """
    import cv2

    h, w = labels.shape
    n = normals / np.maximum(np.linalg.norm(normals, axis=-1, keepdims=True), 1e-12)
    n = np.where(np.sum(n * directions, axis=-1, keepdims=True) > 0, -n, n)  # face the camera
    light = np.array([0.4, -0.8, -0.45])  # towards a lamp up, left and behind the camera
    light /= np.linalg.norm(light)
    lambert = np.clip(n @ light, 0.0, 1.0)
    base = np.zeros((h, w, 3))
    palette = {i: col for i, _, col in OBJECTS} if colours is None else colours
    for obj_id, colour in palette.items():
        base[labels == obj_id] = colour
    rng = np.random.default_rng(seed)
    coarse = rng.normal(0.0, 1.0, size=(h // 8 + 1, w // 8 + 1, 3)).astype(np.float32)
    texture = cv2.resize(coarse, (w, h), interpolation=cv2.INTER_LINEAR)
    value = base * (0.3 + 0.7 * lambert)[..., None] * 255.0 + 6.0 * texture
    value[labels == 0] = 0.0
    return np.clip(np.round(value), 0, 255).astype(np.uint8)


def floor_plane_camera(rotation: np.ndarray) -> tuple[list[float], float]:
    """Floor plane n·p = d in camera coordinates (unit n pointing down, d in metres)."""
    n = rotation @ np.array([0.0, 1.0, 0.0])
    return n.tolist(), float(CAMERA_HEIGHT)


def make_room_scene(out_dir: str | Path, width: int = 320, height: int = 240, n_samples: int = 300,
                    seed: int = 0) -> Path:
    """Render the room and write its files (see the module docstring) into `out_dir`; returns the folder."""
    from depthkit.io.atomic import write_json
    from depthkit.io.images import read_depth, write_depth_png, write_png
    from depthkit.io.points import write_points_csv
    from depthkit.sampling import sample_sparse

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    k = default_intrinsics(width, height)
    r = render_room(k, seed)
    write_png(out / "rgb.png", r["rgb"])
    write_depth_png(out / "depth.png", r["depth"], 1000.0)
    write_png(out / "labels.png", r["labels"].astype(np.uint16))
    gt = read_depth(out / "depth.png", 1000.0)  # the stored (millimetre) ground truth
    sparse = sample_sparse(gt, n_samples, seed=seed)
    write_points_csv(out / "sparse.csv", sparse)
    write_depth_png(out / "sparse.png", sparse, 1000.0)
    names = {str(i): name for i, name, _ in OBJECTS}
    write_json(out / "labels.json", names, indent=1)
    write_json(out / "intrinsics.json", k.to_dict(), indent=1)
    normal, offset = floor_plane_camera(r["rotation"])
    scene = {
        "generator": "depthkit.samplegen.make_room_scene",
        "args": {"width": width, "height": height, "n_samples": n_samples, "seed": seed},
        "camera": {"height_m": CAMERA_HEIGHT, "pitch_down_deg": CAMERA_PITCH_DEG,
                   "world_to_camera_rotation": np.round(r["rotation"], 12).tolist()},
        "floor_plane_camera": {"normal": [round(x, 12) for x in normal], "offset_m": offset,
                               "note": "points p on the floor satisfy normal·p = offset (camera frame, metres)"},
        "objects": {str(i): name for i, name, _ in OBJECTS},
        "depth_scale": 1000.0,
    }
    write_json(out / "scene.json", scene, indent=1)
    return out


# -- a camera orbit through the same room (for fusion tests) ------------------------------------
#: Point of the room the orbit cameras look at (world coordinates of `room_meshes`, metres).
ORBIT_TARGET = (0.1, 0.9, 2.8)


def look_at(eye: np.ndarray, target: np.ndarray) -> np.ndarray:
    """4×4 camera-to-world pose (OpenCV axes, world y down) of a camera at `eye` looking at `target`."""
    eye, target = np.asarray(eye, dtype=np.float64), np.asarray(target, dtype=np.float64)
    z = target - eye
    z /= np.linalg.norm(z)
    x = np.cross([0.0, 1.0, 0.0], z)
    x /= np.linalg.norm(x)
    pose = np.eye(4)
    pose[:3, :3] = np.stack([x, np.cross(z, x), z], axis=1)
    pose[:3, 3] = eye
    return pose


def orbit_poses(n_frames: int = 8, span_deg: float = 50.0, radius: float = 2.6,
                target: tuple[float, float, float] = ORBIT_TARGET) -> np.ndarray:
    """N×4×4 camera-to-world poses on a horizontal arc of `span_deg` around `target`, at the demo camera's height."""
    t = np.asarray(target, dtype=np.float64)
    angles = np.radians(np.linspace(-span_deg / 2, span_deg / 2, n_frames))
    poses = []
    for a in angles:
        eye = t + radius * np.array([math.sin(a), 0.0, -math.cos(a)])
        eye[1] = 0.0  # camera height: world y = 0 is CAMERA_HEIGHT above the floor
        poses.append(look_at(eye, t))
    return np.asarray(poses)


def render_view(pose: np.ndarray, intrinsics: Intrinsics, seed: int = 0) -> dict[str, Any]:
    """Cast the room (world coordinates) from camera-to-world `pose`: depth (z, metres), labels, rgb, as
    `render_room`."""
    import open3d as o3d

    scene = o3d.t.geometry.RaycastingScene()
    geometry_to_id: dict[int, int] = {}
    for obj_id, mesh in room_meshes().items():
        geometry_to_id[int(scene.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(mesh)))] = obj_id
    extrinsic = np.linalg.inv(np.asarray(pose, dtype=np.float64))
    rays = scene.create_rays_pinhole(o3d.core.Tensor(intrinsics.raycast_intrinsic_matrix()), o3d.core.Tensor(extrinsic),
                                     intrinsics.width, intrinsics.height)
    hit = scene.cast_rays(rays)
    t = hit["t_hit"].numpy().astype(np.float64)
    directions = rays.numpy()[..., 3:6].astype(np.float64)
    ok = np.isfinite(t)
    depth = np.where(ok, t, 0.0).astype(np.float32)  # camera-z of each direction is 1: t_hit is z-depth
    gids = hit["geometry_ids"].numpy().astype(np.int64)
    lut = np.zeros(max(geometry_to_id) + 2, dtype=np.int32)
    for gid, obj_id in geometry_to_id.items():
        lut[gid] = obj_id
    labels = np.where(ok, lut[np.clip(gids, 0, len(lut) - 1)], 0).astype(np.int32)
    rgb = shade(labels, hit["primitive_normals"].numpy().astype(np.float64), directions, seed)
    return {"depth": depth, "labels": labels, "rgb": rgb}


def render_orbit(n_frames: int = 8, width: int = 160, height: int = 120, span_deg: float = 50.0,
                 seed: int = 0) -> list[dict[str, Any]]:
    """Frames of the room seen from `orbit_poses`: each {"depth", "labels", "rgb", "pose", "intrinsics"}."""
    k = default_intrinsics(width, height)
    frames = []
    for pose in orbit_poses(n_frames, span_deg):
        view = render_view(pose, k, seed)
        view.update(pose=pose, intrinsics=k)
        frames.append(view)
    return frames


# -- a room of named objects (tests of segment.objects) ---------------------------------------------
#: (instance id, name, base RGB colour 0..1) of `object_room`: a floor, two walls meeting in a corner, two boxes.
OBJECT_ROOM: tuple[tuple[int, str, tuple[float, float, float]], ...] = (
    (1, "floor", (0.55, 0.45, 0.35)),
    (2, "wall", (0.85, 0.84, 0.78)),
    (3, "wall", (0.62, 0.72, 0.80)),
    (4, "box", (0.80, 0.22, 0.18)),
    (5, "box", (0.18, 0.42, 0.78)),
)


def camera_rotation_xyz(pitch_deg: float, roll_deg: float = 0.0) -> np.ndarray:
    """3×3 world→camera rotation: pitched down by `pitch_deg`, then rolled by `roll_deg` about the optical axis."""
    t = math.radians(roll_deg)
    roll = np.array([[math.cos(t), -math.sin(t), 0.0], [math.sin(t), math.cos(t), 0.0], [0.0, 0.0, 1.0]])
    return roll @ camera_rotation(pitch_deg)


#: Optional additions to `object_room_meshes` (extras=...): name -> (instance id, name, base RGB colour).
#: "cupboard": a tall cupboard as white as the back wall, 0.5 m deep, standing against it (its front is a
#: vertical plane that is no wall); "alcove": the back wall ends 0.3 m left of the camera and the room
#: continues 2 m deeper beyond its end (a wall that ends is still a wall, though the alcove lies behind its plane).
OBJECT_ROOM_EXTRAS: dict[str, tuple[int, str, tuple[float, float, float]]] = {
    "cupboard": (6, "cupboard", (0.85, 0.84, 0.78)),
    "alcove": (7, "wall", (0.75, 0.80, 0.70)),
}


def object_room_meshes(wall_distance: float = 4.0, extras: tuple[str, ...] = ()) -> dict[int, Any]:
    """{id: o3d TriangleMesh} of `OBJECT_ROOM` (and `OBJECT_ROOM_EXTRAS` named in `extras`) in world
    coordinates (metres, y down, camera at the origin).

    The back wall stands `wall_distance` ahead, the side wall 1.8 m to the left; the boxes stand
    on the floor (world y = CAMERA_HEIGHT) in front of the back wall.
    """
    import open3d as o3d

    h, back, left, right, top = CAMERA_HEIGHT, wall_distance, -1.8, 4.0, -1.7
    end, deep = (-0.3, back + 2.0) if "alcove" in extras else (right, back)
    meshes = {
        1: _quad([[left, h, 0.0], [right, h, 0.0], [right, h, back], [left, h, back]]),
        2: _quad([[left, top, back], [end, top, back], [end, h, back], [left, h, back]]),
        3: _quad([[left, top, 0.0], [left, top, back], [left, h, back], [left, h, 0.0]]),
        4: _on_floor(o3d.geometry.TriangleMesh.create_box(0.8, 0.7, 0.6), 0.5, back - 1.2, 20.0),
        5: _on_floor(o3d.geometry.TriangleMesh.create_box(0.5, 1.0, 0.5), -0.8, back - 0.9, -15.0),
    }
    if "alcove" in extras:
        meshes[1] += _quad([[end, h, back], [right, h, back], [right, h, deep], [end, h, deep]])
        meshes[7] = _quad([[end, top, deep], [right, top, deep], [right, h, deep], [end, h, deep]])
    if "cupboard" in extras:
        meshes[6] = _on_floor(o3d.geometry.TriangleMesh.create_box(1.3, 1.9, 0.5), 1.9, back - 0.25)
    return meshes


def render_object_room(intrinsics: Intrinsics, pitch_deg: float = CAMERA_PITCH_DEG, roll_deg: float = 0.0,
                       wall_distance: float = 4.0, seed: int = 0, extras: tuple[str, ...] = ()) -> dict[str, Any]:
    """Cast `OBJECT_ROOM` (plus the `OBJECT_ROOM_EXTRAS` named in `extras`) from a camera pitched by
    `pitch_deg` and rolled by `roll_deg` (degrees).

    Returns {"depth": H×W float32 m (0 = miss), "labels": H×W int32 ids of OBJECT_ROOM,
    "rgb": H×W×3 uint8, "names": {id: name}, "rotation": world→camera 3×3,
    "down": the gravity direction in the camera frame}.
    """
    rot = camera_rotation_xyz(pitch_deg, roll_deg)
    cast = cast_scene(object_room_meshes(wall_distance, extras), rot, intrinsics)
    depth, labels = cast["depth"], cast["labels"]
    parts = list(OBJECT_ROOM) + [OBJECT_ROOM_EXTRAS[e] for e in extras]
    rgb = shade(labels, cast["normals"], cast["directions"], seed, {i: col for i, _, col in parts})
    return {"depth": depth, "labels": labels, "rgb": rgb, "names": {i: n for i, n, _ in parts},
            "rotation": rot, "down": rot @ np.array([0.0, 1.0, 0.0])}
