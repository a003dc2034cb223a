"""Hostile contents of `run`'s input files: RGB images, sparse samples and intrinsics JSON (readers, in-process)."""
from __future__ import annotations

import json
import logging
import os

import numpy as np
import pytest
from click.testing import CliRunner

from depthkit.camera import Intrinsics
from depthkit.cli.main import main
from depthkit.errors import DataError
from depthkit.io.image_header import exif_orientation
from depthkit.io.images import read_depth, read_rgb, write_png
from depthkit.io.points import FAST_CSV_BYTES, _plain_rows, read_points, read_sparse

W, H = 48, 36
K = {"fx": 40.0, "fy": 40.0, "cx": 23.5, "cy": 17.5, "width": W, "height": H}


def _texture() -> np.ndarray:
    v, u = np.mgrid[0:H, 0:W]
    return np.dstack([u * 5, v * 7, (u + v) * 3]).astype(np.uint8)


# -- files that are not regular files ------------------------------------------------------
def test_a_named_pipe_as_rgb_or_npy_is_refused_not_waited_on(tmp_path):
    for name, read in (("rgb.png", read_rgb), ("s.npy", lambda p: read_depth(p)), ("d.png", lambda p: read_depth(p))):
        os.mkfifo(tmp_path / name)
        with pytest.raises(DataError, match=r"named pipe \(FIFO\) that nothing writes to"):
            read(tmp_path / name)


def test_a_device_is_refused_before_it_is_read():
    with pytest.raises(DataError, match=r"^/dev/zero: RGB image path is a device, not a file$"):
        read_rgb("/dev/zero")
    with pytest.raises(DataError, match="path is a device"):
        read_sparse("/dev/zero", (H, W))


def test_run_with_a_fifo_rgb_fails_in_one_line_without_output(tmp_path):
    os.mkfifo(tmp_path / "rgb.png")
    (tmp_path / "s.csv").write_text("u,v,depth\n3,3,2\n")
    (tmp_path / "k.json").write_text(json.dumps(K))
    (tmp_path / "p.yaml").write_text("- {stage: predict, plugin: linear}\n")
    out = tmp_path / "out"
    result = CliRunner().invoke(main, ["run", str(tmp_path / "p.yaml"), "--rgb", str(tmp_path / "rgb.png"), "--sparse",
                                       str(tmp_path / "s.csv"), "--intrinsics", str(tmp_path / "k.json"),
                                       "--out", str(out)], catch_exceptions=False)
    assert result.exit_code == 1, result.output
    assert result.stderr.strip().splitlines() == [
        f"depthkit: error: {tmp_path / 'rgb.png'}: RGB image file is a named pipe (FIFO) that nothing writes to"]
    assert not out.exists()


# -- EXIF orientation -------------------------------------------------------------------------
def _jpeg(orientation: int | None) -> bytes:
    """A JPEG of `_texture()` with an Exif APP1 segment (little-endian TIFF, IFD0: Make and maybe Orientation)."""
    import struct

    import cv2

    ok, enc = cv2.imencode(".jpg", _texture()[:, :, ::-1], [cv2.IMWRITE_JPEG_QUALITY, 95])
    entries = [(0x010F, 2, 4, b"Cam\0")] + ([(0x0112, 3, 1, struct.pack("<HH", orientation, 0))] if orientation else [])
    ifd = struct.pack("<H", len(entries)) + b"".join(struct.pack("<HHI", t, k, n) + v for t, k, n, v in entries)
    tiff = b"II*\x00" + struct.pack("<I", 8) + ifd + b"\0\0\0\0"
    app1 = b"\xff\xe1" + struct.pack(">H", 2 + 6 + len(tiff)) + b"Exif\0\0" + tiff
    data = enc.tobytes()
    return data[:2] + app1 + data[2:]


def test_exif_orientation_is_read_from_the_jpeg_header():
    assert [exif_orientation(_jpeg(o)) for o in (1, 3, 6, 8, None)] == [1, 3, 6, 8, None]
    assert exif_orientation(b"\xff\xd8\xff\xe1\x00\x02") is None  # a cut segment


