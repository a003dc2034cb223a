"""deform.smd: per-object ARAP onto the samples, guarded components, options and awkward input."""
from __future__ import annotations

import numpy as np
import pytest
from smd_scene import CHAIN, H, W, run, scene

from depthkit.deformation import collapsed
from depthkit.errors import DataError, UsageError

SMD = lambda **p: (("project", "pinhole", {}), ("triangulate", "grid", {}), ("deform", "smd", p),  # noqa: E731
                   ("rasterize", "raycast", {}))


def mae(frame, depth, mask=None):
    m = np.ones(depth.shape, bool) if mask is None else mask
    return float(np.abs(frame.depth - depth)[m].mean())


def check_meshes(frame):
    for oid, mesh in frame.meshes_deformed.items():
        ref = frame.meshes[oid]
        assert len(mesh.vertices) == len(ref.vertices)
        assert np.array_equal(np.asarray(mesh.triangles), np.asarray(ref.triangles))
        assert not collapsed(np.asarray(ref.vertices), np.asarray(mesh.vertices)).any()
    assert np.all(np.isfinite(frame.depth)) and np.all(frame.depth > 0)


def test_misplaced_scene_is_corrected_and_samples_are_met():
    frame, depth, _ = scene(scale=1.08)
    before = float(np.abs(frame.depth_pred - depth).mean())
    run(frame, *CHAIN)
    check_meshes(frame)
    assert mae(frame, depth) < 0.3 * before
    v, u = np.nonzero(frame.sparse > 0)
    inner = (u > 0) & (u < W - 1) & (v > 0) & (v < H - 1)
    assert np.abs(frame.depth[v, u] - depth[v, u])[inner].max() < 0.02
    assert frame.log["deform"]["collapsed_vertices"] == 0


def test_objects_without_samples_are_identical_copies():
    _, depth, labels = scene()
    pix = [(u, v) for v in range(0, H, 3) for u in range(0, W, 3) if labels[v, u] != 2]
    frame, _, _ = scene(sample_pixels=pix)
    run(frame, *CHAIN)
    a, b = frame.meshes[2], frame.meshes_deformed[2]
    assert a is not b
    assert np.array_equal(np.asarray(a.vertices), np.asarray(b.vertices))
    assert np.array_equal(np.asarray(a.vertex_colors), np.asarray(b.vertex_colors))
    assert frame.log["deform"]["meshes_unchanged"] == 1
    ring = labels == 2
    # the default corrects the depth of the ring (sampleless: field); the paper's keep leaves the prediction
    assert frame.log["rasterize"]["kept_vertices_corrected"] > 0
    paper, _, _ = scene(sample_pixels=pix)
    run(paper, *SMD(sampleless="keep"))
    hit = ring & (paper.object_ids == 2)
    assert hit.any() and np.allclose(paper.depth[hit], paper.depth_pred[hit], atol=1e-4)


