"""Width and height of a PNG, JPEG, WebP, TIFF, BMP, GIF, PNM or JPEG 2000 image from its header, without decoding it.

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
>>> ok, webp = cv2.imencode(".webp", np.zeros((4, 6, 3), np.uint8))
>>> header_size(webp.tobytes())
(6, 4)
>>> ok, tif = cv2.imencode(".tiff", np.zeros((2, 8), np.uint16))
>>> header_size(tif.tobytes())
(8, 2)
>>> ok, jp2 = cv2.imencode(".jp2", np.zeros((48, 64), np.uint8))
>>> header_size(jp2.tobytes())
(64, 48)
>>> header_size(b"not an image") is None
True

Only the first image of a multi-page TIFF, an animated WebP's canvas and an APNG's first
frame (its IHDR) count: those are what OpenCV decodes. A JPEG 2000 file (.jp2) counts its
codestream's SIZ marker, as OpenJPEG does, else its `ihdr` box; a bare codestream (.j2k) its SIZ.
A tiled TIFF's tile size (`tiff_tile_size`) is read too: OpenCV decodes a whole tile at once.
The rarer formats OpenCV reads (EXR, …) are not parsed (None); OpenCV's own limit of 2^30
pixels still applies to them.
"""
from __future__ import annotations

import struct

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
#: JPEG start-of-frame markers (SOF0–SOF15 without DHT 0xC4, JPG 0xC8 and DAC 0xCC): they hold the size.
JPEG_SOF = frozenset(range(0xC0, 0xD0)) - {0xC4, 0xC8, 0xCC}
#: Markers that stand alone (no length field): TEM, RST0–7, SOI, EOI.
JPEG_STANDALONE = frozenset({0x01, *range(0xD0, 0xDA)})
#: The JPEG 2000 signature box that starts a .jp2 file, and the SOC + SIZ markers that start a codestream (.j2k).
JP2_SIGNATURE = b"\x00\x00\x00\x0cjP  \r\n\x87\n"
J2K_SOC_SIZ = b"\xff\x4f\xff\x51"


def header_size(data: bytes | memoryview) -> tuple[int, int] | None:
    """(width, height) in pixels from a PNG's IHDR or a JPEG's start-of-frame; None for anything else."""
    view = memoryview(data)
    if len(view) >= 24 and bytes(view[:8]) == PNG_SIGNATURE and bytes(view[12:16]) == b"IHDR":
        w, h = struct.unpack(">II", view[16:24])
        return int(w), int(h)
    if len(view) >= 4 and bytes(view[:2]) == b"\xff\xd8":
        return _jpeg_size(view)
    head = bytes(view[:16])
    if head[:4] == b"RIFF" and head[8:12] == b"WEBP":
        return _webp_size(view)
    if head[:4] in (b"II*\x00", b"MM\x00*", b"II+\x00", b"MM\x00+"):
        return _tiff_size(view)
    if head[:2] == b"BM" and len(view) >= 26:
        w, h = struct.unpack("<ii", view[18:26])
        return abs(int(w)), abs(int(h))  # a negative height: rows stored top-down
    if head[:6] in (b"GIF87a", b"GIF89a") and len(view) >= 10:
        w, h = struct.unpack("<HH", view[6:10])
        return int(w), int(h)
    if len(head) >= 2 and head[0:1] == b"P" and head[1:2] in b"123456Ff":  # PBM/PGM/PPM, PFM
        return _pnm_size(bytes(view[:4096]))
    if head[:4] == b"\x59\xa6\x6a\x95" and len(view) >= 12:  # Sun raster
        w, h = struct.unpack(">II", view[4:12])
        return int(w), int(h)
    if head[:2] == b"#?":  # Radiance HDR: header lines, a blank line, then "-Y H +X W"
        return _hdr_size(bytes(view[:8192]))
    if head[:12] == JP2_SIGNATURE:
        return _jp2_size(view)
    if head[:4] == J2K_SOC_SIZ:
        return _j2k_size(view)
    return None


def _jp2_size(view: memoryview) -> tuple[int, int] | None:
    """The size of a JP2 file: its codestream's SIZ (what OpenJPEG decodes), else its header box's `ihdr`.

    Boxes are LBox (4 bytes, big-endian; 1: an 8-byte XLBox follows the type, 0: to the end), TBox (4 bytes),
    contents. `jp2h` is a superbox that holds `ihdr` (HEIGHT, WIDTH: 4 bytes each); `jp2c` holds the codestream.
    """
    n = len(view)
    ihdr: tuple[int, int] | None = None
    stack = [(0, n)]  # (start, end) of the box sequences still to walk: the file, then jp2h's contents
    for _ in range(4096):
        if not stack:
            break
        at, end = stack.pop()
        if at + 8 > end:
            continue
        length, kind = struct.unpack(">I4s", view[at:at + 8])
        body = at + 8
        if length == 1:
            if at + 16 > end:
                continue
            (length,) = struct.unpack(">Q", view[at + 8:at + 16])
            body = at + 16
        box_end = end if length == 0 else min(end, at + length)
        if length != 0 and at + length < body:  # a length shorter than its own header: a corrupt file
            return ihdr
        if kind == b"jp2c":
            return _j2k_size(view[body:box_end]) or ihdr
        if kind == b"jp2h":
            stack.append((box_end, end))
            stack.append((body, box_end))
            continue
        if kind == b"ihdr" and body + 8 <= box_end:
            h, w = struct.unpack(">II", view[body:body + 8])
            ihdr = (int(w), int(h))
        stack.append((box_end, end))
    return ihdr