def test_an_exif_rotated_jpeg_is_used_as_stored_with_one_warning(tmp_path, caplog, monkeypatch):
    monkeypatch.setattr("depthkit.io.images._EXIF_WARNED", [])
    path = tmp_path / "photo.jpg"
    path.write_bytes(_jpeg(6))
    with caplog.at_level(logging.WARNING, logger="depthkit"):
        a = read_rgb(path)
        b = read_rgb(path)
    assert a.shape == (H, W, 3) and np.abs(a.astype(int) - _texture()).mean() < 5  # stored pixels, not rotated
    assert np.array_equal(a, b)
    msgs = [r.getMessage() for r in caplog.records]
    assert len(msgs) == 1 and "EXIF orientation 6 (a photo viewer would rotate it 90° clockwise) is not applied" \
        in msgs[0] and str(path) in msgs[0]


# -- sparse .npy / CSV ------------------------------------------------------------------------------------
def test_an_npz_archive_named_npy_says_what_it_is(tmp_path):
    with open(tmp_path / "s.npy", "wb") as fh:
        np.savez(fh, a=np.ones((H, W), np.float32))
    with pytest.raises(DataError, match=r"s\.npy: is a \.npz archive \(np\.savez\), not a \.npy array"):
        read_depth(tmp_path / "s.npy")


@pytest.mark.parametrize("row, needle", [("1,,2,3", "line 2 has an empty cell"),
                                         ("1_0,2,3", "line 2 must hold three numbers")])
def test_csv_cells_that_python_would_misread_are_refused(tmp_path, row, needle):
    (tmp_path / "p.csv").write_text(f"u,v,depth\n{row}\n")
    with pytest.raises(DataError, match=needle):
        read_points(tmp_path / "p.csv")


def test_a_trailing_comma_is_still_accepted(tmp_path):
    (tmp_path / "p.csv").write_text("u,v,depth\n1,2,3,\n")
    assert read_points(tmp_path / "p.csv").tolist() == [[1.0, 2.0, 3.0]]


