"""segment_objects on synthetic rooms (depthkit.samplegen.render_object_room) with known objects and names."""
from __future__ import annotations

import numpy as np
import pytest

from depthkit.objects import criteria_from, segment_objects
from depthkit.samplegen import default_intrinsics, render_object_room
from depthkit.sampling import sample_sparse

K = default_intrinsics(240, 180)


def _frame(pitch: float = 18.0, roll: float = 0.0, wall_distance: float = 4.0, samples: int = 300):
    room = render_object_room(K, pitch, roll, wall_distance)
    return room, sample_sparse(room["depth"], samples, seed=0)


def _match(labels: np.ndarray, truth: np.ndarray) -> dict[int, tuple[int, float]]:
    """{true id: (segment id with the best IoU, that IoU)}."""
    out = {}
    for t in np.unique(truth[truth > 0]):
        m = truth == t
        best = (0, 0.0)
        for s in np.unique(labels[m]):
            seg = labels == s
            iou = np.count_nonzero(seg & m) / np.count_nonzero(seg | m)
            best = max(best, (int(s), iou), key=lambda x: x[1])
        out[int(t)] = best
    return out


@pytest.fixture(scope="module")
def room_result():
    room, sparse = _frame()
    return room, segment_objects(room["rgb"], sparse, K)


def test_synthetic_room_gives_exactly_its_objects_with_names(room_result) -> None:
    room, res = room_result
    truth = room["labels"]
    assert set(np.unique(truth)) == {1, 2, 3, 4, 5}  # floor, two walls, two boxes, all in view
    match = _match(res.labels, truth)
    assert int(res.labels.max()) == 5 == len({s for s, _ in match.values()})  # one segment per object
    expected = {"floor": "floor", "wall": "wall", "box": "object"}
    for t, (s, iou) in match.items():
        assert iou > 0.9, (t, iou)
        assert res.names[s] == expected[room["names"][t]]
    assert sorted(res.names.values()) == ["floor", "object", "object", "wall", "wall"]
    angle = np.degrees(np.arccos(np.clip(res.gravity @ room["down"], -1, 1)))
    assert angle < 2.0
    assert res.info["depth"] == "guided"


def test_tilted_and_rolled_camera_still_finds_the_floor() -> None:
    room, sparse = _frame(pitch=35.0, roll=20.0)
    res = segment_objects(room["rgb"], sparse, K)
    assert np.degrees(np.arccos(np.clip(res.gravity @ room["down"], -1, 1))) < 3.0
    assert res.info["tilt_deg"] > 30
    floor = np.isin(res.labels, [i for i, n in res.names.items() if n == "floor"])
    truth = room["labels"] == 1
    assert np.count_nonzero(floor & truth) > 0.9 * truth.sum()
    assert np.count_nonzero(floor & ~truth) < 0.05 * floor.sum()


def test_no_floor_in_view_names_none() -> None:
    room, sparse = _frame(pitch=0.0, wall_distance=2.0)  # level, close to the wall: floor out of view
    assert not np.any(room["labels"] == 1)
    res = segment_objects(room["rgb"], sparse, K)
    assert "floor" not in res.names.values()
    wall = [s for s, n in res.names.items() if n == "wall"]
    assert len(wall) == 1 and np.mean(res.labels[room["labels"] == 2] == wall[0]) > 0.95
    box = _match(res.labels, room["labels"])[5]
    assert box[1] > 0.8 and res.names[box[0]] == "object"  # the box top is no floor: it has the box below it


def test_a_cupboard_front_before_a_wall_is_no_wall() -> None:
    room = render_object_room(K, 18.0, extras=("cupboard",))  # as white as the wall, 0.5 m before it
    res = segment_objects(room["rgb"], sample_sparse(room["depth"], 300, seed=0), K)
    match = _match(res.labels, room["labels"])
    seg, iou = match[6]
    assert iou > 0.8 and res.names[seg] == "object"
    assert res.names[match[2][0]] == "wall" and match[2][1] > 0.9
    names = list(res.names.values())
    assert names.count("wall") == 2 and names.count("floor") == 1, res.names  # the back and the side wall
    on_cupboard = [s for s in res.names if np.mean(room["labels"][res.labels == s] == 6) > 0.5]
    assert all(res.names[s] == "object" for s in on_cupboard)  # its side's top (2 samples) may be a piece of its own


def test_a_wall_that_ends_is_still_a_wall() -> None:
    room = render_object_room(K, 18.0, extras=("alcove",))  # the room continues 2 m deeper beyond the back wall
    res = segment_objects(room["rgb"], sample_sparse(room["depth"], 300, seed=0), K)
    match = _match(res.labels, room["labels"])
    for t in (2, 3, 7):
        seg, iou = match[t]
        assert iou > 0.9 and res.names[seg] == "wall", (t, iou, res.names[seg])


