"""Image sizes from PNG/JPEG headers, and huge images refused before they are decoded."""
from __future__ import annotations

import struct
import zlib

import cv2
import numpy as np
import pytest

from depthkit.errors import DataError
from depthkit.io.frames import load_frame
from depthkit.io.image_header import header_size
from depthkit.io.images import read_rgb


def png_header_only(path, w: int, h: int) -> None:
    """A PNG that claims w×h and holds no pixel data: readable only up to its header."""
    def chunk(kind: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF)

    path.write_bytes(b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", w, h, 8, 2, 0, 0, 0))
                     + chunk(b"IEND", b""))


def test_jpeg_size_is_found_past_an_exif_segment() -> None:
    ok, jpg = cv2.imencode(".jpg", np.zeros((30, 50, 3), np.uint8))
    data = jpg.tobytes()
    app1 = b"\xff\xe1" + struct.pack(">H", 2 + 5000) + b"Exif\x00" + bytes(4995)
    assert ok and header_size(data[:2] + app1 + data[2:]) == (50, 30)
    ok, progressive = cv2.imencode(".jpg", np.zeros((7, 11), np.uint8), [cv2.IMWRITE_JPEG_PROGRESSIVE, 1])
    assert ok and header_size(progressive.tobytes()) == (11, 7)


@pytest.mark.parametrize("data", [b"", b"\xff\xd8", b"\xff\xd8\xff\xe1\x00", b"\x89PNG\r\n\x1a\n", bytes(100)])
def test_cut_or_foreign_bytes_have_no_size(data: bytes) -> None:
    assert header_size(data) is None


def test_an_image_above_max_pixels_is_refused_from_its_header(tmp_path) -> None:
    rgb = tmp_path / "huge.png"
    png_header_only(rgb, 20000, 15000)  # decoding it would be 900 MB; there is nothing to decode
    (tmp_path / "k.json").write_text('{"fx": 1, "fy": 1, "cx": 1, "cy": 1, "width": 20000, "height": 15000}')
    with pytest.raises(DataError, match=r"huge.png: 20000x15000 is 300 megapixels, above --max-pixels 4000000"):
        load_frame(rgb, None, tmp_path / "k.json")


def test_an_image_above_opencvs_limit_is_named(tmp_path) -> None:
    rgb = tmp_path / "giant.png"
    png_header_only(rgb, 40000, 30000)
    with pytest.raises(DataError, match=r"giant.png: the RGB image is 40000x30000 \(1200 megapixels\), above the "
                                        r"1074 megapixels OpenCV decodes"):
        read_rgb(rgb)


def webp_header_only(kind: bytes, w: int, h: int) -> bytes:
    """The first bytes of a WebP of each kind (VP8X extended, VP8L lossless, VP8 lossy) that claims w×h."""
    if kind == b"VP8X":
        body = bytes(4) + (w - 1).to_bytes(3, "little") + (h - 1).to_bytes(3, "little")
    elif kind == b"VP8L":
        body = b"\x2f" + struct.pack("<I", (w - 1) | ((h - 1) << 14))
    else:
        body = b"\x00\x00\x00\x9d\x01\x2a" + struct.pack("<HH", w, h)
    body += bytes(16)
    return b"RIFF" + struct.pack("<I", 4 + 8 + len(body)) + b"WEBP" + kind + struct.pack("<I", len(body)) + body


def tiff_header_only(w: int, h: int, order: str = "<", big: bool = False) -> bytes:
    """A TIFF (or BigTIFF) whose first directory claims w×h (LONG tags) and holds no strips."""
    mark = b"II" if order == "<" else b"MM"
    if big:
        head = mark + struct.pack(order + "HHHQ", 43, 8, 0, 16)
        entries = [struct.pack(order + "HHQQ", tag, 16, 1, value) for tag, value in ((256, w), (257, h))]
        return head + struct.pack(order + "Q", 2) + b"".join(entries) + bytes(8)
    head = mark + struct.pack(order + "HI", 42, 8)
    entries = [struct.pack(order + "HHII", tag, 4, 1, value) for tag, value in ((256, w), (257, h))]
    return head + struct.pack(order + "H", 2) + b"".join(entries) + bytes(4)


@pytest.mark.parametrize("data", [webp_header_only(b"VP8X", 16000, 16000), webp_header_only(b"VP8L", 16000, 16000),
                                  webp_header_only(b"VP8 ", 16000, 16000), tiff_header_only(16000, 16000),
                                  tiff_header_only(16000, 16000, ">"), tiff_header_only(16000, 16000, big=True)],
                         ids=["webp-vp8x", "webp-vp8l", "webp-vp8", "tiff-le", "tiff-be", "bigtiff"])
def test_webp_and_tiff_bombs_are_refused_from_their_header(tmp_path, data: bytes) -> None:
    assert header_size(data) == (16000, 16000)
    rgb = tmp_path / "bomb.img"
    rgb.write_bytes(data)
    (tmp_path / "k.json").write_text('{"fx": 9, "fy": 9, "cx": 1, "cy": 1, "width": 16000, "height": 16000}')
    with pytest.raises(DataError, match=r"bomb.img: 16000x16000 is 256 megapixels, above --max-pixels"):
        load_frame(rgb, None, tmp_path / "k.json")


@pytest.mark.parametrize("ext", [".png", ".jpg", ".webp", ".tiff", ".bmp", ".ppm", ".pfm", ".hdr", ".sr"])
def test_every_prefix_of_a_real_file_gives_its_size_or_none(ext: str) -> None:
    ok, buf = cv2.imencode(ext, np.zeros((5, 7, 3), np.uint8))
    data = buf.tobytes()
    assert ok and header_size(data) == (7, 5)
    for n in range(min(len(data), 200)):
        assert header_size(data[:n]) in (None, (7, 5))


def test_ground_truth_of_the_wrong_size_is_refused_before_decoding(tmp_path) -> None:
    ok, rgb = cv2.imencode(".png", np.zeros((6, 8, 3), np.uint8))
    (tmp_path / "rgb.png").write_bytes(rgb.tobytes())
    (tmp_path / "k.json").write_text('{"fx": 9, "fy": 9, "cx": 4, "cy": 3, "width": 8, "height": 6}')
    (tmp_path / "s.csv").write_text("u,v,depth\n1,1,2.0\n")
    (tmp_path / "gt.tiff").write_bytes(tiff_header_only(30000, 30000))  # 1.8 GB of uint16 if it were decoded
    with pytest.raises(DataError, match=r"gt.tiff: ground-truth size 30000x30000 does not match the RGB image 8x6"):
        load_frame(tmp_path / "rgb.png", tmp_path / "s.csv", tmp_path / "k.json", gt=tmp_path / "gt.tiff")
