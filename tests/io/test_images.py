from __future__ import annotations

import cv2
import numpy as np
import pytest

from depthkit.errors import DataError, UsageError
from depthkit.io.images import (
    colorize_depth,
    parse_scale,
    read_depth,
    read_labels,
    read_rgb,
    write_depth_png,
    write_png,
)


def test_depth_png_scales_round_trip(tmp_path) -> None:
    depth = np.array([[0.0, 1.234], [2.5, 10.0]], np.float32)
    for scale, name in ((1000.0, "nyu"), (5000.0, "tum"), (256.0, "kitti")):
        path = tmp_path / f"d_{name}.png"
        write_depth_png(path, depth, scale)
        raw = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
        assert raw.dtype == np.uint16 and raw[0, 1] == round(1.234 * scale)
        assert np.allclose(read_depth(path, name), depth, atol=0.5 / scale + 1e-6)


def test_npy_depth_and_checks(tmp_path) -> None:
    path = tmp_path / "d.npy"
    np.save(path, np.ones((3, 4), np.float64) * 2)
    assert read_depth(path).dtype == np.float32
    np.save(path, np.ones((3, 4, 2)))
    with pytest.raises(DataError, match="H×W"):
        read_depth(path)
    with pytest.raises(UsageError, match="--gt-scale: expected a depth scale: a positive number"):  # a setting: exit 2
        parse_scale("furlongs", option="--gt-scale")


def test_rgb_png_and_jpeg(tmp_path) -> None:
    rgb = np.zeros((8, 9, 3), np.uint8)
    rgb[..., 0] = 250  # red
    write_png(tmp_path / "a.png", rgb)
    assert np.array_equal(read_rgb(tmp_path / "a.png"), rgb)
    cv2.imwrite(str(tmp_path / "a.jpg"), rgb[..., ::-1])
    back = read_rgb(tmp_path / "a.jpg")
    assert back.shape == (8, 9, 3) and back[..., 0].mean() > 200 and back[..., 2].mean() < 40


def test_labels(tmp_path) -> None:
    lab = np.array([[0, 1], [13, 2]], np.uint16)
    cv2.imwrite(str(tmp_path / "l.png"), lab)
    out = read_labels(tmp_path / "l.png")
    assert out.dtype == np.int32 and out.tolist() == [[0, 1], [13, 2]]
    cv2.imwrite(str(tmp_path / "c.png"), np.zeros((2, 2, 3), np.uint8))
    with pytest.raises(DataError, match="single-channel"):
        read_labels(tmp_path / "c.png")


def test_colour_map_invalid_black() -> None:
    d = np.array([[0.0, 1.0], [2.0, 3.0]])
    img = colorize_depth(d)
    assert img.shape == (2, 2, 3) and img.dtype == np.uint8
    assert img[0, 0].tolist() == [0, 0, 0] and img[1, 1].sum() > 0


def test_integer_npy_needs_a_scale_and_depth_range_names_it(tmp_path) -> None:
    from depthkit.io.images import read_depth

    np.save(tmp_path / "mm.npy", np.full((2, 3), 2500, np.int64))
    with pytest.raises(DataError, match="holds integers .*--sparse-scale 1000"):
        read_depth(tmp_path / "mm.npy")
    assert read_depth(tmp_path / "mm.npy", 1000)[0, 0] == pytest.approx(2.5)
    with pytest.raises(DataError, match=r"2500 m .*\(read as int64 value / 1, see --gt-scale\)"):
        read_depth(tmp_path / "mm.npy", 1, max_depth=1000, scale_flag="--gt-scale")


def test_any_path_bytes_work_for_images(tmp_path) -> None:
    """cv2.imread/imwrite crash (SIGSEGV) on a path that is not UTF-8; depthkit reads/writes through Python."""
    import os
    import subprocess
    import sys

    folder = os.path.join(os.fsdecode(bytes(tmp_path)), os.fsdecode(b"caf\xe9"))
    code = ("import sys, numpy as np; from depthkit.io.images import write_png, read_rgb;"
            "p = sys.argv[1] + '/a.png'; write_png(p, np.full((4, 5, 3), 7, np.uint8));"
            "assert read_rgb(p).shape == (4, 5, 3)")
    os.makedirs(folder)
    done = subprocess.run([sys.executable, "-c", code, folder], capture_output=True)
    assert done.returncode == 0, done.stderr[-500:]


def test_a_float_tiff_depth_is_refused_naming_its_format(tmp_path) -> None:
    ok, tif = cv2.imencode(".tiff", np.full((4, 6), 2.0, np.float32))
    (tmp_path / "d.tiff").write_bytes(tif.tobytes())
    with pytest.raises(DataError, match=r"d.tiff: ground-truth depth image must be single-channel uint16 \(value/scale "
                                        r"= metres\), got a TIFF of float32; save float metres as a .npy"):
        read_depth(tmp_path / "d.tiff", 1000, what="ground-truth depth")
    ok, tif = cv2.imencode(".tiff", np.full((4, 6), 2000, np.uint16))
    (tmp_path / "d16.tiff").write_bytes(tif.tobytes())
    assert np.all(read_depth(tmp_path / "d16.tiff", 1000) == 2.0)  # a 16-bit TIFF reads as a 16-bit PNG does
