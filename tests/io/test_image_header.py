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
