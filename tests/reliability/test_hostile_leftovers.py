"""Leftovers of the hostile-input rounds: intrinsics given twice, sub-pixel samples under a lens, JPEG 2000 and
tiled-TIFF headers, KITTI header checks, and depth in the wrong unit."""
from __future__ import annotations

import json

import numpy as np
import pytest
from click.testing import CliRunner

from depthkit.camera import Intrinsics
from depthkit.cli.main import main
from depthkit.errors import DataError

W, H = 48, 36
K = {"fx": 40.0, "fy": 40.0, "cx": 23.5, "cy": 17.5, "width": W, "height": H}
O3D = [40.0, 0, 0, 0, 40.0, 0, 23.5, 17.5, 1]  # Open3D's column-major intrinsic_matrix of K
KM = [[40.0, 0, 23.5], [0, 40.0, 17.5], [0, 0, 1]]


def _run(tmp_path, *extra: str):
    (tmp_path / "p.yaml").write_text("- {stage: predict, plugin: linear}\n")
    args = ["run", str(tmp_path / "p.yaml"), "--rgb", str(tmp_path / "rgb.png"), "--sparse", str(tmp_path / "s.csv"),
            "--intrinsics", str(tmp_path / "k.json"), "--out", str(tmp_path / "out"), *extra]
    return CliRunner().invoke(main, args, catch_exceptions=False)


def _frame_files(tmp_path, intrinsics: dict) -> None:
    from depthkit.io.images import write_png

    write_png(tmp_path / "rgb.png", np.full((H, W, 3), 90, np.uint8))
    (tmp_path / "s.csv").write_text("u,v,depth\n3,3,2\n40,30,2.5\n10,25,1.5\n")
    (tmp_path / "k.json").write_text(json.dumps(intrinsics))


# -- 1. intrinsics given as a camera matrix and as fx/fy/cx/cy --------------------------------------------------
@pytest.mark.parametrize("data", [
    dict(K, intrinsic_matrix=O3D),
    dict(K, K=KM),
    dict(K, camera_matrix=[x for row in KM for x in row], intrinsic_matrix=KM),
    {"width": W, "height": H, "intrinsic_matrix": O3D, "fx": 40.0000001, "cy": 17.5},  # JSON rounding, some fields
])
def test_a_camera_matrix_beside_agreeing_fx_fy_cx_cy_is_accepted(data):
    assert Intrinsics.from_dict(data, "k.json") == Intrinsics.from_dict(K, "k.json")


@pytest.mark.parametrize("data, message", [
    (dict(K, fx=50.0, intrinsic_matrix=O3D), "k.json: intrinsic_matrix gives fx=40 but field 'fx' gives fx=50"),
    (dict(K, cy=18.5, K=KM), "k.json: K gives cy=17.5 but field 'cy' gives cy=18.5"),
    ({"width": W, "height": H, "K": KM, "intrinsic_matrix": [41.0, 0, 0, 0, 40.0, 0, 23.5, 17.5, 1]},
     "k.json: intrinsic_matrix gives fx=41 but K gives fx=40"),
])
def test_a_camera_matrix_and_fields_that_disagree_are_refused(data, message):
    with pytest.raises(DataError, match=f"^{message}; keep one of them, or make them agree$"):
        Intrinsics.from_dict(data, "k.json")


def test_run_refuses_disagreeing_intrinsics_in_one_line_without_output(tmp_path):
    _frame_files(tmp_path, dict(K, cx=20.0, intrinsic_matrix=O3D))
    result = _run(tmp_path)
    assert result.exit_code == 1, result.output
    assert result.stderr.strip().splitlines() == [
        f"depthkit: error: {tmp_path / 'k.json'}: intrinsic_matrix gives cx=23.5 but field 'cx' gives cx=20; "
        "keep one of them, or make them agree"]
    assert not (tmp_path / "out").exists()


# -- 2. sub-pixel samples under a lens distortion -----------------------------------------------------------------
LENS = [-0.25, 0.08, 0.001, -0.0005, 0.0]  # tests/test_distortion.py's barrel lens


