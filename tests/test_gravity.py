import numpy as np

from depthkit.camera import backproject
from depthkit.gravity import estimate_gravity, find_layout, pixel_normals
from depthkit.objects import OBJECT_DEFAULTS
from depthkit.regions import discontinuity_step
from depthkit.samplegen import camera_rotation_xyz, default_intrinsics, render_object_room


def test_gravity_from_horizontal_and_vertical_normals():
    rot = camera_rotation_xyz(25.0, -15.0)
    down = rot @ np.array([0.0, 1.0, 0.0])
    world = np.array([[0, -1, 0]] * 50 + [[0, 0, -1]] * 30 + [[1, 0, 0]] * 20, float)  # floor, two walls
    rng = np.random.default_rng(0)
    normals = world @ rot.T + rng.normal(0, 0.02, (100, 3))
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    g, support = estimate_gravity(normals)
    assert np.degrees(np.arccos(g @ down)) < 2.0 and support == 100


def test_single_plane_keeps_the_prior_component():
    g, _ = estimate_gravity(np.tile([[0.0, 0.0, -1.0]], (10, 1)))  # one wall facing the camera
    assert np.allclose(g, [0, 1, 0], atol=1e-6)


def test_pixel_normals_of_a_plane_and_its_edges():
    k = default_intrinsics(80, 60)
    depth = np.full((60, 80), 2.0)
    depth[:, 60:] = 4.0                               # a step: normals there are not measured
    n, valid = pixel_normals(backproject(depth, k), discontinuity_step(k.fx))
    assert np.allclose(n[valid & (np.arange(80) < 50)], [0, 0, -1], atol=1e-6)
    assert not valid[:, 57:63].any()


def test_layout_of_the_synthetic_room():
    k = default_intrinsics(160, 120)
    room = render_object_room(k, 18.0)
    points = backproject(np.maximum(room["depth"], 1e-3), k)
    normals, valid = pixel_normals(points, discontinuity_step(k.fx))
    layout = find_layout(points, normals, valid, 300, OBJECT_DEFAULTS)
    names = sorted(p.name for p in layout.planes)
    assert names == ["floor", "wall", "wall"], layout.info
    assert abs(layout.info["floor_height_m"] - 1.3) < 0.05
    assert find_layout(points, normals, valid, 5, OBJECT_DEFAULTS).down is None


def test_beyond_a_wall_counts_only_through_its_extent():
    from depthkit.gravity import Plane, _beyond, _lateral_span

    down = np.array([0.0, 1.0, 0.0])
    wall = Plane("wall", np.array([0.0, 0.0, -1.0]), np.array([0.0, 0.0, 3.0]))  # facing the camera, 3 m ahead
    on = np.stack([np.linspace(-1.0, 0.5, 50), np.zeros(50), np.full(50, 3.0)], 1)  # it spans x -1 .. 0.5 m
    beside = np.array([[1.5, 0.0, 5.0], [2.0, 0.3, 6.0]])      # beyond its end: seen past it
    through = np.array([[-0.5, 0.0, 5.0]])                     # seen through it: an opening
    points = np.vstack([on, beside, through])
    span = _lateral_span(on, wall.normal, down)
    assert _beyond(points, wall, OBJECT_DEFAULTS) * len(points) == 3
    assert _beyond(points, wall, OBJECT_DEFAULTS, span, down) * len(points) == 1
    assert _beyond(points, wall, OBJECT_DEFAULTS, span, down, within=1.0) == 0.0  # the opening is 2 m deep