def test_samples_outvote_an_askew_prediction(room_result) -> None:
    room, _ = room_result
    sparse = sample_sparse(room["depth"], 300, seed=0)
    pred = room["depth"].astype(np.float64)
    u = np.arange(pred.shape[1])[None, :].repeat(pred.shape[0], 0)
    bend = (room["labels"] == 2) & (u > 0.55 * pred.shape[1])
    pred[bend] *= 1.0 + 0.004 * (u[bend] - 0.55 * pred.shape[1])  # the back wall's right part predicted askew
    res = segment_objects(room["rgb"], sparse, K, depth=pred)
    back = _match(res.labels, room["labels"])[2][0]
    assert res.names[back] == "wall" and np.mean(res.labels[bend] == back) > 0.95  # one wall, as its samples say
    assert sorted(res.names.values()) == ["floor", "object", "object", "wall", "wall"]
    split = segment_objects(room["rgb"], sparse, K, depth=pred, criteria=criteria_from(structure_vote=1.0 + 1e-9))
    assert len(split.names) > len(res.names)  # without the vote the askew part is a wall of its own


def test_depth_prediction_is_used_when_given(room_result) -> None:
    room, _ = room_result
    sparse = sample_sparse(room["depth"], 300, seed=1)
    res = segment_objects(room["rgb"], sparse, K, depth=room["depth"])
    assert res.info["depth"] == "given"
    assert sorted(res.names.values()) == ["floor", "object", "object", "wall", "wall"]


def test_one_object_frame() -> None:
    h, w = 120, 160
    k = default_intrinsics(w, h)
    rng = np.random.default_rng(0)
    rgb = np.clip(150 + rng.normal(0, 2, (h, w, 3)), 0, 255).astype(np.uint8)
    depth = np.full((h, w), 2.5, np.float32)  # one flat wall facing the camera
    res = segment_objects(rgb, sample_sparse(depth, 100, seed=0), k)
    assert res.labels.min() == 1 and res.labels.max() == 1
    assert list(res.names.values()) in (["wall"], ["object"])


def test_all_samples_in_one_object() -> None:
    room, sparse = _frame()
    only_box = np.where(room["labels"] == 4, sparse, 0).astype(np.float32)
    res = segment_objects(room["rgb"], only_box, K)
    assert res.labels.shape == room["labels"].shape and res.labels.min() >= 1
    assert set(res.names) == set(np.unique(res.labels).tolist())
    # gravity comes from the box's own faces; the floor and walls hold no sample, so nothing is named
    assert np.degrees(np.arccos(np.clip(res.gravity @ room["down"], -1, 1))) < 5.0
    assert set(res.names.values()) == {"object"}
    assert _match(res.labels, room["labels"])[4][1] > 0.8


def test_too_few_samples_fall_back_to_unnamed_objects() -> None:
    room, _ = _frame()
    sparse = sample_sparse(room["depth"], 5, seed=0)
    res = segment_objects(room["rgb"], sparse, K)
    assert res.gravity is None and set(res.names.values()) == {"object"}
    assert any("too few to estimate gravity" in n for n in res.info["notes"])


def test_segment_cap_merges_down_with_a_note() -> None:
    room, sparse = _frame()
    res = segment_objects(room["rgb"], sparse, K, criteria=criteria_from(max_segments=3, min_area=0.0))
    assert res.labels.max() == 3 and len(res.names) == 3
    assert any("exceed the cap of 3" in n for n in res.info["notes"])


def test_unknown_criteria_are_refused() -> None:
    with pytest.raises(TypeError, match="nonsense"):
        criteria_from(nonsense=1)


@pytest.mark.slow
def test_nyu_objects_pipeline_on_a_real_frame(nyu_dir, samples_dir) -> None:
    from depthkit.datasets import open_dataset
    from depthkit.metrics import compute_metrics
    from depthkit.pipeline import Pipeline

    item = next(s for s in open_dataset(nyu_dir) if s.name == "0015")  # a corridor: floor, walls, ceiling
    frame = item.to_frame(samples=200, seed=0)
    Pipeline.from_file(samples_dir / "nyu-objects.yaml").run(frame)
    assert {"floor", "wall", "ceiling"} <= set(frame.label_names.values())
    assert set(frame.meshes_deformed) <= set(np.unique(frame.labels).tolist()) | {0}
    base = item.to_frame(samples=200, seed=0)
    Pipeline.from_file(samples_dir / "nyu.yaml").run(base)
    mae, mae_base = (compute_metrics(f.result_depth(), f.gt)["mae"] for f in (frame, base))
    assert mae < 1.1 * mae_base


