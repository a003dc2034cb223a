"""PLY export of Open3D meshes and point clouds (binary, checked, atomic)."""
from __future__ import annotations

import re
from pathlib import Path

from depthkit.errors import DataError
from depthkit.io.atomic import atomic_path, size_limit_reached
from depthkit.io.native import native_stderr

#: The most characters of an object's label in its file name.
SLUG_MAX = 64

#: The PLY header comment of a frame's meshes and point clouds (`depthkit run`, `Completion.save`).
CAMERA_FRAME = "depthkit: units metres; camera frame of the image (x right, y down, z forward, camera at the origin)"


def object_filename(object_id: int, label: str | None = None, suffix: str = "") -> str:
    """`object_<id>[_<label>]<suffix>.ply` with the label reduced to [a-z0-9-] and cut to `SLUG_MAX` characters
    (a file name may be 255 bytes; the id keeps names apart). Accented letters keep their base letter ("café"
    was "caf"); a label of no Latin letter or digit at all gives no slug.

    >>> object_filename(3, "TV stand"), object_filename(4, "Café"), object_filename(5, "椅子")
    ('object_3_tv-stand.ply', 'object_4_cafe.ply', 'object_5.ply')
    >>> len(object_filename(1, "a" * 300, "_original"))
    86
    """
    import unicodedata

    name = f"object_{int(object_id)}"
    if label:
        plain = unicodedata.normalize("NFKD", str(label)).encode("ascii", "ignore").decode("ascii")
        slug = re.sub(r"[^a-z0-9]+", "-", plain.lower()).strip("-")[:SLUG_MAX].strip("-")
        if slug:
            name += f"_{slug}"
    return f"{name}{suffix}.ply"


def write_mesh(path: str | Path, mesh, comment: str = CAMERA_FRAME) -> Path:
    """Write an `open3d.geometry.TriangleMesh` as binary PLY with `comment` (its units and frame) in the header;
    Open3D's False return is an error."""
    import open3d as o3d

    path = Path(path)
    with atomic_path(path) as tmp:
        with native_stderr() as chatter:
            ok = o3d.io.write_triangle_mesh(str(tmp), mesh, write_ascii=False, compressed=False,
                                            write_vertex_normals=mesh.has_vertex_normals(),
                                            write_vertex_colors=mesh.has_vertex_colors(), print_progress=False)
        if not ok or write_failed(chatter):
            why = size_limit_reached(tmp) or chatter_line(chatter)
            raise DataError(f"{path}: Open3D could not write the mesh ({why})")
        add_header_comment(tmp, comment)
    chatter.replay()
    return path


def write_point_cloud(path: str | Path, cloud, comment: str = CAMERA_FRAME) -> Path:
    """Write an `open3d.geometry.PointCloud` as binary PLY with `comment` in the header; Open3D's False return is an
    error."""
    import open3d as o3d

    path = Path(path)
    with atomic_path(path) as tmp:
        with native_stderr() as chatter:
            ok = o3d.io.write_point_cloud(str(tmp), cloud, write_ascii=False, compressed=False, print_progress=False)
        if not ok or write_failed(chatter):
            why = size_limit_reached(tmp) or chatter_line(chatter)
            raise DataError(f"{path}: Open3D could not write the point cloud ({why})")
        add_header_comment(tmp, comment)
    chatter.replay()
    return path


def add_header_comment(path: Path, comment: str) -> None:
    """Put `comment <comment>` after the `format` line of the PLY Open3D wrote at `path`: its header said nothing
    of units or frame ("comment Created by Open3D" only), so a PLY opened elsewhere read as any unit."""
    data = path.read_bytes()
    line = data.find(b"\nformat ", 0, 64)
    cut = data.find(b"\n", line + 1) + 1 if line >= 0 else 0
    if cut > 0:
        path.write_bytes(data[:cut] + b"comment " + comment.encode("ascii") + b"\n" + data[cut:])


def write_failed(chatter) -> bool:
    """True when RPly reported a failed write: Open3D 0.20 still returns True then (a disk that filled up
    mid-file), and the PLY is cut short."""
    return any(line.startswith("RPly:") for line in chatter.text.splitlines())


def chatter_line(chatter) -> str:
    """Open3D's reason, when its captured output says one; else a generic one."""
    return "empty mesh or disk full" if not chatter.text.strip() else chatter.first_line()[:120]


def merge_meshes(meshes) -> object:
    """One `TriangleMesh` holding every mesh in `meshes` (vertex colours kept)."""
    import open3d as o3d

    scene = o3d.geometry.TriangleMesh()
    for mesh in meshes:
        scene += mesh
    return scene
