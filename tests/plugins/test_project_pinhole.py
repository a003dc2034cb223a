"""project.pinhole: per-object clouds in pixel order, Open3D-consistent back-projection, anchors."""
from __future__ import annotations

import numpy as np
import pytest
from smd_scene import H, K, W, run, scene


def test_clouds_keep_pixel_order_and_match_open3d_backprojection():
    import open3d as o3d

    frame, _, labels = scene()
    run(frame, ("project", "pinhole", {}))
    assert set(frame.clouds) == {0, 1, 2}
    ref = o3d.geometry.PointCloud.create_from_depth_image(
        o3d.geometry.Image(frame.depth_pred), K.to_open3d(), depth_scale=1.0, depth_trunc=1e6,
        project_valid_depth_only=False)
    ref_pts = np.asarray(ref.points)  # H·W points in row-major order (depth_scale=1.0: metres stay metres)
    total = 0
    for oid, cloud in frame.clouds.items():
        pix = frame.aux["cloud_pixels"][oid]
        assert np.all(labels.ravel()[pix] == oid)
        assert np.allclose(np.asarray(cloud.points), ref_pts[pix], atol=1e-6)
        assert np.allclose(np.asarray(cloud.colors), frame.rgb.reshape(-1, 3)[pix] / 255.0)
        total += len(pix)
    assert total == H * W
    assert np.array_equal(frame.aux["object_map"], labels)


def test_anchors_are_the_samples_on_each_object():
    frame, _, labels = scene()
    run(frame, ("project", "pinhole", {}))
    sv, su = np.nonzero(frame.sparse > 0)
    for oid, (idx, z) in frame.aux["anchors"].items():
        pix = frame.aux["cloud_pixels"][oid][idx]
        assert np.all(labels.ravel()[pix] == oid)
        assert np.allclose(z, frame.sparse.ravel()[pix])
    assert frame.log["project"]["samples_assigned"] == su.size


def test_background_none_and_invalid_prediction_give_no_points():
    frame, _, labels = scene()
    pred = frame.depth_pred.copy()
    pred[10, 10] = 0.0  # a box pixel without prediction
    frame.set_depth_pred(pred)
    frame.sparse[10, 10] = 1.6  # a sample there has no point to anchor
    run(frame, ("project", "pinhole", {"background": "none"}))
    assert set(frame.clouds) == {1, 2}
    assert 10 * W + 10 not in frame.aux["cloud_pixels"][1]
    assert len(frame.clouds[1].points) == int((labels == 1).sum()) - 1
    assert frame.log["project"]["samples_without_point"] >= 1
    assert frame.aux["object_map"][10, 10] == -1


def test_without_labels_the_frame_is_one_object_and_bad_params_fail():
    from depthkit.errors import UsageError
    from depthkit.registry import get

    frame, _, _ = scene()
    frame.labels = None
    run(frame, ("project", "pinhole", {"background": "none"}))
    assert list(frame.clouds) == [0] and len(frame.clouds[0].points) == H * W
    with pytest.raises(UsageError, match="background"):
        get("project", "pinhole")(background="sky")