def test_shapes_lose_thin_strands_and_are_one_piece_each() -> None:
    from depthkit.objects import regularise_shapes

    lab = np.ones((30, 60), np.int32)
    lab[5:15, 5:20] = 2
    lab[5:15, 35:50] = 2
    lab[9, 20:35] = 2                                # a one-pixel neck joins two blobs of object 2
    lab[20:28, 10:12] = 3                            # a two-pixel-wide strand
    out, names = regularise_shapes(lab, {1: "wall", 2: "object", 3: "object"}, radius=1, min_px=20)
    assert out[9, 27] == out[0, 0]                   # the neck went to the wall around it
    assert out[10, 10] != out[10, 40] and names[int(out[10, 10])] == names[int(out[10, 40])] == "object"
    assert out[24, 10] == out[0, 0] and names[int(out[0, 0])] == "wall"
    assert sorted(names.values()) == ["object", "object", "wall"]


def test_a_ceiling_whose_samples_lie_off_its_level_is_renamed() -> None:
    from depthkit.gravity import Plane
    from depthkit.objects import OBJECT_DEFAULTS, level_names_from_samples

    ceiling = Plane("ceiling", np.array([0.0, 1.0, 0.0]), np.array([0.0, -1.2, 0.0]))  # 1.2 m above the camera
    labels = np.repeat(np.array([[1, 2, 3]], dtype=np.int32), 4, axis=0)  # three segments, one column each
    heights = {1: [-1.2, -1.2, -1.21, -0.6], 2: [-1.2, -0.6, 0.0, 0.5], 3: [0.0, 0.5, 0.5, 0.5]}
    pixels, points = [], []
    for sid, ys in heights.items():
        rows = range(len(ys)) if sid != 3 else range(2)  # segment 3 holds only 2 samples: not checked
        for r in rows:
            pixels.append(r * 3 + sid - 1)
            points.append([0.3, ys[r], 3.0])
    names = {1: "ceiling", 2: "ceiling", 3: "ceiling"}
    counts = level_names_from_samples(labels, names, [ceiling], np.array(points), np.array(pixels), OBJECT_DEFAULTS)
    assert counts == (1, 0) and names == {1: "ceiling", 2: "object", 3: "ceiling"}


def test_an_object_whose_samples_lie_on_a_level_takes_its_name() -> None:
    from depthkit.gravity import Plane
    from depthkit.objects import OBJECT_DEFAULTS, level_names_from_samples

    down = np.array([0.0, 1.0, 0.0])
    floor = Plane("floor", -down, np.array([0.0, 1.3, 0.0]))      # 1.3 m below the camera
    ceiling = Plane("ceiling", down, np.array([0.0, -1.2, 0.0]))  # 1.2 m above it
    wall = Plane("wall", np.array([0.0, 0.0, -1.0]), np.array([0.0, 0.0, 3.0]))
    labels = np.repeat(np.array([[1, 2, 3, 4, 5]], dtype=np.int32), 4, axis=0)  # five segments, one column each
    heights = {1: [-1.2, -1.2, -1.21, -0.6],  # 3 of 4 samples on the ceiling: ceiling
               2: [1.3, 1.31, 1.3],           # all on the floor: floor
               3: [-1.2, -1.2, 0.0, 0.5],     # half on the ceiling: stays an object
               4: [1.3, 1.3],                 # too few samples to decide: stays an object
               5: [0.0, 0.3, 0.6, 0.9]}       # on the wall plane (z = 3 m), which this pass does not name
    pixels, points = [], []
    for sid, ys in heights.items():
        for r, y in enumerate(ys):
            pixels.append(r * 5 + sid - 1)
            points.append([0.3, y, 3.0])
    names = {k: "object" for k in heights}
    counts = level_names_from_samples(labels, names, [floor, ceiling, wall], np.array(points), np.array(pixels),
                                      OBJECT_DEFAULTS)
    assert counts == (0, 2)
    assert names == {1: "ceiling", 2: "floor", 3: "object", 4: "object", 5: "object"}