def test_sub_pixel_samples_are_undistorted_before_they_are_rounded(tmp_path):
    """A point list at the sub-pixel positions where the lens shows each pinhole pixel: every sample lands on
    its pinhole pixel (rounded first, 7 of the 60 landed on another pixel)."""
    import cv2

    from depthkit.io.frames import load_frame

    rng = np.random.default_rng(0)
    flat = rng.choice(H * W, 60, replace=False)
    v, u = np.divmod(flat, W)
    z = rng.uniform(1.0, 4.0, flat.size)
    m = Intrinsics.from_dict(K).matrix
    rays = np.stack([(u - K["cx"]) / K["fx"], (v - K["cy"]) / K["fy"], np.ones(flat.size)], 1)
    seen = cv2.projectPoints(rays, np.zeros(3), np.zeros(3), m, np.array(LENS))[0].reshape(-1, 2)
    inside = np.all((np.rint(seen) >= 0) & (np.rint(seen) < [W, H]), axis=1)
    _frame_files(tmp_path, dict(K, dist_coeffs=LENS))
    (tmp_path / "s.csv").write_text("u,v,depth\n" + "".join(
        f"{a:.4f},{b:.4f},{d:.4f}\n" for (a, b), d in zip(seen[inside], z[inside], strict=True)))
    f = load_frame(tmp_path / "rgb.png", tmp_path / "s.csv", tmp_path / "k.json")
    want = np.zeros((H, W), np.float32)
    want[v[inside], u[inside]] = np.round(z[inside], 4)
    assert f.log["undistorted"]["samples_dropped"] == 0
    assert np.array_equal(f.sparse > 0, want > 0) and np.allclose(f.sparse, want, atol=1e-6)


# -- 3. JPEG 2000 headers -------------------------------------------------------------------------------------------
def _jp2(claim: tuple[int, int] | None = None, bare: bool = False) -> bytes:
    """A 64x48 colour JPEG 2000 written by OpenCV; `claim` (w, h) patches its ihdr box and SIZ marker (and the SIZ
    tile size, so OpenJPEG takes it as one tile) to state another size; `bare`: the codestream alone (.j2k)."""
    import struct

    import cv2

    ok, enc = cv2.imencode(".jp2", np.random.default_rng(0).integers(0, 255, (48, 64, 3), dtype=np.uint8))
    data = bytearray(enc.tobytes())
    siz = data.find(b"\xff\x4f\xff\x51")
    if claim is not None:
        w, h = claim
        struct.pack_into(">IIIIII", data, siz + 8, w, h, 0, 0, w, h)
        struct.pack_into(">II", data, data.find(b"ihdr") + 4, h, w)
    return bytes(data[siz:] if bare else data)


def test_jpeg_2000_sizes_are_read_from_the_header():
    from depthkit.io.image_header import header_size

    assert header_size(_jp2()) == (64, 48) and header_size(_jp2(bare=True)) == (64, 48)
    assert header_size(_jp2((100_000, 100_000))) == (100_000, 100_000)
    data = _jp2()
    for cut in range(0, 200, 7):  # a cut or corrupt file is None (left to the decoder), never an exception
        assert header_size(data[:cut]) in (None, (64, 48))
    assert header_size(data[:12] + b"\x00\x00\x00\x04jp2h" + data[20:]) is None  # a box shorter than its header


def test_a_jpeg_2000_claiming_a_huge_size_is_refused_before_decoding(tmp_path):
    from depthkit.io.images import read_rgb

    (tmp_path / "ok.jp2").write_bytes(_jp2())
    assert read_rgb(tmp_path / "ok.jp2").shape == (48, 64, 3)
    for name, data in (("huge.jp2", _jp2((100_000, 100_000))), ("huge.j2k", _jp2((100_000, 100_000), bare=True))):
        (tmp_path / name).write_bytes(data)
        with pytest.raises(DataError, match=rf"{name}: the RGB image is 100000x100000 \(10000 megapixels\), above the "
                                            r"1074 megapixels OpenCV decodes"):
            read_rgb(tmp_path / name)
    seen = []

    def refuse(shape):
        seen.append(shape)
        raise DataError("too large")

    (tmp_path / "big.jp2").write_bytes(_jp2((30_000, 30_000)))  # under OpenCV's cap: --max-pixels must see it first
    with pytest.raises(DataError, match="too large"):
        read_rgb(tmp_path / "big.jp2", refuse)
    assert seen == [(30_000, 30_000)]


def test_run_refuses_a_huge_jpeg_2000_by_its_header(tmp_path):
    _frame_files(tmp_path, K)
    (tmp_path / "rgb.png").write_bytes(_jp2((30_000, 30_000)))  # a JPEG 2000 named .png
    result = _run(tmp_path)
    assert result.exit_code == 1, result.output
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"depthkit: error: {tmp_path / 'rgb.png'}: 30000x30000 is 900 "
                                                   "megapixels, above --max-pixels 4000000"), lines
    assert not (tmp_path / "out").exists()


# -- 4. KITTI loaders check image headers before decoding ----------------------------------------------------------
def _png_claiming(w: int, h: int, dtype=np.uint16) -> bytes:
    """A 4x4 PNG whose IHDR (CRC fixed) states w x h: only a header check can report that size."""
    import struct
    import zlib

    import cv2

    data = bytearray(cv2.imencode(".png", np.zeros((4, 4), dtype))[1].tobytes())
    struct.pack_into(">II", data, 16, w, h)
    struct.pack_into(">I", data, 29, zlib.crc32(bytes(data[12:29])))
    return bytes(data)