def _j2k_size(view: memoryview) -> tuple[int, int] | None:
    """Width and height of a JPEG 2000 codestream from its SIZ marker: Xsiz − XOsiz by Ysiz − YOsiz."""
    if len(view) < 4 + 2 + 2 + 16 or bytes(view[:4]) != J2K_SOC_SIZ:
        return None
    xsiz, ysiz, xo, yo = struct.unpack(">IIII", view[8:24])
    if xo > xsiz or yo > ysiz:
        return None
    return int(xsiz - xo), int(ysiz - yo)


def _webp_size(view: memoryview) -> tuple[int, int] | None:
    """The canvas of a WebP: its first chunk, VP8X (extended), VP8L (lossless) or VP8 (lossy)."""
    if len(view) < 30:
        return None
    chunk, body = bytes(view[12:16]), view[20:]
    if chunk == b"VP8X":
        w = 1 + int.from_bytes(bytes(body[4:7]), "little")
        h = 1 + int.from_bytes(bytes(body[7:10]), "little")
        return w, h
    if chunk == b"VP8L" and body[0] == 0x2F:
        (bits,) = struct.unpack("<I", body[1:5])
        return 1 + (bits & 0x3FFF), 1 + ((bits >> 14) & 0x3FFF)
    if chunk == b"VP8 " and bytes(body[3:6]) == b"\x9d\x01\x2a":
        w, h = struct.unpack("<HH", body[6:10])
        return int(w) & 0x3FFF, int(h) & 0x3FFF
    return None


def _tiff_size(view: memoryview) -> tuple[int, int] | None:
    """ImageWidth (tag 256) and ImageLength (257) of a TIFF's (or BigTIFF's) first image directory."""
    found = _tiff_tags(view, (256, 257))
    if 256 in found and 257 in found:
        return found[256], found[257]
    return None


def tiff_tile_size(data: bytes | memoryview) -> tuple[int, int] | None:
    """(TileWidth, TileLength) (tags 322, 323) of a tiled TIFF's first image directory; None for a stripped TIFF
    or anything else.

    OpenCV decodes a tiled TIFF one tile at a time into a buffer of the tile's size (up to 1 GB), however small
    the image: a 0.8 MB TIFF of 64x48 pixels in one 20480x20480 tile took 4.2 s and 0.89 GB to decode.

    >>> tiff_tile_size(b"not a tiff") is None
    True
    """
    view = memoryview(data)
    if bytes(view[:4]) not in (b"II*\x00", b"MM\x00*", b"II+\x00", b"MM\x00+"):
        return None
    found = _tiff_tags(view, (322, 323))
    if 322 in found and 323 in found:
        return found[322], found[323]
    return None


def _tiff_tags(view: memoryview, wanted: tuple[int, ...]) -> dict[int, int]:
    """The `wanted` SHORT/LONG(/LONG8) tags of a TIFF's (or BigTIFF's) first image directory: {tag: value}."""
    order = "<" if bytes(view[:2]) == b"II" else ">"
    big = view[2] == 0x2B or view[3] == 0x2B
    n = len(view)
    try:
        if big:
            (ifd,) = struct.unpack(order + "Q", view[8:16])
            (count,) = struct.unpack(order + "Q", view[ifd:ifd + 8])
            start, entry, value_at = ifd + 8, 20, 12
        else:
            (ifd,) = struct.unpack(order + "I", view[4:8])
            (count,) = struct.unpack(order + "H", view[ifd:ifd + 2])
            start, entry, value_at = ifd + 2, 12, 8
    except struct.error:
        return {}
    found: dict[int, int] = {}
    for k in range(min(int(count), 4096)):
        at = start + entry * k
        if at + entry > n:
            break
        tag, kind = struct.unpack(order + "HH", view[at:at + 4])
        if tag in wanted:
            fmt = {3: "H", 4: "I", 16: "Q"}.get(int(kind)) if big else {3: "H", 4: "I"}.get(int(kind))
            if fmt is None:
                return {}
            (value,) = struct.unpack_from(order + fmt, view, at + value_at)
            found[tag] = int(value)
    return found


def _hdr_size(head: bytes) -> tuple[int, int] | None:
    """Width and height of a Radiance HDR's resolution line (`-Y 480 +X 640`, either axis order)."""
    end = head.find(b"\n\n")
    if end < 0:
        return None
    fields = head[end + 2:].split(b"\n", 1)[0].split()
    if len(fields) != 4:
        return None
    try:
        sizes = {fields[0][1:2]: int(fields[1]), fields[2][1:2]: int(fields[3])}
    except ValueError:
        return None
    return (sizes[b"X"], sizes[b"Y"]) if set(sizes) == {b"X", b"Y"} else None


def _pnm_size(head: bytes) -> tuple[int, int] | None:
    """Width and height of a PBM/PGM/PPM or PFM header (`P5 640 480 255`, comments allowed)."""
    fields: list[bytes] = []
    for line in head[2:].splitlines():
        fields += line.split(b"#", 1)[0].split()
        if len(fields) >= 2:
            break
    try:
        return int(fields[0]), int(fields[1])
    except (IndexError, ValueError):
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