def test_merge_named_makes_the_two_walls_one_object(room_result) -> None:
    room, res = room_result
    sparse = sample_sparse(room["depth"], 300, seed=0)
    merged = segment_objects(room["rgb"], sparse, K, criteria=criteria_from(merge_named=40.0))
    assert merged.info["merged_named"] == 1
    assert sorted(merged.names.values()) == ["floor", "object", "object", "wall"]
    walls = np.isin(room["labels"], [2, 3])
    wall = [s for s, n in merged.names.items() if n == "wall"][0]
    assert np.mean(merged.labels[walls] == wall) > 0.95  # the corner joined, one segment
    from skimage.measure import label as connected

    assert connected(merged.labels == wall, connectivity=1).max() == 1  # one piece: its lattice mesh is one piece
    for t in (1, 4, 5):  # floor and boxes unchanged
        assert _match(merged.labels, room["labels"])[t][1] > 0.9
    apart = segment_objects(room["rgb"], sparse, K, criteria=criteria_from(merge_named=1.0))
    assert sorted(apart.names.values()) == sorted(res.names.values())  # walls of different colours stay two


def test_merge_named_keeps_a_depth_step_apart() -> None:
    from depthkit.objects import merge_named_neighbours

    labels = np.repeat(np.array([[1] * 10 + [2] * 10], dtype=np.int32), 8, axis=0)
    lab = np.zeros((8, 20, 3))
    points = np.zeros((8, 20, 3))
    points[..., 2] = 2.0
    names = {1: "wall", 2: "wall"}
    out, out_names, n = merge_named_neighbours(labels, names, lab, points, np.zeros((8, 20), bool), 0.044, 10.0)
    assert n == 1 and out.max() == 1 and out_names == {1: "wall"}
    points[:, 10:, 2] = 3.0  # the second wall stands a metre behind: an occlusion edge, not a corner
    out, out_names, n = merge_named_neighbours(labels, names, lab, points, np.zeros((8, 20), bool), 0.044, 10.0)
    assert n == 0 and out.max() == 2
    out, out_names, n = merge_named_neighbours(labels, {1: "wall", 2: "object"}, lab, points * 0 + 2.0,
                                               np.zeros((8, 20), bool), 0.044, 10.0)
    assert n == 0 and out_names == {1: "wall", 2: "object"}


def test_a_segment_across_a_depth_step_is_cut_in_two() -> None:
    from depthkit.objects import split_discontinuous

    labels = np.ones((20, 40), np.int32)
    labels[:, 30:] = 2
    depth = np.full((20, 40), 2.0)
    depth[:, :30] += np.linspace(0.0, 0.4, 30)[None, :]  # a continuous slope: 0.7% of depth per pixel
    depth[:, 15:30] += 1.0                              # then a 1 m step inside segment 1
    out, names = split_discontinuous(labels, {1: "object", 2: "wall"}, depth, 0.044, min_px=20)
    assert out.max() == 3 and sorted(names.values()) == ["object", "object", "wall"]
    assert out[0, 0] == out[19, 14] != out[0, 15] == out[19, 29]  # the slope stays together, the step cuts
    assert names[int(out[0, 35])] == "wall"
    depth[:, 15:30] -= 1.0
    depth[3, 20] += 1.0  # a single stray pixel is too small to be a piece of its own
    out, names = split_discontinuous(labels, {1: "object", 2: "wall"}, depth, 0.044, min_px=20)
    assert out.max() == 2 and out[3, 20] == out[0, 0]


def test_an_unmeasured_region_joins_a_structure_only_when_it_faces_as_it_does() -> None:
    from depthkit.camera import backproject
    from depthkit.objects import OBJECT_DEFAULTS, _Costs
    from depthkit.regions import RegionGraph

    k = default_intrinsics(40, 30)
    points = backproject(np.full((30, 40), 3.0), k)          # region 2: a wall facing the camera
    points[:15, :, 1] = -1.2                                 # region 1 (top half): the ceiling plane y = -1.2 m
    points[:15, :, 2] = np.linspace(6.0, 3.0, 15)[:, None]
    labels = np.ones((30, 40), np.int32)
    labels[15:] = 2
    lab = np.full((30, 40, 3), 90.0)                         # both white
    samples = np.zeros((30, 40), bool)
    samples[2:12:3, 5:35:8] = True                           # the ceiling is measured, the wall is not
    graph = RegionGraph.build(labels, lab, points, samples, 0.05)
    down = np.array([0.0, 1.0, 0.0])
    costs = _Costs(graph, OBJECT_DEFAULTS, {1: "ceiling"}, down)
    assert not costs.oriented(1, 2) and costs.merge(graph, 1, 2) == np.inf
    assert costs.any(graph, 1, 2) >= 1.0                     # the size pass takes it last
    assert _Costs(graph, OBJECT_DEFAULTS, {1: "wall"}, down).oriented(1, 2)  # a vertical region may join a wall
    assert _Costs(graph, OBJECT_DEFAULTS, {1: "ceiling"}, None).oriented(1, 2)  # no gravity: no test