def test_anchorless_component_of_an_object_is_kept():
    _, depth, labels = scene()
    lab = labels.copy()
    lab[22:28, 30:38] = 1  # a second, disconnected piece of object 1, without samples
    pix = [(u, v) for v in range(8, 20, 3) for u in range(6, 18, 3)]
    frame, _, _ = scene(sample_pixels=pix, labels=lab)
    run(frame, *CHAIN)
    check_meshes(frame)
    mp = frame.aux["mesh_pixels"][1]
    piece = (mp // W >= 22)
    before = np.asarray(frame.meshes[1].vertices)[piece]
    after = np.asarray(frame.meshes_deformed[1].vertices)[piece]
    assert np.array_equal(before, after)
    assert frame.log["deform"]["components_without_anchor"] >= 1


def test_alignment_corrects_scale_that_arap_keeps():
    _, depth, labels = scene()
    pix = [(u, v) for v in range(8, 20, 4) for u in range(6, 18, 4)]  # samples only on the box
    box = labels == 1
    errs = {}
    for align in ("none", "scale", "scale_offset"):
        frame, _, _ = scene(scale=1.1, sample_pixels=pix)
        run(frame, *SMD(align=align))
        check_meshes(frame)
        errs[align] = mae(frame, depth, box)
    assert errs["scale"] < 1e-3 and errs["scale_offset"] < 1e-3
    assert errs["none"] < 0.03


@pytest.mark.parametrize("mode, gain", [("field", 0.5), ("gmd", 0.85)])
def test_sampleless_objects_can_take_the_surrounding_correction(mode, gain):
    # GMD propagates absolute displacements, so the nearer ring gets only part of its correction
    _, depth, labels = scene()
    pix = [(u, v) for v in range(0, H, 3) for u in range(0, W, 3) if labels[v, u] != 2]
    ring = labels == 2
    keep, _, _ = scene(scale=1.08, sample_pixels=pix)
    run(keep, *SMD(sampleless="keep"))
    frame, _, _ = scene(scale=1.08, sample_pixels=pix)
    run(frame, *SMD(sampleless=mode))
    assert mae(frame, depth, ring) < gain * mae(keep, depth, ring)
    # the sample-less mesh itself stays an identical copy: only the depth map takes the correction
    assert np.array_equal(np.asarray(frame.meshes_deformed[2].vertices), np.asarray(frame.meshes[2].vertices))
    assert frame.log["deform"]["meshes_unchanged"] == 1
    assert frame.log["rasterize"]["kept_vertices_corrected"] > 0


def test_on_rays_keeps_vertices_on_their_pixel_rays():
    frame, depth, _ = scene(scale=1.08)
    run(frame, *SMD(on_rays=True))
    for oid, mesh in frame.meshes_deformed.items():
        a, b = np.asarray(frame.meshes[oid].vertices), np.asarray(mesh.vertices)
        assert np.abs(np.cross(a / a[:, 2:], b / b[:, 2:])).max() < 1e-9
    assert mae(frame, depth) < 0.3 * float(np.abs(frame.depth_pred - depth).mean())


def test_smoothed_energy_runs_and_bad_params_are_usage_errors():
    frame, depth, _ = scene(scale=1.05)
    run(frame, *SMD(energy="smoothed", iterations=3))
    check_meshes(frame)
    from depthkit.registry import get

    for bad in ({"energy": "elastic"}, {"iterations": 0}, {"align": "yes"}, {"sampleless": "nearest"}):
        with pytest.raises(UsageError):
            get("deform", "smd")(**bad)


def test_sampleless_field_needs_a_prediction():
    frame, _, _ = scene()
    run(frame, ("project", "pinhole", {}), ("triangulate", "grid", {}))
    frame.depth_pred = None
    with pytest.raises(DataError, match="depth_pred"):
        run(frame, ("deform", "smd", {"sampleless": "field"}))


# ---- awkward input: every case ends in a valid depth map, never a collapsed mesh ------------------
def _labels_all_zero(lab):
    return np.zeros_like(lab)


def _one_pixel_objects(lab):
    lab = lab.copy()
    lab[2, 2], lab[27, 37], lab[15, 20] = 5, 6, 7
    return lab


def _holes(lab):
    lab = lab.copy()
    lab[10:13, 9:12] = 0
    return lab


CASES = {
    "empty masks, background none": dict(labels=_labels_all_zero, project={"background": "none"}),
    "no object labels": dict(labels=_labels_all_zero),
    "one-pixel objects": dict(labels=_one_pixel_objects),
    "masks with holes": dict(labels=_holes),
    "all samples in one object": dict(samples=[(u, v) for v in range(8, 20, 2) for u in range(6, 18, 2)]),
    "one sample": dict(samples=[(10, 10)]),
    "samples on one-pixel objects": dict(labels=_one_pixel_objects, samples=[(2, 2), (37, 27), (20, 15)]),
    "samples on invalid prediction": dict(invalid=True),
}


@pytest.mark.parametrize("case", list(CASES))
def test_awkward_input_gives_a_valid_depth_map(case):
    spec = CASES[case]
    _, _, lab0 = scene()
    lab = spec.get("labels", lambda x: x)(lab0)
    frame, depth, _ = scene(sample_pixels=spec.get("samples"), labels=lab)
    if spec.get("invalid"):
        pred = frame.depth_pred.copy()
        v, u = np.nonzero(frame.sparse > 0)
        pred[v[:10], u[:10]] = 0.0
        frame.set_depth_pred(pred)
    stages = list(CHAIN)
    stages[0] = ("project", "pinhole", spec.get("project", {}))
    run(frame, *stages)
    for oid, mesh in frame.meshes_deformed.items():
        assert not collapsed(np.asarray(frame.meshes[oid].vertices), np.asarray(mesh.vertices)).any()
    assert frame.depth.shape == (H, W) and np.all(np.isfinite(frame.depth))
    valid = frame.depth_pred > 0
    assert np.all(frame.depth[valid] > 0)
    assert np.abs(frame.depth - depth)[valid].mean() <= np.abs(frame.depth_pred - depth)[valid].mean() + 1e-6


def test_zero_samples_fail_with_one_line_or_leave_the_prediction():
    from depthkit.camera import Intrinsics
    from depthkit.frame import Frame

    with pytest.raises(DataError, match="sparse: no depth samples"):
        Frame(rgb=np.zeros((4, 4, 3), np.uint8), sparse=np.zeros((4, 4)), intrinsics=Intrinsics(4, 4, 2, 2, 4, 4))
    frame, _, _ = scene()
    frame.sparse[:] = 0.0  # emptied after construction: nothing to correct
    run(frame, *CHAIN)
    assert frame.log["deform"]["meshes_unchanged"] == len(frame.meshes)
    hit = frame.object_ids >= 0
    assert np.allclose(frame.depth[hit], frame.depth_pred[hit], atol=1e-4)


def test_per_object_plys_read_back_with_vertex_counts_and_colours(tmp_path):
    import open3d as o3d

    from depthkit.io.outputs import write_outputs

    frame, _, _ = scene(scale=1.08)
    run(frame, *CHAIN)
    frame.label_names = {1: "box", 2: "ring"}
    write_outputs(frame, tmp_path / "out")
    for sub, meshes in (("objects", frame.meshes_deformed), ("objects_original", frame.meshes)):
        for oid, mesh in meshes.items():
            name = {0: "object_0.ply", 1: "object_1_box.ply", 2: "object_2_ring.ply"}[oid]
            back = o3d.io.read_triangle_mesh(str(tmp_path / "out" / sub / name))
            assert len(back.vertices) == len(mesh.vertices) and len(back.triangles) == len(mesh.triangles)
            assert np.allclose(np.asarray(back.vertex_colors), np.asarray(mesh.vertex_colors), atol=1 / 255 + 1e-6)
            assert np.allclose(np.asarray(back.vertices), np.asarray(mesh.vertices), atol=1e-5)
    scene_mesh = o3d.io.read_triangle_mesh(str(tmp_path / "out" / "scene.ply"))
    assert len(scene_mesh.vertices) == sum(len(m.vertices) for m in frame.meshes_deformed.values())


@pytest.mark.data
@pytest.mark.slow
def test_real_nyu_frame_misplaced_is_corrected_and_linear_is_not_worsened(nyu_dir):
    from scipy import ndimage

    from depthkit.datasets import open_dataset
    from depthkit.metrics import compute_metrics
    from depthkit.segmentation import split_components

    sample = open_dataset(nyu_dir, protocol="auto", limit=1)[0]
    labels, _ = split_components(sample.gt_labels)
    rng = np.random.default_rng(0)
    v, u = np.mgrid[0:sample.gt.shape[0], 0:sample.gt.shape[1]]
    a, b = rng.uniform(0, 2 * np.pi, 2)
    misplaced = ndimage.gaussian_filter(sample.gt, 3) * (1 + 0.06 * np.sin(u / 50 + a) * np.cos(v / 40 + b))
    for pred, max_ratio in (("misplaced", 0.7), ("linear", 1.01)):
        frame = sample.to_frame(samples=200, seed=0)
        frame.set_labels(labels)
        if pred == "linear":
            run(frame, ("predict", "linear", {}))
        else:
            frame.set_depth_pred(misplaced.astype(np.float32))
        run(frame, *CHAIN)
        check_meshes(frame)
        before = compute_metrics(frame.depth_pred, frame.gt)["mae"]
        after = compute_metrics(frame.depth, frame.gt)["mae"]
        assert after <= max_ratio * before, (pred, before, after)
        assert frame.log["deform"]["components_failed"] == 0


def test_duplicate_samples_at_one_pixel_are_averaged():
    from depthkit.io.points import points_to_sparse

    frame, depth, _ = scene(scale=1.05)
    pts = [(u, v, depth[v, u]) for v in range(2, H - 2, 5) for u in range(2, W - 2, 5)]
    pts += [(12, 12, 1.0), (12, 12, 2 * float(depth[12, 12]) - 1.0)]  # the same pixel twice: their mean counts
    frame.sparse = points_to_sparse(np.array(pts), (H, W))
    run(frame, *CHAIN)
    check_meshes(frame)
    assert frame.depth[12, 12] == pytest.approx(depth[12, 12], abs=1e-4)


def test_auto_start_gives_an_object_misplaced_on_its_own_its_own_correction():
    _, depth, labels = scene()
    pix = [(u, v) for v in range(1, H, 3) for u in range(1, W, 3)]
    errs = {}
    for align in ("auto", "field"):
        frame, _, _ = scene(scale=1.0, sample_pixels=pix)
        pred = depth * np.where(labels == 1, 1.1, 1.0)  # only the box is misplaced
        frame.set_depth_pred(pred.astype(np.float32))
        run(frame, *SMD(align=align))
        check_meshes(frame)
        errs[align] = mae(frame, depth, labels == 1)
        if align == "auto":
            assert frame.log["deform"]["starts"]["own_field"] >= 1
            assert mae(frame, depth, labels == 0) < 1e-3  # the background is not pulled by the box
    assert errs["auto"] < 0.01 and errs["auto"] <= errs["field"]


def test_coarse_lattice_anchors_off_lattice_samples_by_snapping():
    frame, depth, _ = scene(scale=1.08)
    run(frame, ("project", "pinhole", {}), ("triangulate", "grid", {"step": 2}), ("deform", "smd", {"snap_radius": 0}))
    no_snap = frame.log["deform"]["anchors"]
    frame2, _, _ = scene(scale=1.08)
    run(frame2, *CHAIN)
    assert frame2.log["deform"]["anchors"] > no_snap
    assert mae(frame2, depth) < 0.3 * float(np.abs(frame2.depth_pred - depth).mean())


def test_coarse_to_fine_arap_changes_the_depth_only_slightly():
    frames = {}
    for coarse in (0.0, 1.0):  # 1.0 x the 5.5 px sample spacing: a 4-px coarse lattice on this small scene
        frame, depth, _ = scene(scale=1.0)
        v, u = np.mgrid[0:H, 0:W]
        frame.set_depth_pred((depth * (1.06 + 0.04 * np.sin(u / 6.0) * np.cos(v / 5.0))).astype(np.float32))
        run(frame, *SMD(coarse=coarse, align="none"))
        check_meshes(frame)
        frames[coarse] = frame
    assert frames[1.0].log["deform"]["components_coarse"] >= 1 and frames[0.0].log["deform"]["components_coarse"] == 0
    full, coarse = mae(frames[0.0], depth), mae(frames[1.0], depth)
    assert coarse < 1.25 * full + 1e-3
    assert coarse < 0.5 * float(np.abs(frames[1.0].depth_pred - depth).mean())
