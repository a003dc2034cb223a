import numpy as np

from depthkit.camera import Intrinsics, backproject
from depthkit.regions import E_JUMP, E_LEN, RegionGraph, discontinuity_step, plane_from_moments


def _graph(labels, depth, rgb=None, jump=0.05, colour_of=None):
    h, w = labels.shape
    k = Intrinsics(100.0, 100.0, w / 2, h / 2, w, h)
    lab = np.zeros((h, w, 3), np.float32)
    lab[..., 0] = (labels if colour_of is None else colour_of) * 10.0
    return RegionGraph.build(labels, lab, backproject(depth, k), np.ones((h, w), bool), jump, rgb)


def test_merged_statistics_equal_a_fresh_build():
    rng = np.random.default_rng(0)
    labels = np.repeat(np.repeat(np.arange(1, 7).reshape(2, 3), 10, 0), 10, 1)
    depth = 2.0 + rng.random(labels.shape)
    g = _graph(labels, depth)
    g.merge(2, 3)
    g.merge(5, 2)
    merged = np.where(np.isin(labels, [2, 3, 5]), 2, labels)
    fresh = _graph(merged, depth, colour_of=labels)
    for r in (1, 2, 4, 6):
        assert np.isclose(g.n[r], fresh.n[r]) and np.allclose(g.s2[r], fresh.s2[r])
        assert np.allclose(g.colour[r], fresh.colour[r])
    assert set(g.edges[2]) == set(fresh.edges[2])
    for b in g.edges[2]:
        assert np.allclose(g.edges[2][b], fresh.edges[2][b])
    assert g.label_image(labels).tolist() == merged.tolist()


def test_discontinuity_step_and_jump_counts():
    assert np.isclose(discontinuity_step(100.0, 45.0), 0.01)
    labels = np.ones((4, 8), np.int32)
    labels[:, 4:] = 2
    depth = np.where(labels == 1, 2.0, 3.0)          # a 50% step: an occlusion edge
    g = _graph(labels, depth)
    e = g.edges[1][2]
    assert e[E_LEN] == 4 and e[E_JUMP] == 4


def test_planes_face_the_camera():
    pts = np.array([[x, y, 3.0] for x in (-1, 0, 1) for y in (-1, 0, 1)], float)
    n, mu, res = plane_from_moments(np.array(9.0), pts.sum(0), pts.T @ pts)
    assert np.allclose(n, [0, 0, -1]) and np.allclose(mu, [0, 0, 3]) and res < 1e-9


def test_greedy_merging_stops_at_the_limit_and_the_count():
    labels = np.repeat(np.arange(1, 5)[None], 5, 0).repeat(5, 1)
    g = _graph(labels, np.full(labels.shape, 2.0))
    def cost(graph, a, b):
        return graph.colour_distance(a, b) / 15.0  # neighbours differ by 10 L units

    assert g.merge_greedy(cost, limit=1.0, max_merges=2) == 2 and len(g.regions()) == 2
    g2 = _graph(labels, np.full(labels.shape, 2.0))
    assert g2.merge_greedy(lambda graph, a, b: graph.colour_distance(a, b) / 5.0) == 0


def test_shading_keeps_the_normalised_colour():
    labels = np.ones((4, 8), np.int32)
    labels[:, 4:] = 2
    rgb = np.zeros((4, 8, 3))
    rgb[:, :4] = (200, 60, 40)
    rgb[:, 4:] = (100, 30, 20)                       # the same red, half as bright
    g = _graph(labels, np.full((4, 8), 2.0), rgb)
    assert g.chroma_distance(1, 2) < 1e-9
