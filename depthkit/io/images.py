"""Reading and writing RGB images, depth maps (PNG with a scale, or .npy metres) and label images."""
from __future__ import annotations

import math
from collections.abc import Callable
from pathlib import Path

import numpy as np

from depthkit.arrays import metres_float32
from depthkit.errors import DataError, UsageError
from depthkit.io.atomic import write_atomic

#: Default of `--max-depth`: a depth input above this many metres is refused (a wrong scale, most likely).
DEFAULT_MAX_DEPTH = 1000.0
#: Named depth PNG scales: stored value / scale = metres.
DEPTH_SCALES: dict[str, float] = {"nyu": 1000.0, "mm": 1000.0, "tum": 5000.0, "kitti": 256.0}


def _check_file(path: Path, what: str) -> None:
    from depthkit.io.paths import describe_missing, file_problem

    problem = file_problem(path)
    if problem == "is a folder, not a file":
        raise DataError(f"{path}: {what} path is not a file")
    if problem is not None:
        raise DataError(describe_missing(path, what))


#: OpenCV's own decoding limit (CV_IO_MAX_IMAGE_PIXELS): a larger image decodes to nothing.
OPENCV_MAX_PIXELS = 1 << 30
#: A TIFF tile may hold the image's pixels or MAX_TILE_SIDE² (whichever is more): OpenCV allocates a whole tile
#: to decode it (up to 1 GB), however small the image (`depthkit.io.image_header.tiff_tile_size`).
MAX_TILE_SIDE = 2048
MAX_TILE_PIXELS = MAX_TILE_SIDE * MAX_TILE_SIDE


def _imread(path: Path, what: str, expected: str,
            check_size: Callable[[tuple[int, int]], None] | None = None,
            on_bytes: Callable[[Path, memoryview], None] | None = None) -> np.ndarray:
    """Decode an image file (channels as stored) with one-line errors for missing or unreadable files.

    The bytes are read by Python (`read_bytes`) and decoded by `cv2.imdecode`, so
    any path works (OpenCV's own `imread` crashes on a path that is not valid
    UTF-8); libpng/libjpeg messages of a failed decode never reach stderr.
    `check_size((h, w))` sees the size the header states before anything is decoded (it raises
    to refuse an image too large to work on, or of another size than expected), and the decoded
    image's size after (a header `depthkit.io.image_header` does not parse is checked then), so
    a caller needs no check of its own. `on_bytes(path, data)` sees the file's bytes before decoding.
    """
    import cv2

    from depthkit.io.image_header import header_size, tiff_tile_size
    from depthkit.io.native import native_stderr
    from depthkit.io.text import read_bytes

    _check_file(path, what)
    buf = np.frombuffer(read_bytes(path, what), dtype=np.uint8)
    if buf.size == 0:
        raise DataError(f"{path}: the {what} file is empty (expected {expected})")
    if on_bytes is not None:
        on_bytes(path, buf.data)
    size = header_size(buf.data)
    if size is not None:
        w, h = size
        if check_size is not None and w > 0 and h > 0:
            check_size((h, w))
        if w * h > OPENCV_MAX_PIXELS:
            raise DataError(f"{path}: the {what} is {w}x{h} ({w * h / 1e6:.0f} megapixels), above the "
                            f"{OPENCV_MAX_PIXELS / 1e6:.0f} megapixels OpenCV decodes; shrink it first")
        tile = tiff_tile_size(buf.data)
        if tile is not None and tile[0] * tile[1] > max(w * h, MAX_TILE_PIXELS):
            tw, th = tile
            raise DataError(f"{path}: the {what} is a {w}x{h} TIFF stored in {tw}x{th} tiles ({tw * th / 1e6:.0f} "
                            f"megapixels each, which OpenCV decodes whole); expected tiles of at most {MAX_TILE_SIDE}x"
                            f"{MAX_TILE_SIDE} pixels (or of no more pixels than the image): re-save it untiled")
    img = None
    with native_stderr() as chatter:
        try:
            img = cv2.imdecode(buf, cv2.IMREAD_UNCHANGED)
        except cv2.error:
            img = None
    if img is None:
        raise DataError(f"{path}: not a readable {what} (expected {expected})")
    if check_size is not None:
        check_size(img.shape[:2])
    chatter.replay()
    return img