def _kitti_dc(root, intrinsics: dict) -> tuple:
    import cv2

    drive, frame = "2011_09_26_drive_0002_sync", "0000000005_image_02"
    paths = []
    for d, token, img in (("image", "image", np.full((H, W, 3), 80, np.uint8)),
                          ("groundtruth_depth", "groundtruth_depth", np.full((H, W), 2560, np.uint16)),
                          ("velodyne_raw", "velodyne_raw", np.where(np.eye(H, W) > 0, 2560, 0).astype(np.uint16))):
        (root / d).mkdir()
        paths.append(root / d / f"{drive}_{token}_{frame}.png")
        paths[-1].write_bytes(cv2.imencode(".png", img)[1].tobytes())
    (root / "intrinsics.json").write_text(json.dumps(intrinsics))
    return tuple(paths)


def test_kitti_depth_files_are_size_checked_on_their_headers(tmp_path):
    from depthkit.datasets import open_dataset

    rgb, gt, velo = _kitti_dc(tmp_path, {k: K[k] for k in ("fx", "fy", "cx", "cy")})
    assert open_dataset(tmp_path)[0].gt.shape == (H, W)
    good = gt.read_bytes()
    gt.write_bytes(_png_claiming(100_000, 100_000))
    with pytest.raises(DataError, match=rf"^{gt}: ground truth is 100000x100000 but the intrinsics are for {W}x{H}$"):
        open_dataset(tmp_path)[0]
    gt.write_bytes(good)
    velo.write_bytes(_png_claiming(30_000, 20_000))
    sample = open_dataset(tmp_path)[0]  # the frame's own samples fail it only where they are used
    assert sample.sparse is None
    with pytest.raises(DataError, match=rf"^{velo}: velodyne_raw is 30000x20000 but the intrinsics are for {W}x{H}$"):
        sample.to_frame(sampler="dataset")


def test_kitti_rgb_is_checked_against_a_stated_size_before_decoding(tmp_path):
    from depthkit.datasets import open_dataset

    rgb, gt, velo = _kitti_dc(tmp_path, K)  # intrinsics.json states width and height
    rgb.write_bytes(_png_claiming(40_000, 30_000, np.uint8))
    with pytest.raises(DataError, match=rf"^{rgb}: RGB image is 40000x30000 but the intrinsics are for {W}x{H}$"):
        open_dataset(tmp_path)[0]


