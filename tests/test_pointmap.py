"""The point-map projection: a z-buffer of splats drops the points behind a surface, keeps the rest."""
from __future__ import annotations

import numpy as np

from depthkit.camera import Intrinsics
from depthkit.pointmap import project_world, rasterize_samples, read_point_map, visible


def grid(x0, x1, y0, y1, z, step):
    xs, ys = np.meshgrid(np.arange(x0, x1 + 1e-9, step), np.arange(y0, y1 + 1e-9, step))
    return np.stack([xs.ravel(), ys.ravel(), np.full(xs.size, z)], axis=1)


def test_points_behind_a_surface_are_dropped():
    k = Intrinsics(100.0, 100.0, 79.5, 59.5, 160, 120)
    front = grid(-0.8, 0.0, -0.5, 0.5, 2.0, 0.05)   # a board on the left half, 2 m away
    back = grid(-2.0, 2.0, -1.2, 1.2, 4.0, 0.1)     # a wall behind it, 4 m away
    xyz = np.concatenate([front, back])
    u, v, z = project_world(xyz, np.eye(4), k)
    keep = visible(u, v, z, (120, 160), splat_radius=4)
    is_front = np.arange(len(xyz)) < len(front)
    assert keep[is_front].all()
    # wall points whose ray passes through the board are hidden; those beside it are not
    behind = ~is_front & (xyz[:, 0] / 2 > -0.8 + 0.05) & (xyz[:, 0] / 2 < -0.05) & (np.abs(xyz[:, 1] / 2) < 0.45)
    clear = ~is_front & ((xyz[:, 0] / 2 > 0.1) | (xyz[:, 0] / 2 < -0.9)) & (z > 0)
    inside = (u >= -0.5) & (u < 159.5) & (v >= -0.5) & (v < 119.5)
    assert behind.sum() > 20 and not keep[behind & inside].any()
    assert keep[clear & inside].all()
    naive, _ = rasterize_samples(u, v, z, (120, 160))
    sparse, _ = rasterize_samples(u[keep], v[keep], z[keep], (120, 160))
    assert set(np.unique(sparse[sparse > 0])) == {2.0, 4.0}
    # with no splat every wall point between the board's points shows through
    thin = visible(u, v, z, (120, 160), splat_radius=0)
    assert thin[behind & inside].sum() > keep[behind & inside].sum()
    assert np.count_nonzero(naive) >= np.count_nonzero(sparse)


def test_points_behind_the_camera_or_outside_are_dropped():
    k = Intrinsics(50.0, 50.0, 15.5, 11.5, 32, 24)
    xyz = np.array([[0.0, 0.0, -1.0], [5.0, 0.0, 1.0], [0.0, 0.0, 1.0]])
    u, v, z = project_world(xyz, np.eye(4), k)
    assert visible(u, v, z, (24, 32)).tolist() == [False, False, True]
    sparse, hints = rasterize_samples(u, v, z, (24, 32), {"track_length": np.array([3.0, 4.0, 5.0])})
    assert np.count_nonzero(sparse) == 1 and sparse[12, 16] == 1.0  # (15.5, 11.5) rounds half to even
    assert hints["track_length"][sparse > 0].tolist() == [5.0]


def test_read_point_map(tmp_path):
    import pytest

    from depthkit.errors import DataError

    good = tmp_path / "m.ply"
    good.write_text("ply\nformat ascii 1.0\nelement vertex 2\nproperty float x\nproperty float y\nproperty float z\n"
                    "end_header\n0 0 1\n1 2 3\n")
    assert read_point_map(good).tolist() == [[0, 0, 1], [1, 2, 3]]
    (tmp_path / "e.ply").write_text("ply\nformat ascii 1.0\nelement vertex 0\nproperty float x\nproperty float y\n"
                                    "property float z\nend_header\n")
    with pytest.raises(DataError, match="holds no points"):
        read_point_map(tmp_path / "e.ply")
    (tmp_path / "x.ply").write_text("hello")
    with pytest.raises(DataError, match="not a PLY"):
        read_point_map(tmp_path / "x.ply")


def test_the_vertex_count_is_read_from_the_element_line_not_a_comment(tmp_path):
    """A header comment 'element vertex 0' made the map 'hold no points'."""
    p = tmp_path / "c.ply"
    p.write_text("ply\nformat ascii 1.0\ncomment element vertex 0\nelement vertex 2\nproperty float x\n"
                 "property float y\nproperty float z\nend_header\n0 0 1\n1 2 3\n")
    assert read_point_map(p).tolist() == [[0, 0, 1], [1, 2, 3]]


def test_a_ply_without_coordinates_or_an_unknown_format_is_named(tmp_path):
    """x, y only read as points at z = 0 ('holds no samples' on every frame); a .bin map said 'holds no points'."""
    import pytest

    from depthkit.errors import DataError

    p = tmp_path / "xy.ply"
    p.write_text("ply\nformat ascii 1.0\nelement vertex 2\nproperty float x\nproperty float y\nend_header\n1 2\n3 4\n")
    with pytest.raises(DataError, match=r"xy.ply: its PLY vertices have no z coordinate \(properties: x, y\)"):
        read_point_map(p)
    p.write_text("ply\nformat ascii 1.0\nelement vertex 1\nproperty uchar red\nproperty uchar green\n"
                 "property uchar blue\nend_header\n1 2 3\n")
    with pytest.raises(DataError, match=r"have no x, y, z coordinate \(properties: blue, green, red\)"):
        read_point_map(p)
    (tmp_path / "map.bin").write_bytes(b"\0" * 24)
    with pytest.raises(DataError, match=r"map.bin: not a point-cloud file depthkit reads \(expected .ply, .pcd"):
        read_point_map(tmp_path / "map.bin")