#: Whether an EXIF orientation was already reported in this process (a batch of photos says it once).
_EXIF_WARNED: list[bool] = []


def warn_exif_orientation(path: str | Path, orientation: int | None) -> None:
    """Log (once per process) that a JPEG's EXIF orientation is not applied: depthkit works on the pixels as stored.

    Cameras store the sensor's pixels and tag how a viewer should turn them. Intrinsics, sparse
    samples, depth sensors and COLMAP all use the stored pixel grid, so depthkit does too (as
    OpenCV's IMREAD_UNCHANGED does); the outputs are in that orientation.
    """
    import logging

    from depthkit.io.image_header import EXIF_ORIENTATIONS

    if orientation is None or orientation == 1 or _EXIF_WARNED:
        return
    _EXIF_WARNED.append(True)
    logging.getLogger("depthkit").warning(
        "%s: EXIF orientation %d (a photo viewer would %s) is not applied: depthkit uses the pixels as stored, "
        "as the sensor, COLMAP and OpenCV do; give intrinsics and samples for the stored image (other such "
        "images are not reported)", path, orientation, EXIF_ORIENTATIONS[orientation])


def read_rgb(path: str | Path, check_size: Callable[[tuple[int, int]], None] | None = None,
             orientation: list[int | None] | None = None) -> np.ndarray:
    """H×W×3 uint8 RGB from a PNG/JPEG (grey images are expanded, alpha dropped), pixels as stored.

    `check_size((h, w))`: called with the header's size before decoding and the image's after (see
    `_imread`). A JPEG's EXIF orientation is not applied (see `warn_exif_orientation`); it is appended
    to `orientation` when that list is given (the caller warns once its other inputs are read), else
    logged here.
    """
    import cv2

    from depthkit.io.image_header import exif_orientation

    def note_orientation(path: Path, data: memoryview) -> None:
        if orientation is None:
            warn_exif_orientation(path, exif_orientation(data))
        else:
            orientation.append(exif_orientation(data))

    path = Path(path)
    img = _imread(path, "RGB image", "PNG or JPEG", check_size, on_bytes=note_orientation)
    if img.dtype != np.uint8:
        if img.dtype == np.uint16:
            img = (img // 257).astype(np.uint8)
        else:
            raise DataError(f"{path}: RGB image must be 8- or 16-bit integers, got dtype {img.dtype}")
    if img.ndim == 2:
        img = np.repeat(img[:, :, None], 3, axis=2)
    elif img.shape[2] == 4:
        img = cv2.cvtColor(img, cv2.COLOR_BGRA2RGB)
    elif img.shape[2] == 3:
        img = cv2.cvtColor(img, cv2.COLOR_BGR2RGB)
    else:
        raise DataError(f"{path}: expected 1, 3 or 4 colour channels, got {img.shape[2]}")
    return np.ascontiguousarray(img)


def parse_scale(scale: float | str | None, default: float = 1000.0, option: str = "depth PNG") -> float:
    """A depth PNG scale from a number or a name (nyu/mm 1000, tum 5000, kitti 256).

    A bad value is the user's setting (an option, a pipeline input or parameter): a one-line
    `UsageError` (exit 2) naming `option`.
    """
    if scale is None:
        return default
    names = ", ".join(DEPTH_SCALES)
    expected = f"expected a depth scale: a positive number or one of {names} (stored value / scale = metres)"
    value = scale
    if isinstance(scale, str):
        key = scale.strip().lower()
        if key in DEPTH_SCALES:
            return DEPTH_SCALES[key]
        from depthkit.numbers import number_hint, parse_number

        number = parse_number(key, whole=False)
        if number is None:
            raise UsageError(f"{option}: {expected}, got {scale!r}{number_hint(key, False)}")
        value = number
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise UsageError(f"{option}: {expected}, got {scale!r}")
    try:
        number = float(value)
    except OverflowError:  # a 400-digit int (a pipeline file's input): np.isfinite raised TypeError on it
        number = math.inf
    if not math.isfinite(number) or number <= 0:
        from depthkit.io.configfile import brief

        raise UsageError(f"{option}: {expected}, got {brief(scale)}")
    return number


def check_depth_range(depth: np.ndarray, source: str, max_depth: float | None, unit: str,
                      fix: Callable[[float], str] | None = None) -> None:
    """DataError naming the deepest value above `max_depth` (metres), its pixel and how values became metres;
    `fix(deepest)` says what to do instead (default: check the scale, or raise --max-depth)."""
    if max_depth is None:
        return
    if not (isinstance(max_depth, (int, float)) and math.isfinite(max_depth) and max_depth > 0):
        raise UsageError(f"--max-depth: must be a positive number of metres, got {max_depth!r}")
    if depth.size == 0 or not np.any(depth > max_depth):
        return
    v, u = np.unravel_index(int(np.argmax(depth)), depth.shape)
    deepest = float(depth[v, u])
    todo = fix(deepest) if fix is not None else "check the scale, or raise --max-depth"
    raise DataError(f"{source}: depth {deepest:.6g} m at pixel (u={u}, v={v}) is above --max-depth "
                    f"{max_depth:g} m ({unit}); {todo}")


def scale_fix(scale: float, max_depth: float, flag: str) -> Callable[[float], str]:
    """`check_depth_range`'s `fix` for integers read as value / `scale`: the named scale that brings the deepest
    value under `max_depth` (millimetres, then TUM's 1/5000 m), as the `flag` to pass.

    >>> scale_fix(1.0, 1000.0, "--gt-scale")(99950.0)
    'the values look like millimetres: pass --gt-scale 1000 (or mm)'
    """
    def fix(deepest: float) -> str:
        stored = deepest * scale
        for value, name, unit in ((1000.0, "mm", "millimetres"), (5000.0, "tum", "TUM's 1/5000 m")):
            if value > scale and stored / value <= max_depth:
                return f"the values look like {unit}: pass {flag} {value:g} (or {name})"
        return f"pass the {flag} that makes stored value / scale = metres, or raise --max-depth"
    return fix


def float_npy_fix(flag: str) -> Callable[[float], str]:
    """`check_depth_range`'s `fix` for a float .npy, which is read as metres whatever the scale setting says."""
    return lambda deepest: (f"no {flag} applies to a float .npy: save it in metres (np.save(path, depth / 1000) "
                            f"if it holds millimetres), or as integers with {flag} 1000; else raise --max-depth")


def npy_header(data: bytes) -> tuple[tuple[int, ...], np.dtype, int] | None:
    """(shape, dtype, header bytes) the .npy bytes `data` start with, or None when they start with no .npy header."""
    import io

    fmt = np.lib.format
    fh = io.BytesIO(data)
    try:
        major, _ = fmt.read_magic(fh)
        reader = fmt.read_array_header_1_0 if major == 1 else fmt.read_array_header_2_0
        shape, _, dtype = reader(fh)
    except (ValueError, OSError, EOFError, TypeError, SyntaxError):
        return None
    return tuple(shape), dtype, fh.tell()


def check_npy_size(data: bytes, path: str | Path) -> None:
    """DataError when the header of the .npy bytes `data` promises more array bytes than follow it: np.load
    would allocate what the header says first (a 36-byte header of shape (10**7, 10**5) is 4 TB: a
    MemoryError) and find the data short only then. An array of Python objects (a pickle) is refused by its
    header, never unpickled. Bytes that are no .npy are left to np.load."""
    found = npy_header(data)
    if found is None:
        return
    shape, dtype, start = found
    if dtype.hasobject:  # np.load(allow_pickle=False) would refuse it too, as "ValueError" only
        raise DataError(f"{path}: not a readable .npy array: it holds Python objects (dtype {dtype}), a pickle, "
                        "which depthkit never loads (unpickling can run code); save a numeric array")
    need = int(np.prod(shape, dtype=object)) * dtype.itemsize
    have = len(data) - start
    if need > have:
        raise DataError(f"{path}: a truncated or corrupt .npy: its header says shape {shape} of {dtype} "
                        f"({need:,} bytes), but {max(have, 0):,} bytes follow it")


def _load_npy(path: Path, what: str, check_size: Callable[[tuple[int, int]], None] | None) -> np.ndarray:
    """The H×W array of a .npy file, with one-line errors: its header's size checked against the bytes before
    np.load allocates it (`check_npy_size`), a .npz or a non-2-D array refused, then `check_size((h, w))`."""
    import io

    from depthkit.io.text import read_bytes

    if check_size is not None and path.is_file():  # the size its header states, before the body is read: a
        with open(path, "rb") as fh:  # 2 GB array of another size was read (twice over) before it was refused
            head = fh.read(1 << 16)
        found = npy_header(head)
        if found is not None and found[1].hasobject:
            check_npy_size(head, path)  # a pickle is named a pickle first
        if found is not None and len(found[0]) == 2:
            check_size((found[0][0], found[0][1]))
    data = read_bytes(path, what)
    if not data:  # was "not a readable .npy array (EOFError)"
        raise DataError(f"{path}: the {what} file is empty (expected a .npy array)")
    check_npy_size(data, path)
    try:
        arr = np.load(io.BytesIO(data), allow_pickle=False)
    except (ValueError, OSError, EOFError) as err:
        raise DataError(f"{path}: not a readable .npy array ({err.__class__.__name__})") from None
    if not isinstance(arr, np.ndarray):  # np.load gives an NpzFile for a zip archive
        raise DataError(f"{path}: is a .npz archive (np.savez), not a .npy array; save the {what} with np.save")
    if arr.ndim != 2:
        single = arr.ndim == 3 and 1 in (arr.shape[0], arr.shape[2])  # H×W×1 or 1×H×W: a network's output, as is
        hint = "; save it as H×W (np.save(path, array.squeeze()))" if single else ""
        raise DataError(f"{path}: {what} .npy must be H×W, got shape {arr.shape}{hint}")
    if check_size is not None:
        check_size(arr.shape)
    return arr


def read_depth(path: str | Path, scale: float | str | None = None, what: str = "depth",
               max_depth: float | None = None, scale_flag: str = "--sparse-scale",
               check_size: Callable[[tuple[int, int]], None] | None = None) -> np.ndarray:
    """H×W float32 metres from a uint16 PNG (value / scale; 0 = invalid) or a .npy.

    A float .npy holds metres; an integer .npy needs an explicit `scale` (value /
    scale = metres). NaN in a .npy is refused; use 0 for "no value". With
    `max_depth` (metres), a larger depth is an error naming the value, pixel and
    scale (`scale_flag` is the option named in messages). `check_size((h, w))` sees an
    image's header size before it is decoded and the array's size after (see `_imread`).
    """
    path = Path(path)
    _check_file(path, what)
    if is_numpy_file(path):  # a .npz: named for what it is, not "no image"
        arr = _load_npy(path, what, check_size)
        if arr.dtype.kind not in "iuf":  # not bool, complex, or timedelta64 (numpy counts it an integer)
            raise DataError(f"{path}: {what} .npy must hold numbers (integers or floats), got dtype {arr.dtype}")
        if arr.dtype.kind in "iu":
            if scale is None:
                raise DataError(f"{path}: {what} .npy holds integers ({arr.dtype}): give their scale, e.g. "
                                 f"{scale_flag} 1000 for millimetres (a float .npy is read as metres)")
            s = parse_scale(scale, option=scale_flag)
            metres = arr.astype(np.float64) / s
            unit = f"read as {arr.dtype} value / {s:g}, see {scale_flag}"
            fix = None if max_depth is None else scale_fix(s, max_depth, scale_flag)
        else:
            metres = arr.astype(np.float64)
            unit = "float .npy values are metres"
            fix = float_npy_fix(scale_flag)
        if not np.all(np.isfinite(metres)):
            raise DataError(f"{path}: {what} contains NaN or infinite values (use 0 for 'no value')")
        if np.any(metres < 0):
            raise DataError(f"{path}: {what} contains negative depth values")
        check_depth_range(metres, str(path), max_depth, unit, fix)
        return metres_float32(metres, str(path), what)
    img = _imread(path, f"{what} image", "a 16-bit PNG or .npy", check_size)
    kind = _format_of(path)
    if kind != "PNG" and (img.ndim != 2 or img.dtype != np.uint16):  # e.g. a float TIFF of metres
        got = f"{img.shape[2]} channels of {img.dtype}" if img.ndim == 3 else f"{img.dtype}"
        raise DataError(f"{path}: {what} image must be single-channel uint16 (value/scale = metres), got {kind} of "
                        f"{got}; save float metres as a .npy (np.save)")
    if img.ndim != 2:
        raise DataError(f"{path}: {what} PNG must be single-channel, got {img.shape[2]} channels")
    if img.dtype != np.uint16:
        raise DataError(f"{path}: {what} PNG must be uint16 (value/scale = metres), got {img.dtype}")
    s = parse_scale(scale, option=scale_flag)
    with np.errstate(over="ignore"):  # in float64: np.float32(1e-300) is 0, and every empty pixel was 0 / 0 = NaN m
        metres = (img.astype(np.float64) / s).astype(np.float32)
    if np.any(metres[img > 0] == 0):
        raise DataError(f"{path}: {what} PNG values / {s:g} are below the smallest float32 metres (0 = no value): "
                        f"the scale is wrong (see {scale_flag}; 1000 for millimetres, 5000 for TUM, 256 for KITTI)")
    check_depth_range(metres, str(path), max_depth, f"read as PNG value / {s:g}, see {scale_flag}",
                      None if max_depth is None else scale_fix(s, max_depth, scale_flag))
    return metres


#: File signatures of the image formats OpenCV decodes, for messages (`_format_of`).
_SIGNATURES: tuple[tuple[bytes, str], ...] = (
    (b"\x89PNG\r\n\x1a\n", "PNG"), (b"\xff\xd8\xff", "a JPEG"), (b"RIFF", "a WebP"), (b"II*\x00", "a TIFF"),
    (b"MM\x00*", "a TIFF"), (b"BM", "a BMP"), (b"\x00\x00\x00\x0cjP", "a JPEG 2000"), (b"\xffO\xffQ", "a JPEG 2000"),
)


def _format_of(path: Path) -> str:
    """'PNG', 'a JPEG', … from the first bytes of an image file ('another format' when unknown)."""
    with open(path, "rb") as fh:
        head = fh.read(12)
    return next((name for magic, name in _SIGNATURES if head.startswith(magic)), "another format")


#: The first bytes of a .npy array (`np.save`) and of a zip archive (`np.savez`).
NPY_MAGIC, ZIP_MAGIC = b"\x93NUMPY", b"PK\x03\x04"


def file_head(path: Path, size: int = 16) -> bytes:
    """The first `size` bytes of a regular file; b"" for anything else (a named pipe is never opened: it may
    never end) or a file that cannot be read (its reader says why)."""
    try:
        if not path.is_file():
            return b""
        with open(path, "rb") as fh:
            return fh.read(size)
    except OSError:
        return b""


def is_numpy_file(path: Path) -> bool:
    """Whether a depth or label file is a .npy / .npz by its bytes, else by its name: a .npy named .png is read as
    the array it is, a PNG named .npy as the image (both were "not readable")."""
    head = file_head(path)
    if head.startswith((NPY_MAGIC, ZIP_MAGIC)):
        return True
    if head and looks_like_image(head):
        return False
    return path.suffix.lower() in (".npy", ".npz")


def is_float_npy(path: Path) -> bool:
    """Whether `path` is a .npy of floats, by its header: read as metres whatever a depth scale says."""
    head = file_head(path, 1 << 16)
    found = npy_header(head) if head.startswith(NPY_MAGIC) else None
    return found is not None and found[1].kind == "f"


def looks_like_image(head: bytes) -> bool:
    """Whether `head` (a file's first bytes) starts like an image format OpenCV decodes."""
    from depthkit.io.image_header import header_size

    return any(head.startswith(magic) for magic, _ in _SIGNATURES) or header_size(head) is not None


def read_labels(path: str | Path, check_size: Callable[[tuple[int, int]], None] | None = None) -> np.ndarray:
    """H×W int32 label image from an 8- or 16-bit single-channel PNG (0 = no object).

    Any other format is refused (a JPEG's ringing makes extra objects at every border).
    `check_size((h, w))` sees the header's size before decoding and the image's after (see `_imread`).
    """
    path = Path(path)
    if is_numpy_file(path):
        return _read_label_npy(path, check_size)
    img = _imread(path, "label image", "an 8/16-bit PNG", check_size)
    kind = _format_of(path)
    if kind != "PNG":
        raise DataError(f"{path}: label image must be a PNG (lossless), got {kind}: lossy or resampled labels "
                        f"invent ids at object borders; save the labels as an 8/16-bit PNG")
    bits, colour = _png_depth_and_colour(path)
    if img.ndim != 2:
        if colour == 3:  # PNG colour type 3: indexed
            raise DataError(f"{path}: label image is a palette (indexed-colour) PNG, whose colours OpenCV reads, not "
                            f"its indices; save the label ids as a single-channel 8/16-bit grey PNG")
        raise DataError(f"{path}: label image must be single-channel, got shape {img.shape}")
    if img.dtype not in (np.uint8, np.uint16):
        raise DataError(f"{path}: label image must be 8- or 16-bit integers, got {img.dtype}")
    top = (1 << bits) - 1
    if colour == 0 and bits < 8 and img.size and int(img.max()) > top:
        # libpng widens a 1/2/4-bit grey PNG to 8 bits by scaling (id 1 of a 4-bit PNG read as 17): the ids stored
        # are the values divided back, as a 1/2/4-bit label PNG (a mask, a few classes) means them
        img = img // (255 // top)
    return img.astype(np.int32)


def _png_depth_and_colour(path: Path) -> tuple[int, int]:
    """(bit depth, colour type) from a PNG file's IHDR; (8, -1) when it has none (e.g. a truncated file)."""
    with open(path, "rb") as fh:
        head = fh.read(26)
    if len(head) == 26 and head[12:16] == b"IHDR":
        return head[24], head[25]
    return 8, -1


def _read_label_npy(path: Path, check_size: Callable[[tuple[int, int]], None] | None) -> np.ndarray:
    """H×W int32 labels from an integer .npy (what `write_labels` writes for ids above 65535) or a boolean mask."""
    _check_file(path, "label image")
    arr = _load_npy(path, "label image", check_size)
    if arr.dtype.kind == "b":  # a boolean mask (True = object 1), as `labels=` of the API and a plugin's take it
        return arr.astype(np.int32)
    if arr.dtype.kind not in "iu":  # not timedelta64 (numpy counts it an integer)
        raise DataError(f"{path}: label .npy must hold integer ids, got dtype {arr.dtype} (or a boolean mask: "
                        "True = object 1)")
    if arr.size and int(arr.min()) < 0:
        raise DataError(f"{path}: labels must be ≥ 0 (0 = no object), got {int(arr.min())}")
    if arr.size and int(arr.max()) > np.iinfo(np.int32).max:
        raise DataError(f"{path}: label {int(arr.max())} is above {np.iinfo(np.int32).max} (labels are int32 "
                        "object ids)")
    return arr.astype(np.int32)


#: The largest id a label PNG (16-bit grey) holds.
PNG_LABEL_MAX = 65535


def write_labels(folder: str | Path, stem: str, labels: np.ndarray) -> Path:
    """`stem`.png (uint16) of an H×W label image, or `stem`.npy (int32) when an id is above 65535.

    A 16-bit PNG cannot hold larger ids: clipping them merged every such object into id 65535
    (a label per pixel of a 320×240 frame has 76,800), so that labels.png disagreed with the
    objects' PLYs and a rerun from the folder found other objects. One warning line says so.
    """
    a = np.asarray(labels)
    top = int(a.max()) if a.size else 0
    if top <= PNG_LABEL_MAX:
        return write_png(Path(folder) / f"{stem}.png", a.astype(np.uint16))
    import logging

    logging.getLogger("depthkit").warning(
        "%s: label ids go up to %d, above %d (the most a 16-bit PNG holds): wrote %s.npy (int32) in place of "
        "%s.png", stem, top, PNG_LABEL_MAX, stem, stem)
    return write_npy(Path(folder) / f"{stem}.npy", a.astype(np.int32))


def write_png(path: str | Path, image: np.ndarray) -> Path:
    """Write a uint8/uint16 image (RGB order for 3 channels) as PNG, atomically, on any path."""
    import cv2

    from depthkit.io.atomic import write_bytes_atomic
    from depthkit.io.native import native_stderr

    img = np.asarray(image)
    if img.ndim == 3 and img.shape[2] == 3:
        img = cv2.cvtColor(img, cv2.COLOR_RGB2BGR)
    with native_stderr() as chatter:
        try:
            ok, buf = cv2.imencode(".png", img)
        except cv2.error:
            ok, buf = False, None
    if not ok or buf is None:
        raise DataError(f"{path}: OpenCV could not encode a {img.dtype} image of shape {img.shape} as PNG")
    chatter.replay()
    return write_bytes_atomic(path, buf.tobytes())


def write_depth_png(path: str | Path, depth: np.ndarray, scale: float = 1000.0) -> Path:
    """uint16 PNG of `depth` (metres) × scale; invalid (≤0, NaN) → 0. A value that does not fit is a DataError,
    never clipped."""
    d = np.nan_to_num(np.asarray(depth, dtype=np.float64), nan=0.0, posinf=0.0, neginf=0.0)
    d = np.round(np.maximum(d, 0.0) * scale)
    if d.size and d.max() > 65535:
        raise DataError(f"{path}: depth up to {d.max() / scale:.3f} m does not fit a uint16 PNG at scale {scale:g} "
                        f"(max {65535 / scale:.3f} m); use a smaller depth PNG scale")
    return write_png(path, d.astype(np.uint16))


def write_npy(path: str | Path, array: np.ndarray) -> Path:
    def _save(p: Path) -> None:
        with open(p, "wb") as fh:
            np.save(fh, np.asarray(array))

    return write_atomic(path, _save)


def colorize_depth(depth: np.ndarray, vmin: float | None = None, vmax: float | None = None) -> np.ndarray:
    """H×W×3 uint8 turbo colour map of depth (near = blue … far = red); invalid pixels black."""
    import cv2

    d = np.asarray(depth, dtype=np.float64)
    valid = np.isfinite(d) & (d > 0)
    out = np.zeros(d.shape + (3,), dtype=np.uint8)
    if not valid.any():
        return out
    lo = float(np.percentile(d[valid], 1, method="higher")) if vmin is None else vmin  # one of the depths: a lone
    # extreme pixel of a small map does not set the range (`depthkit.io.exports.robust_top`)
    hi = float(np.percentile(d[valid], 99, method="lower")) if vmax is None else vmax
    hi = max(hi, lo + 1e-6)
    t = np.clip((d - lo) / (hi - lo), 0, 1)
    t8 = (t * 255).astype(np.uint8)
    colored = cv2.applyColorMap(t8, cv2.COLORMAP_TURBO)[:, :, ::-1]
    out[valid] = colored[valid]
    return out


def colorize_error(error: np.ndarray, valid: np.ndarray, vmax: float | None = None) -> np.ndarray:
    """H×W×3 uint8 map of absolute error (m): black 0 → bright at `vmax` (99th percentile default)."""
    import cv2

    e = np.abs(np.asarray(error, dtype=np.float64))
    out = np.zeros(e.shape + (3,), dtype=np.uint8)
    if not valid.any():
        return out
    hi = float(np.percentile(e[valid], 99, method="lower")) if vmax is None else vmax
    hi = max(hi, 1e-6)
    t8 = (np.clip(e / hi, 0, 1) * 255).astype(np.uint8)
    colored = cv2.applyColorMap(t8, cv2.COLORMAP_INFERNO)[:, :, ::-1]
    out[valid] = colored[valid]
    return out