# -- 5. tiled TIFFs ----------------------------------------------------------------------------------------------
def _tiled_tiff(pixels: np.ndarray, tile: tuple[int, int], claim: tuple[int, int] | None = None) -> bytes:
    """An uncompressed little-endian uint16 TIFF of `pixels` in tiles of `tile` (w, h); `claim` patches the
    TileWidth/TileLength tags to another tile size (the tile data stays as written)."""
    import struct

    h, w = pixels.shape
    tw, th = tile
    across, down = -(-w // tw), -(-h // th)
    padded = np.zeros((down * th, across * tw), "<u2")
    padded[:h, :w] = pixels
    tiles = [padded[r * th:(r + 1) * th, c * tw:(c + 1) * tw].tobytes() for r in range(down) for c in range(across)]
    n = len(tiles)
    tags = [(256, 4, 1, w), (257, 4, 1, h), (258, 3, 1, 16), (259, 3, 1, 1), (262, 3, 1, 1), (277, 3, 1, 1),
            (322, 4, 1, (claim or tile)[0]), (323, 4, 1, (claim or tile)[1]), (324, 4, n, None), (325, 4, n, None)]
    ifd_size = 2 + 12 * len(tags) + 4
    arrays_at = 8 + ifd_size
    data_at = arrays_at + 8 * n
    offsets = [data_at + sum(len(t) for t in tiles[:i]) for i in range(n)]
    arrays = {324: offsets, 325: [len(t) for t in tiles]}
    ifd = struct.pack("<H", len(tags))
    for i, (tag, kind, count, value) in enumerate(tags):
        if value is None:  # a LONG array: inline when it fits 4 bytes, else after the IFD
            value = arrays[tag][0] if count == 1 else arrays_at + 4 * n * (i - 8)
        ifd += struct.pack("<HHII", tag, kind, count, value) if kind == 4 else struct.pack("<HHIHH", tag, kind, count,
                                                                                            value, 0)
    ifd += b"\0\0\0\0"
    body = b"".join(struct.pack(f"<{n}I", *arrays[t]) for t in (324, 325))
    return b"II*\x00" + struct.pack("<I", 8) + ifd + body + b"".join(tiles)


def test_a_tiled_tiff_reads_and_an_absurd_tile_is_refused_before_decoding(tmp_path):
    from depthkit.io.image_header import header_size, tiff_tile_size
    from depthkit.io.images import read_depth

    pixels = (np.arange(30 * 40).reshape(30, 40) + 1000).astype(np.uint16)
    good = _tiled_tiff(pixels, (16, 16))
    assert header_size(good) == (40, 30) and tiff_tile_size(good) == (16, 16)
    (tmp_path / "d.tif").write_bytes(good)
    assert np.array_equal(read_depth(tmp_path / "d.tif", 1000), pixels / np.float32(1000))
    (tmp_path / "one.tif").write_bytes(_tiled_tiff(pixels, (256, 256)))  # a tile larger than a small image: fine
    assert np.array_equal(read_depth(tmp_path / "one.tif", 1000), pixels / np.float32(1000))
    for tile in ((65536, 65536), (4096, 2064)):
        (tmp_path / "big.tif").write_bytes(_tiled_tiff(pixels, (16, 16), claim=tile))
        with pytest.raises(DataError, match=rf"big\.tif: the depth image is a 40x30 TIFF stored in {tile[0]}x{tile[1]} "
                                            r"tiles \(\d+ megapixels each, which OpenCV decodes whole\); expected "
                                            r"tiles of at most 2048x2048 pixels"):
            read_depth(tmp_path / "big.tif", 1000)


# -- 6. depth in millimetres read as metres: the message says which setting to use -----------------------------------
def test_depth_in_the_wrong_unit_names_the_setting_that_fixes_it(tmp_path):
    import cv2

    from depthkit.io.images import read_depth
    from depthkit.io.points import read_sparse

    mm = np.full((H, W), 100_000.0)  # 100 m in millimetres
    np.save(tmp_path / "f.npy", mm.astype(np.float32))
    np.save(tmp_path / "i.npy", mm.astype(np.uint32))
    cv2.imwrite(str(tmp_path / "d.png"), np.full((H, W), 60_000, np.uint16))
    (tmp_path / "s.csv").write_text("u,v,depth\n3,3,100000\n")
    cases = [
        (lambda: read_depth(tmp_path / "f.npy", None, max_depth=1000.0, scale_flag="--gt-scale"),
         r"f\.npy: depth 100000 m at pixel \(u=0, v=0\) is above --max-depth 1000 m \(float \.npy values are metres\); "
         r"no --gt-scale applies to a float \.npy: save it in metres \(np\.save\(path, depth / 1000\) if it holds "
         r"millimetres\), or as integers with --gt-scale 1000; else raise --max-depth$"),
        (lambda: read_depth(tmp_path / "i.npy", 1, max_depth=1000.0, scale_flag="--gt-scale"),
         r"i\.npy: depth 100000 m .* \(read as uint32 value / 1, see --gt-scale\); the values look like millimetres: "
         r"pass --gt-scale 1000 \(or mm\)$"),
        (lambda: read_depth(tmp_path / "d.png", 10, max_depth=1000.0, scale_flag="--sparse-scale"),
         r"d\.png: depth 6000 m .* \(read as PNG value / 10, see --sparse-scale\); the values look like millimetres: "
         r"pass --sparse-scale 1000 \(or mm\)$"),
        (lambda: read_depth(tmp_path / "d.png", 10, max_depth=50.0),  # 60 m as millimetres: above 50 m too
         r"the values look like TUM's 1/5000 m: pass --sparse-scale 5000 \(or tum\)$"),
        (lambda: read_sparse(tmp_path / "s.csv", (H, W), max_depth=1000.0),
         r"s\.csv: depth 100000 m .* \(point depths are metres\); no --sparse-scale applies to a point list: write "
         r"its depths in metres \(divide millimetres by 1000\), or raise --max-depth$"),
    ]
    for read, message in cases:
        with pytest.raises(DataError, match=message):
            read()


def test_run_with_millimetre_npy_ground_truth_is_one_actionable_line(tmp_path):
    _frame_files(tmp_path, K)
    np.save(tmp_path / "gt.npy", np.full((H, W), 2500.0, np.float32))  # 2.5 m in millimetres
    result = _run(tmp_path, "--gt", str(tmp_path / "gt.npy"))
    assert result.exit_code == 1, result.output
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and "gt.npy: depth 2500 m" in lines[0]
    assert "no --gt-scale applies to a float .npy" in lines[0]
    assert not (tmp_path / "out").exists()
    # with --gt-scale 1000 (which a float .npy never took: 1.5 m of millimetres read as 1500 m, or 150 cm as 150 m
    # under --max-depth, silently), the scale itself is refused first (test_hostile_formats43.py)
    result = _run(tmp_path, "--gt", str(tmp_path / "gt.npy"), "--gt-scale", "1000")
    assert result.exit_code == 2 and "--gt-scale: only applies to a depth PNG or an integer .npy" in result.stderr