def test_a_long_csv_reads_as_the_line_by_line_reader_does(tmp_path):
    rng = np.random.default_rng(0)
    n = FAST_CSV_BYTES // 12
    pts = np.stack([rng.integers(0, W, n), rng.integers(0, H, n), rng.uniform(0.5, 9, n)], axis=1)
    text = "U, V, Depth\r\n" + "".join(f"{u:.0f},{v:.0f},{d:.6e}\r\n" for u, v, d in pts)
    assert len(text) > FAST_CSV_BYTES and _plain_rows(text) is not None  # numpy's reader, not line by line
    (tmp_path / "big.csv").write_text(text)
    (tmp_path / "small.csv").write_text(text[:2000].rsplit("\n", 1)[0])
    big = read_points(tmp_path / "big.csv")
    assert big.shape == (n, 3) and np.allclose(big, np.round(pts * 1e6) / 1e6, rtol=1e-6)
    assert np.array_equal(read_points(tmp_path / "small.csv"), big[:len(read_points(tmp_path / "small.csv"))])
    lines = text.split("\r\n")
    lines[n // 2] = "1,2"  # a bad row deep inside: the line-by-line reader names it
    (tmp_path / "bad.csv").write_text("\r\n".join(lines))
    with pytest.raises(DataError, match=rf"line {n // 2 + 1} must hold three numbers u,v,depth, got '1,2'"):
        read_points(tmp_path / "bad.csv")


# -- intrinsics JSON -------------------------------------------------------------------------------------
KM = [[40.0, 0, 23.5], [0, 40.0, 17.5], [0, 0, 1]]


@pytest.mark.parametrize("data", [
    {"K": KM, "width": W, "height": H},
    {"camera_matrix": [x for row in KM for x in row], "width": W, "height": H},
    {"width": W, "height": H, "intrinsic_matrix": KM},
    {"class_name": "PinholeCameraParameters", "extrinsic": [1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1],
     "intrinsic": {"width": W, "height": H, "intrinsic_matrix": [40.0, 0, 0, 0, 40.0, 0, 23.5, 17.5, 1]}},
    dict(K, skew=0),
], ids=["K-3x3", "camera_matrix-flat", "o3d-rows", "o3d-camera-parameters", "skew-0"])
def test_other_spellings_of_a_camera_matrix_give_the_same_intrinsics(data):
    assert Intrinsics.from_dict(data, "k.json") == Intrinsics.from_dict(K, "k.json")


@pytest.mark.parametrize("data, needle", [
    (dict(K, skew=3.0), "k.json: field 'skew' must be 0"),
    ({"K": [[40.0, 2.0, 23.5], [0, 40.0, 17.5], [0, 0, 1]], "width": W, "height": H}, r"K entries \[0\]\[1\]"),
    ({"K": [[40.0, 0, 23.5], [0, 40.0, 17.5]], "width": W, "height": H}, "K must be a 3x3 camera matrix"),
    ({"K": KM, "width": W}, r"missing field\(s\) height"),
    ({"K": [[40.0, 0, 23.5], [0, 40.0, 17.5], [23.5, 17.5, 1]], "width": W, "height": H}, "last row"),
    (dict(K, fx=10**400), "field 'fx' is a number too large for pixels"),
    (dict(K, width=10**400), "intrinsics.width: expected at most 1073741824 pixels, got a number of about 400 digits"),
    ({"width": W, "height": H, "intrinsic_matrix": [10**400, 0, 0, 0, 40.0, 0, 23.5, 17.5, 1]},
     r"intrinsic_matrix\[0\] must be a finite number"),
])
def test_bad_camera_matrices_and_huge_numbers_are_one_line_errors(data, needle):
    with pytest.raises(DataError, match=needle):
        Intrinsics.from_dict(data, "k.json")


def test_a_json_number_of_5000_digits_is_a_data_error(tmp_path):
    (tmp_path / "k.json").write_text(json.dumps(K).replace("40.0", "9" * 5000, 1))
    (tmp_path / "p.json").write_text("[[1, 2, " + "9" * 5000 + "]]")
    with pytest.raises(DataError, match=r"k\.json: holds a number too long to read"):
        Intrinsics.from_json(tmp_path / "k.json")
    with pytest.raises(DataError, match=r"p\.json: holds a number too long to read"):
        read_points(tmp_path / "p.json")


def test_rgb_formats_decode_to_the_same_pixels(tmp_path):
    """16-bit, RGBA, palette and BMP/TIFF/WebP-lossless versions of one image, and PNG bytes named .jpg."""
    import cv2

    tex = _texture()
    bgr = tex[:, :, ::-1]
    write_png(tmp_path / "ref.png", tex)
    for name, ext, img in (("lie.jpg", ".png", bgr), ("x.BMP", ".bmp", bgr), ("x.tif", ".tiff", bgr),
                           ("x.webp", ".webp", bgr), ("rgba.png", ".png", np.dstack([bgr, np.zeros((H, W), np.uint8)])),
                           ("deep.png", ".png", bgr.astype(np.uint16) * 257)):
        params = [cv2.IMWRITE_WEBP_QUALITY, 101] if ext == ".webp" else []  # above 100: lossless
        (tmp_path / name).write_bytes(cv2.imencode(ext, img, params)[1].tobytes())
        assert np.array_equal(read_rgb(tmp_path / name), tex), name


def test_a_failing_run_on_an_exif_rotated_jpeg_prints_only_its_error(tmp_path, monkeypatch):
    monkeypatch.setattr("depthkit.io.images._EXIF_WARNED", [])
    (tmp_path / "photo.jpg").write_bytes(_jpeg(8))
    (tmp_path / "s.csv").write_text("u,v,depth\n3,3,nan\n")
    (tmp_path / "k.json").write_text(json.dumps(K))
    (tmp_path / "p.yaml").write_text("- {stage: predict, plugin: linear}\n")
    result = CliRunner().invoke(main, ["run", str(tmp_path / "p.yaml"), "--rgb", str(tmp_path / "photo.jpg"),
                                       "--sparse", str(tmp_path / "s.csv"), "--intrinsics", str(tmp_path / "k.json"),
                                       "--out", str(tmp_path / "out")], catch_exceptions=False)
    assert result.exit_code == 1
    assert result.stderr.strip().splitlines() == [f"depthkit: error: {tmp_path / 's.csv'}: point 1 holds NaN or "
                                                  "infinite values"]


def test_a_palette_label_png_says_so(tmp_path):
    from PIL import Image  # Pillow comes with matplotlib and scikit-image

    from depthkit.io.images import read_labels

    im = Image.fromarray(np.where(np.arange(W)[None, :] < W // 2, 1, 2).repeat(H, 0).astype(np.uint8), "P")
    im.putpalette([0, 0, 0, 128, 0, 0, 0, 128, 0] + [0] * 759)
    im.save(tmp_path / "l.png")
    with pytest.raises(DataError, match=r"l\.png: label image is a palette \(indexed-colour\) PNG"):
        read_labels(tmp_path / "l.png")


def test_a_dataset_intrinsics_file_may_hold_a_camera_matrix(tmp_path):
    from depthkit.datasets.layout import frame_intrinsics

    meta = {"K": KM, "width": W, "height": H, "depth_scale": 1000}
    assert frame_intrinsics(meta, "0000", tmp_path) == (Intrinsics.from_dict(K), False)
