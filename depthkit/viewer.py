"""Looking at an output folder: its geometries by name, an Open3D window, or a software-rendered preview.png.

`folder_geometries(out)` reads what `depthkit run` / `batch` / `fuse` wrote: the per-object
meshes (`objects/*.ply`), else the whole scene (`scene.ply`), else the per-object point clouds
(`points/*.ply`), else the depth map (`depth.npy` + `rgb.png` + `intrinsics.json`) as one grid
mesh; given one PLY file, that mesh or point cloud. A fused folder's world-frame meshes are brought into
its first camera's frame (`trajectory.txt`), so every preview looks from near the camera. `show_window` opens
Open3D's `O3DVisualizer` (`open3d.visualization.draw`) with one named geometry per
object, each toggled by its check box in the scene panel. `write_preview` draws the
same geometries with `depthkit.render` (no GPU, no display needed).
"""
from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from depthkit.errors import DataError, UsageError
from depthkit.io.geomfiles import check_header
from depthkit.io.native import native_stderr


def folder_intrinsics(out: Path):
    """The folder's `intrinsics.json` as `Intrinsics`, or None when absent."""
    from depthkit.camera import Intrinsics

    path = out / "intrinsics.json"
    if out.is_file():  # a PLY file: no camera
        return None
    if path.exists() and not path.is_file():
        raise DataError(f"{path}: is a folder (or another non-file), not the camera's intrinsics JSON depthkit writes")
    return Intrinsics.from_json(path) if path.is_file() else None


def _read_ply(path: Path, reader: Any, part: str, what: str) -> Any:
    """`reader(path)` (an Open3D reader) with RPly's and Open3D's own lines (fds 2 and 1) turned into one
    DataError when the geometry has no `part` ("triangles", "points"); passed on otherwise."""
    if path.is_dir():
        raise DataError(f"{path}: is a folder, not a {what} (PLY file)")
    check_header(path)  # the counts its header declares, before Open3D allocates them (1e9 vertices: 22 GB)
    from depthkit.io.geomfiles import check_face_sizes, ply_header, ply_in_open3d_order
    from depthkit.io.images import file_head

    count, props = ply_header(path)
    if count == 0:  # was "not a readable point cloud (… Read PLY failed: number of vertex <= 0.)"
        raise DataError(f"{path}: an empty PLY (its header declares 0 vertices), so there is no {what} to draw")
    if count is None and not file_head(path, 4).startswith(b"ply"):  # junk: "no vertex element" misled
        raise DataError(f"{path}: not a readable {what}: not a PLY file (it does not start with 'ply')")
    if count is None:  # a PLY of other elements only (a camera, faces alone): "… number of vertex <= 0." too
        raise DataError(f"{path}: a PLY without a vertex element, so there is no {what} to draw")
    if not {"x", "y", "z"} <= props:  # vertices of colours only, say: the same Open3D line
        missing = ", ".join(sorted({"x", "y", "z"} - props))
        raise DataError(f"{path}: its vertices have no {missing} coordinate (their properties: "
                        f"{', '.join(sorted(props)) or 'none'}), so there is no {what} to draw")

    if part == "triangles":
        check_face_sizes(path)  # a face of 0 vertices: SIGSEGV in Open3D's reader
    reordered = ply_in_open3d_order(path)  # z before x or y: valid, but "RPly: Aborted by user" from Open3D
    with native_stderr() as chatter:
        if reordered is None:
            geometry = reader(str(path))
        else:
            import tempfile

            try:
                with tempfile.TemporaryDirectory(prefix="depthkit-view-") as tmp:
                    copy = Path(tmp) / "reordered.ply"
                    copy.write_bytes(reordered)
                    geometry = reader(str(copy))
            except OSError as err:
                raise DataError(f"{path}: its vertices hold z before x or y, which Open3D reads only as x, y, z, and "
                                f"the reordered copy could not be written to the temporary folder "
                                f"({err.strerror or err})") from None
    # RPly (on fd 2) stopped early, e.g. at a header that promises more than the file holds: Open3D keeps what it
    # had read and warns "Read PLY failed" (through Python's stdout, which a test runner may hold instead of fd 1)
    failed = any(line.startswith("RPly:") or "Read PLY failed" in line for line in chatter.lines())
    if failed and len(getattr(geometry, part)) > 0:
        raise DataError(f"{path}: a truncated or corrupt PLY (Open3D read {len(getattr(geometry, part))} {part} and "
                        f"then failed: {chatter.first_line()[:100]})")
    if len(getattr(geometry, part)) == 0:
        why = chatter.first_line()
        raise DataError(f"{path}: not a readable {what} (Open3D read no {part}{': ' + why[:100] if why else ''})")
    check_geometry(geometry, path)
    chatter.replay()
    return geometry


