"""load_frame: sizes checked before the work, --max-side shrinks every input consistently."""
from __future__ import annotations

import json

import numpy as np
import pytest

from depthkit.camera import backproject
from depthkit.errors import DataError
from depthkit.io.frames import load_frame
from depthkit.io.images import write_depth_png, write_png


def frame_files(tmp_path, w=40, h=30):
    v, u = np.mgrid[0:h, 0:w]
    gt = (2.0 + 0.02 * u).astype(np.float32)
    write_png(tmp_path / "rgb.png", np.full((h, w, 3), 90, np.uint8))
    write_depth_png(tmp_path / "gt.png", gt)
    write_png(tmp_path / "labels.png", np.where(u < w // 2, 1, 2).astype(np.uint16))
    pts = [(x, y, float(gt[y, x])) for y in range(1, h, 7) for x in range(1, w, 7)]
    (tmp_path / "s.csv").write_text("u,v,depth\n" + "".join(f"{a},{b},{d}\n" for a, b, d in pts))
    (tmp_path / "k.json").write_text(json.dumps({"fx": 30.0, "fy": 30.0, "cx": 19.5, "cy": 14.5, "width": w,
                                                 "height": h}))
    return {"rgb": tmp_path / "rgb.png", "sparse": tmp_path / "s.csv", "intrinsics": tmp_path / "k.json",
            "gt": tmp_path / "gt.png", "labels": tmp_path / "labels.png"}


def test_max_side_shrinks_every_input_consistently(tmp_path) -> None:
    f = load_frame(**frame_files(tmp_path), max_side=20)
    assert f.shape == (15, 20) and f.gt.shape == f.gt_labels.shape == f.sparse.shape == (15, 20)
    assert (f.intrinsics.width, f.intrinsics.height, f.intrinsics.fx) == (20, 15, 15.0)
    assert f.intrinsics.cx == pytest.approx(9.5)  # the optical axis stays at the image centre
    assert f.log["resized"] == {"from": [40, 30], "to": [20, 15]}
    full = load_frame(**frame_files(tmp_path))
    assert np.count_nonzero(f.sparse) == np.count_nonzero(full.sparse)  # 7-px spacing: no two samples merge
    # a sample keeps its 3-D point: back-projected at the new pixel it lands within half a (new) pixel
    v, u = np.nonzero(f.sparse)
    p = backproject(f.sparse[v, u], f.intrinsics, u, v)
    assert np.all(np.abs(p[:, 0] - (2 * u + 0.5 - 19.5) / 30 * f.sparse[v, u]) < 0.05)


def test_max_pixels_refuses_before_reading_the_rest(tmp_path) -> None:
    files = frame_files(tmp_path)
    files["sparse"].write_text("garbage")  # never read: the size check comes first
    with pytest.raises(DataError, match=r"40x30 is 0.0012 megapixels, above --max-pixels 1000 .*GB.*--max-side 36 "):
        load_frame(**files, max_pixels=1000)


def test_tiny_image_is_refused(tmp_path) -> None:
    write_png(tmp_path / "one.png", np.zeros((1, 1, 3), np.uint8))
    (tmp_path / "k.json").write_text(json.dumps({"fx": 1.0, "fy": 1.0, "cx": 0.5, "cy": 0.5, "width": 1, "height": 1}))
    with pytest.raises(DataError, match="at least 2x2"):
        load_frame(tmp_path / "one.png", tmp_path / "none.csv", tmp_path / "k.json")


def test_ground_truth_without_a_valid_pixel_is_refused(tmp_path) -> None:
    """An all-zero --gt ran and wrote metrics {} and no error.png, without a word."""
    files = frame_files(tmp_path)
    write_depth_png(files["gt"], np.zeros((30, 40), np.float32))
    with pytest.raises(DataError, match=r"gt\.png: holds no ground-truth depth \(every value is 0"):
        load_frame(**files)


def test_samples_and_ground_truth_at_different_scales_get_one_warning(tmp_path, caplog) -> None:
    import logging

    files = frame_files(tmp_path)
    sparse = np.zeros((30, 40), np.float32)
    sparse[1::7, 1::7] = (2.0 + 0.02 * np.arange(40, dtype=np.float32))[1::7]
    write_depth_png(tmp_path / "kitti.png", sparse, scale=256.0)  # a KITTI PNG (1/256 m) ...
    with caplog.at_level(logging.WARNING, logger="depthkit"):
        f = load_frame(**{**files, "sparse": tmp_path / "kitti.png"})  # ... read as millimetres
    lines = [r.getMessage() for r in caplog.records if r.levelno == logging.WARNING]
    assert len(lines) == 1 and "kitti.png vs" in lines[0] and "3.91×" in lines[0]
    assert "--sparse-scale kitti (256) would make them agree" in lines[0]
    assert f.log["scale_disagreement"] == pytest.approx(1000 / 256, rel=1e-3)
    caplog.clear()
    with caplog.at_level(logging.WARNING, logger="depthkit"):
        right = load_frame(**{**files, "sparse": tmp_path / "kitti.png"}, sparse_scale="kitti")
        load_frame(**files)  # CSV metres against the mm PNG: they agree
    assert not caplog.records and "scale_disagreement" not in right.log
