"""Width and height of a PNG or JPEG from its header, without decoding it.

An image's header says how much memory its decoding takes: a 1 MB PNG of 20000×20000 zeros
decodes to 1.2 GB. Reading the size first lets a too-large input be refused in a second,
before the decoder allocates it.

>>> import numpy as np, cv2
>>> ok, png = cv2.imencode(".png", np.zeros((3, 5), np.uint8))
>>> header_size(png.tobytes())
(5, 3)
>>> ok, jpg = cv2.imencode(".jpg", np.zeros((7, 9, 3), np.uint8))
>>> header_size(jpg.tobytes())
(9, 7)
>>> header_size(b"not an image") is None
True
"""
from __future__ import annotations

import struct

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
#: JPEG start-of-frame markers (SOF0–SOF15 without DHT 0xC4, JPG 0xC8 and DAC 0xCC): they hold the size.
JPEG_SOF = frozenset(range(0xC0, 0xD0)) - {0xC4, 0xC8, 0xCC}
#: Markers that stand alone (no length field): TEM, RST0–7, SOI, EOI.
JPEG_STANDALONE = frozenset({0x01, *range(0xD0, 0xDA)})


def header_size(data: bytes | memoryview) -> tuple[int, int] | None:
    """(width, height) in pixels from a PNG's IHDR or a JPEG's start-of-frame; None for anything else."""
    view = memoryview(data)
    if len(view) >= 24 and bytes(view[:8]) == PNG_SIGNATURE and bytes(view[12:16]) == b"IHDR":
        w, h = struct.unpack(">II", view[16:24])
        return int(w), int(h)
    if len(view) >= 4 and bytes(view[:2]) == b"\xff\xd8":
        return _jpeg_size(view)
    return None


def _jpeg_size(view: memoryview) -> tuple[int, int] | None:
    i = 2
    n = len(view)
    while i + 4 <= n:
        if view[i] != 0xFF:
            return None
        marker = view[i + 1]
        if marker == 0xFF:  # fill byte
            i += 1
            continue
        if marker in JPEG_STANDALONE:
            i += 2
            continue
        (length,) = struct.unpack(">H", view[i + 2:i + 4])
        if marker in JPEG_SOF:
            if i + 9 > n:
                return None
            h, w = struct.unpack(">HH", view[i + 5:i + 9])
            return int(w), int(h)
        if length < 2:
            return None
        i += 2 + length
    return None


#: What photo viewers do to a JPEG of each EXIF orientation (tag 0x0112) before showing it.
EXIF_ORIENTATIONS = {2: "mirror it", 3: "rotate it 180°", 4: "flip it upside down", 5: "mirror it across its diagonal",
                     6: "rotate it 90° clockwise", 7: "mirror it across its anti-diagonal",
                     8: "rotate it 90° counter-clockwise"}


def exif_orientation(data: bytes | memoryview) -> int | None:
    """The EXIF orientation (1–8) of a JPEG's APP1 Exif segment; None when it has none (or is no JPEG).

    >>> exif_orientation(b"not a jpeg") is None
    True
    """
    view = memoryview(data)
    n = len(view)
    if n < 4 or bytes(view[:2]) != b"\xff\xd8":
        return None
    i = 2
    while i + 4 <= n and view[i] == 0xFF:
        marker = view[i + 1]
        if marker in JPEG_STANDALONE or marker == 0xFF:
            i += 1 if marker == 0xFF else 2
            continue
        if marker == 0xDA or marker in JPEG_SOF:  # image data begins: no Exif after it
            return None
        (length,) = struct.unpack(">H", view[i + 2:i + 4])
        if length < 2:
            return None
        if marker == 0xE1 and bytes(view[i + 4:i + 10]) == b"Exif\x00\x00":
            return _tiff_orientation(bytes(view[i + 10:min(n, i + 2 + length)]))
        i += 2 + length
    return None


def _tiff_orientation(tiff: bytes) -> int | None:
    """Tag 0x0112 of IFD0 of a TIFF header (the body of an Exif segment)."""
    if len(tiff) < 8 or tiff[:2] not in (b"II", b"MM"):
        return None
    order = "<" if tiff[:2] == b"II" else ">"
    (ifd,) = struct.unpack(order + "I", tiff[4:8])
    if ifd + 2 > len(tiff):
        return None
    (count,) = struct.unpack(order + "H", tiff[ifd:ifd + 2])
    for k in range(count):
        at = ifd + 2 + 12 * k
        if at + 12 > len(tiff):
            return None
        tag, kind = struct.unpack(order + "HH", tiff[at:at + 4])
        if tag == 0x0112 and kind == 3:  # SHORT
            (value,) = struct.unpack(order + "H", tiff[at + 8:at + 10])
            return int(value) if 1 <= value <= 8 else None
    return None