def check_geometry(geometry: Any, path: Path) -> None:
    """DataError when a mesh or point cloud read from `path` holds NaN/infinite coordinates or a face naming a
    vertex it does not have (Open3D reads such a face and then crashes on it: SIGSEGV in compute_vertex_normals)."""
    xyz = np.asarray(geometry.points if hasattr(geometry, "points") else geometry.vertices)
    bad = ~np.all(np.isfinite(xyz), axis=1)
    if bad.any():
        raise DataError(f"{path}: {int(bad.sum())} of {len(xyz)} vertices hold NaN or infinite coordinates "
                        f"(a corrupt PLY)")
    if hasattr(geometry, "triangles"):
        tri = np.asarray(geometry.triangles)
        out = (tri < 0) | (tri >= len(xyz))
        if out.any():
            k = int(np.flatnonzero(out.any(axis=1))[0])
            raise DataError(f"{path}: face {k} names vertex {int(tri[k][out[k]][0])}, but the mesh has vertices "
                            f"0..{len(xyz) - 1} (a corrupt PLY)")


def folder_geometries(out: str | Path) -> list[tuple[str, Any]]:
    """[(name, Open3D geometry)] of an output folder, objects in file order (see the module docstring).

    [] for a folder depthkit wrote that holds no geometry; a UsageError for any other folder without one.
    """
    import open3d as o3d

    out = Path(out)
    if out.is_file():
        return file_geometries(out)
    if not out.is_dir():
        from depthkit.io.paths import file_problem, special_kind

        kind = special_kind(out)
        what = f"is {kind}, not a folder or a file" if kind else file_problem(out) or "not a folder or a file"
        raise UsageError(f"{out}: {what} (expected a depthkit output folder or a PLY file)")
    meshes = sorted((out / "objects").glob("*.ply")) if (out / "objects").is_dir() else []
    if not meshes and (out / "scene.ply").is_file():
        meshes = [out / "scene.ply"]
    if meshes:
        to_camera = first_camera_from_world(out)
        found = []
        for path in meshes:
            mesh = _read_ply(path, o3d.io.read_triangle_mesh, "triangles", "triangle mesh")
            if to_camera is not None:
                mesh.transform(to_camera)
            mesh.compute_vertex_normals()
            found.append((path.stem, mesh))
        return found
    clouds = sorted((out / "points").glob("*.ply")) if (out / "points").is_dir() else []
    if clouds:
        return [(p.stem, _read_ply(p, o3d.io.read_point_cloud, "points", "point cloud")) for p in clouds]
    depth_path, rgb_path = out / "depth.npy", out / "rgb.png"
    k = folder_intrinsics(out)
    if not depth_path.is_file() or not rgb_path.is_file() or k is None:
        from depthkit.io.manifest import is_depthkit_folder

        if is_depthkit_folder(out):
            lost = _lost_geometry(out)
            if lost is not None:
                from depthkit.io.paths import special_kind

                kind = special_kind(lost)
                now = "a folder" if lost.is_dir() else kind if kind is not None else "missing"
                raise DataError(f"{lost}: listed in {out / 'manifest.json'} but {now} now: the folder was changed "
                                "after depthkit wrote it; rerun the command that made it")
            return []  # depthkit wrote it and it holds nothing to draw (e.g. a fusion that produced no surface)
        from depthkit.colmap_model import model_folder
        from depthkit.sfm import STATE_FILE

        if (out / STATE_FILE).is_file() and model_folder(out) is None:
            raise UsageError(f"{out}: a depthkit sfm run that has written no model yet (half-written, or "
                             f"stopped); finish it with depthkit sfm IMAGES --out {out} --resume")
        if model_folder(out) is not None:  # was "not a depthkit output folder", of the folder depthkit sfm wrote
            raise UsageError(f"{out}: a COLMAP model (as depthkit sfm writes), not an output folder view draws; "
                             f"complete and fuse it first (depthkit fuse PIPELINE --dataset MODEL --sampler dataset "
                             f"--scale-from gt or --scale S --out DIR), then view DIR")
        plys = sorted(p.name for p in out.glob("*.ply") if p.is_file())
        also = f"; it holds {len(plys)} PLY files: view one, e.g. depthkit view {out / plys[0]}" if plys else ""
        raise UsageError(f"{out}: not a depthkit output folder (expected objects/*.ply, or depth.npy, rgb.png and "
                         f"intrinsics.json){also}")
    from depthkit.io.image_header import header_size
    from depthkit.io.images import read_depth, read_rgb
    from depthkit.render import grid_mesh

    depth = read_depth(depth_path)
    if (k.width, k.height) != (depth.shape[1], depth.shape[0]):
        raise DataError(f"{depth_path}: size {depth.shape[1]}x{depth.shape[0]} does not match intrinsics.json "
                        f"({k.width}x{k.height})")
    with open(rgb_path, "rb") as fh:  # the size first: a 1 MB PNG can decode to gigabytes
        stored = header_size(fh.read(1 << 16))
    if stored is not None and stored != (k.width, k.height):
        raise DataError(f"{rgb_path}: size {stored[0]}x{stored[1]} does not match depth.npy / intrinsics.json "
                        f"({k.width}x{k.height})")
    rgb = read_rgb(rgb_path)
    if depth.shape != rgb.shape[:2]:
        raise DataError(f"{depth_path}: size {depth.shape[1]}x{depth.shape[0]} does not match rgb.png")
    if not (depth > 0).any():
        raise DataError(f"{depth_path}: holds no depth (every pixel is 0), so there is nothing to draw; depthkit "
                        "never writes such a map: rerun the command that made the folder")
    return [("depth", grid_mesh(depth, rgb, k, step=max(1, depth.shape[1] // 320)))]


#: The most bytes of a PLY header read to tell a mesh from a point cloud.
_HEADER_MAX = 1 << 16


def ply_faces(path: Path) -> int:
    """The face count a PLY file's header declares (0 for a point cloud); a DataError for an empty file or one
    that is no PLY (the first line is not `ply`)."""
    with open(path, "rb") as fh:
        head = fh.read(_HEADER_MAX)
    if not head:
        raise DataError(f"{path}: is empty, not a PLY file")
    if head.split(b"\n", 1)[0].strip() != b"ply":
        raise UsageError(f"{path}: not a PLY file (its first line is not 'ply'); depthkit view draws an output "
                        "folder or a PLY mesh or point cloud")
    for line in head.split(b"end_header", 1)[0].splitlines():
        words = line.split()
        if words[:2] == [b"element", b"face"] and len(words) == 3 and words[2].isdigit():
            return int(words[2])
    return 0


def file_geometries(path: Path) -> list[tuple[str, Any]]:
    """[(stem, geometry)] of one PLY file: a mesh when its header declares faces, else a point cloud."""
    import open3d as o3d

    if ply_faces(path) > 0:
        mesh = _read_ply(path, o3d.io.read_triangle_mesh, "triangles", "triangle mesh")
        mesh.compute_vertex_normals()
        return [(path.stem, mesh)]
    return [(path.stem, _read_ply(path, o3d.io.read_point_cloud, "points", "point cloud"))]


def _lost_geometry(out: Path) -> Path | None:
    """The first file to draw (a mesh, point cloud, depth map, its rgb.png or intrinsics.json) that `out`'s manifest
    lists and that is no longer a file."""
    from depthkit.io.manifest import read_manifest

    manifest = read_manifest(out) or {}
    for rel in manifest.get("files", {}):
        drawn = rel in ("scene.ply", "depth.npy", "rgb.png", "intrinsics.json") or (
            rel.startswith(("objects/", "points/")) and rel.endswith(".ply"))
        if drawn and not (out / rel).is_file():
            return out / rel
    return None


def first_camera_from_world(out: Path) -> np.ndarray | None:
    """4×4 world-to-camera of the first pose in `out/trajectory.txt` (a fused folder), or None."""
    path = out / "trajectory.txt"
    if path.exists() and not path.is_file():
        raise DataError(f"{path}: is a folder (or another non-file), not the fused run's trajectory (TUM text)")
    if not path.is_file():
        return None
    from depthkit.poses import read_tum

    poses = read_tum(path).poses
    return np.linalg.inv(poses[0]) if len(poses) else None


def write_preview(out: str | Path, path: str | Path, width: int = 400, height: int = 300) -> Path:
    """Draw `out`'s geometries into `path` (PNG) from the turned viewpoint; point clouds become tiny meshes."""
    import open3d as o3d

    from depthkit.io.images import write_png
    from depthkit.render import preview_image

    out = Path(out)
    meshes = []
    for _, geom in folder_geometries(out):
        if isinstance(geom, o3d.geometry.PointCloud):
            geom = points_as_mesh(preview_points(geom))
        meshes.append(geom)
    if out.is_file():
        in_front(meshes)
    return write_png(path, preview_image(meshes, folder_intrinsics(out), width=width, height=height))


def in_front(meshes: list[Any]) -> None:
    """Move meshes of no known camera (one PLY file) in front of the preview's camera, in place, when some vertex
    lies at z <= 0: the preview looks down +z from the origin and drops what lies behind it, so a mesh about the
    origin or in the z = 0 plane (most meshes made elsewhere; a fused scene.ply in world coordinates) was drawn
    as a blank picture, exit 0. Meshes wholly in front (depthkit's camera-frame objects) are left as they are."""
    verts = [np.asarray(m.vertices) for m in meshes if len(m.vertices)]
    if not verts or np.concatenate(verts)[:, 2].min() > 0:
        return
    xyz = np.concatenate(verts)
    lo, hi = xyz.min(axis=0), xyz.max(axis=0)
    extent = max(float(np.linalg.norm(hi - lo)), 1e-2)  # a mesh of one point: still 2 cm ahead
    shift = np.array([0.0, 0.0, 2.0 * extent]) - (lo + hi) / 2.0  # the centre 2 diagonals ahead: all stays in front
    for m in meshes:
        m.translate(shift)


PREVIEW_MAX_POINTS = 1_000_000  # about 8 per pixel of a 400×300 preview


def preview_points(cloud: Any, limit: int | None = None) -> Any:
    """`cloud`, or every k-th of its points when it holds more than `limit` (default `PREVIEW_MAX_POINTS`;
    k = ceil(n / limit)).

    A preview panel has about 10^5 pixels: a 5 M-point cloud drawn whole took 3.9 GB and 52 s; every k-th point
    (the file's order, so the same picture each time) covers the same pixels.
    """
    limit = PREVIEW_MAX_POINTS if limit is None else limit
    n = len(cloud.points)
    return cloud if n <= limit else cloud.uniform_down_sample(-(-n // limit))


def points_as_mesh(cloud):
    """A point cloud as a mesh of one degenerate triangle per point (the renderer splats vertices and centroids)."""
    import open3d as o3d

    pts = np.asarray(cloud.points)
    n = pts.shape[0]
    mesh = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(pts),
                                     o3d.utility.Vector3iVector(
                                         np.repeat(np.arange(n, dtype=np.int32)[:, None], 3, axis=1)))
    if cloud.has_colors():
        mesh.vertex_colors = cloud.colors
    return mesh


def has_display() -> bool:
    """True when an X11 or Wayland display is named in the environment."""
    import os

    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


def show_window(out: str | Path) -> None:
    """Open Open3D's viewer on `out`: one named geometry per object, toggled in the scene panel (blocks until
    closed)."""
    import open3d as o3d

    items = [{"name": name, "geometry": geom} for name, geom in folder_geometries(out)]
    o3d.visualization.draw(items, title=f"depthkit view {out}", show_ui=True)


def frame_folders(out: str | Path, limit: int = 3) -> list[Path]:
    """Up to `limit` frame folders inside a run folder (`batch`: OUT/<frame>/, `evaluate --save-images`:
    OUT/frames/<frame>/), sorted; [] for any other folder."""
    from depthkit.io.manifest import read_manifest

    root = Path(out)
    manifest = read_manifest(root)
    if manifest is None or manifest.get("kind") not in ("batch", "evaluate"):
        return []
    found: list[Path] = []
    for parent in (root, root / "frames"):
        if not parent.is_dir():
            continue
        for sub in sorted(p for p in parent.iterdir() if p.is_dir() and not p.name.startswith(".")):
            if (sub / "depth.npy").is_file() or (sub / "objects").is_dir():  # a folder `view` can draw
                found.append(sub)
                if len(found) >= limit:
                    return found
    return found


def images_only(out: str | Path) -> bool:
    """True for a folder of `evaluate` (its root, or a `--save-images` frame folder): PNG images and metrics only,
    nothing `view` can draw in 3-D."""
    from depthkit.io.manifest import read_manifest

    manifest = read_manifest(out) or {}
    config = manifest.get("config")
    return manifest.get("kind") == "evaluate" or (isinstance(config, dict) and config.get("task") == "evaluate")


def folder_summary(out: str | Path) -> str:
    """One line about the folder: frame name, size and objects (from metrics.json when present)."""
    path = Path(out) / "metrics.json"
    if not path.is_file():
        return str(out)
    from depthkit.io.jsonio import loads

    try:  # depthkit's reader: a frame name that is no valid UTF-8 was written as "path_bytes_b64:…"
        m = loads(path.read_bytes())
    except (OSError, ValueError, RecursionError):  # ValueError: not JSON or not UTF-8; RecursionError: too deep
        return str(out)
    if not isinstance(m, dict):
        return str(out)
    frame = m.get("frame")
    name = frame if isinstance(frame, str) else str(out)
    size, objects = m.get("size"), m.get("objects")
    parts = []
    if isinstance(size, dict) and size.get("width"):
        parts.append(f"{size['width']}x{size.get('height')}")
    if isinstance(objects, (int, list)):
        parts.append(f"{objects if isinstance(objects, int) else len(objects)} objects")
    return f"{name}: {', '.join(parts)}" if parts else name
