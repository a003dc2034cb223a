"""Image transforms of the evaluation protocols: Ma & Karaman's NYU resize + centre crop, KITTI's bottom crop.

KITTI depth completion (`--protocol kitti`): the benchmark's `val_selection_cropped`
frames are the bottom-centre 1216×352 crop of the ~1242×375 raw frames: rows
H−352..H−1, columns x0..x0+1215 with x0 = round((W − 1216) / 2) (Ma et al.'s
`BottomCrop`; 13 for 1242-wide frames). The intrinsics shift by (x0, H − 352).

Ma & Karaman ("Sparse-to-Dense", ICRA 2018) evaluate NYU-Depth-v2 at 304×228:
the 640×480 frame is resized by 0.5 with nearest-neighbour interpolation to
320×240, then centre-cropped to 304×228 (rows 6..233, columns 8..311).

Nearest resize: their code calls `scipy.misc.imresize(..., 'nearest')`, i.e. PIL,
which maps output pixel u to input pixel floor((u + 0.5)·2) = 2u + 1. We keep the
same pixels (`image[1::2, 1::2]`), so depth and labels are never blended.

Intrinsics: the values the community uses (and `intrinsics.json` publishes as
`ma_et_al_eval`: fx 259.429, fy 259.735, cx 154.791, cy 120.868) are the
640×480 NYU toolbox values simply ×0.5 and then minus the crop offset
(cx/2 − 8, cy/2 − 6). They are *not* the half-pixel-exact rescaling of
`Intrinsics.scaled` (which would give cx (cx+0.5)/2 − 0.5 − 8) and the NYU
principal point itself is 1-based. We deliberately reproduce the published
numbers so results are comparable with published work: `ma_intrinsics`
prefers the values from `intrinsics.json` when the caller passes them and
otherwise derives them the same simple way. The sub-pixel offset this implies
(about 1 px at 304×228) is a property of the published protocol, not of this code.
"""
from __future__ import annotations

from typing import overload

import numpy as np

from depthkit.camera import Intrinsics
from depthkit.errors import DataError

#: Ma & Karaman's NYU geometry.
MA_INPUT_SIZE = (640, 480)       # (width, height) of the raw NYU frame
MA_RESIZED_SIZE = (320, 240)     # after nearest resize by 0.5
MA_CROP_SIZE = (304, 228)        # (width, height) after the centre crop
MA_CROP_OFFSET = (8, 6)          # (x0, y0) of the crop in the 320×240 image
KITTI_CROP_SIZE = (1216, 352)    # (width, height) of the KITTI depth-completion benchmark crop


def crop_offset(width: int, height: int, out_width: int, out_height: int) -> tuple[int, int]:
    """(x0, y0) of a centre crop, rounded as torchvision/Ma do: round((W - w) / 2).

    >>> crop_offset(320, 240, 304, 228)
    (8, 6)
    """
    if out_width > width or out_height > height:
        raise DataError(f"crop: {out_width}x{out_height} does not fit in a {width}x{height} image")
    return int(round((width - out_width) / 2.0)), int(round((height - out_height) / 2.0))


@overload
def _crop(a: np.ndarray, x0: int, y0: int, w: int, h: int) -> np.ndarray: ...
@overload
def _crop(a: np.ndarray | None, x0: int, y0: int, w: int, h: int) -> np.ndarray | None: ...
def _crop(a: np.ndarray | None, x0: int, y0: int, w: int, h: int) -> np.ndarray | None:
    return None if a is None else np.ascontiguousarray(a[y0:y0 + h, x0:x0 + w])


def center_crop(
    rgb: np.ndarray,
    depth: np.ndarray | None,
    labels: np.ndarray | None,
    intrinsics: Intrinsics,
    width: int,
    height: int,
    crop_intrinsics: Intrinsics | None = None,
) -> tuple[np.ndarray, np.ndarray | None, np.ndarray | None, Intrinsics]:
    """Centre-crop RGB (H×W×3), depth and labels (H×W, either may be None) to width×height pixels.

    The intrinsics are shifted by the crop offset, or replaced by `crop_intrinsics`
    when given (e.g. the published `ma_et_al_crop`; its size must be width×height).
    """
    h_in, w_in = rgb.shape[:2]
    x0, y0 = crop_offset(w_in, h_in, width, height)
    k = intrinsics.cropped(x0, y0, width, height) if crop_intrinsics is None else crop_intrinsics
    if (k.width, k.height) != (width, height):
        raise DataError(f"crop intrinsics: size {k.width}x{k.height} does not match the crop {width}x{height}")
    return (_crop(rgb, x0, y0, width, height), _crop(depth, x0, y0, width, height),
            _crop(labels, x0, y0, width, height), k)


def resize_nearest_half(a: np.ndarray | None) -> np.ndarray | None:
    """Nearest-neighbour resize by 0.5 (PIL convention: output u takes input 2u+1).

    >>> resize_nearest_half(np.arange(16).reshape(4, 4)).tolist()
    [[5, 7], [13, 15]]
    """
    return None if a is None else np.ascontiguousarray(a[1::2, 1::2])


def ma_intrinsics(intrinsics: Intrinsics) -> Intrinsics:
    """304×228 intrinsics derived from 640×480 ones as the published protocol does (×0.5, − crop offset).

    >>> k = ma_intrinsics(Intrinsics(518.8579, 519.4696, 325.5824, 253.7362, 640, 480))
    >>> round(k.fx, 3), round(k.cx, 3), round(k.cy, 3), (k.width, k.height)
    (259.429, 154.791, 120.868, (304, 228))
    """
    if (intrinsics.width, intrinsics.height) != MA_INPUT_SIZE:
        raise DataError(
            "intrinsics: the Ma et al. NYU transform needs 640x480 intrinsics, got "
            f"{intrinsics.width}x{intrinsics.height}"
        )
    half = Intrinsics(intrinsics.fx * 0.5, intrinsics.fy * 0.5, intrinsics.cx * 0.5, intrinsics.cy * 0.5,
                      *MA_RESIZED_SIZE)
    return half.cropped(*MA_CROP_OFFSET, *MA_CROP_SIZE)


def ma_nyu_transform(
    rgb: np.ndarray,
    depth: np.ndarray | None,
    labels: np.ndarray | None,
    intrinsics: Intrinsics,
    eval_intrinsics: Intrinsics | None = None,
) -> tuple[np.ndarray, np.ndarray | None, np.ndarray | None, Intrinsics]:
    """Ma et al.'s NYU evaluation transform: 640×480 → nearest ×0.5 → centre crop 304×228.

    `rgb` is 480×640×3, `depth` (metres) and `labels` 480×640 or None. Returns the
    cropped arrays and the 304×228 intrinsics: `eval_intrinsics` when given (the
    `ma_et_al_eval` entry of intrinsics.json), else `ma_intrinsics(intrinsics)`.
    """
    h, w = rgb.shape[:2]
    if (w, h) != MA_INPUT_SIZE:
        raise DataError(f"rgb: the Ma et al. NYU transform expects a 640x480 image, got {w}x{h}")
    for a, what in ((depth, "depth"), (labels, "labels")):
        if a is not None and a.shape[:2] != (h, w):
            raise DataError(f"{what}: size {a.shape[1]}x{a.shape[0]} does not match the RGB image {w}x{h}")
    k = ma_intrinsics(intrinsics) if eval_intrinsics is None else eval_intrinsics
    small = [resize_nearest_half(a) for a in (rgb, depth, labels)]
    x0, y0 = MA_CROP_OFFSET
    cw, ch = MA_CROP_SIZE
    if (k.width, k.height) != MA_CROP_SIZE:
        raise DataError(f"ma_et_al_eval intrinsics: size {k.width}x{k.height}, expected 304x228")
    r, d, lab = (_crop(a, x0, y0, cw, ch) for a in small)
    assert r is not None  # the RGB image is never None
    return r, d, lab, k


def kitti_crop_offset(width: int, height: int) -> tuple[int, int]:
    """(x0, y0) of KITTI's bottom-centre 1216×352 crop in a width×height frame.

    >>> kitti_crop_offset(1242, 375), kitti_crop_offset(1216, 352)
    ((13, 23), (0, 0))
    """
    cw, ch = KITTI_CROP_SIZE
    if width < cw or height < ch:
        raise DataError(f"crop: the KITTI {cw}x{ch} crop does not fit in a {width}x{height} image")
    return int(round((width - cw) / 2.0)), height - ch


def kitti_crop(
    rgb: np.ndarray, depth: np.ndarray | None, labels: np.ndarray | None, intrinsics: Intrinsics,
) -> tuple[np.ndarray, np.ndarray | None, np.ndarray | None, Intrinsics]:
    """KITTI's bottom-centre 1216×352 crop of RGB, depth and labels (either may be None) and the shifted intrinsics."""
    h, w = rgb.shape[:2]
    x0, y0 = kitti_crop_offset(w, h)
    cw, ch = KITTI_CROP_SIZE
    return (_crop(rgb, x0, y0, cw, ch), _crop(depth, x0, y0, cw, ch), _crop(labels, x0, y0, cw, ch),
            intrinsics.cropped(x0, y0, cw, ch))


def protocol_size(protocol: str, width: int, height: int) -> tuple[int, int]:
    """(width, height) of the smallest frame `apply_protocol` can make of a `width`×`height` image (whatever the
    dataset: NYU-like or not), for a size check before the image is decoded.

    >>> protocol_size("kitti", 30000, 30000), protocol_size("kitti", 100, 50), protocol_size("auto", 640, 480)
    ((1216, 352), (100, 50), (304, 228))
    >>> protocol_size("none", 640, 480)
    (640, 480)
    """
    if protocol == "kitti":
        fits = width >= KITTI_CROP_SIZE[0] and height >= KITTI_CROP_SIZE[1]
        return KITTI_CROP_SIZE if fits else (width, height)  # a frame it does not fit is the loader's to refuse
    if protocol != "none" and (width, height) in (MA_INPUT_SIZE, MA_RESIZED_SIZE):
        return MA_CROP_SIZE
    return width, height


def protocol_sparse(protocol: str, nyu_like: bool, sparse: np.ndarray | None) -> np.ndarray | None:
    """A given sparse map (H×W metres) through the same protocol as its frame (see `apply_protocol`).

    Crops slice it; the Ma et al. halving moves each sample to the output pixel
    that covers it (u // 2, v // 2) instead of dropping the 3 in 4 that a
    nearest resize would miss. Where two samples meet, the nearer one is kept.
    """
    if sparse is None or protocol == "none" or (protocol == "auto" and not nyu_like):
        return sparse
    h, w = sparse.shape
    if protocol == "kitti":
        x0, y0 = kitti_crop_offset(w, h)
        return _crop(sparse, x0, y0, *KITTI_CROP_SIZE)
    if (w, h) == MA_INPUT_SIZE:
        v, u = np.nonzero(sparse > 0)
        d = sparse[v, u]
        order = np.argsort(-d, kind="stable")  # far first, so the nearest sample is written last and wins
        half = np.zeros((MA_RESIZED_SIZE[1], MA_RESIZED_SIZE[0]), np.float32)
        half[v[order] // 2, u[order] // 2] = d[order]
        x0, y0 = MA_CROP_OFFSET
        return _crop(half, x0, y0, *MA_CROP_SIZE)
    if (w, h) == MA_RESIZED_SIZE:
        x0, y0 = crop_offset(w, h, *MA_CROP_SIZE)
        return _crop(sparse, x0, y0, *MA_CROP_SIZE)
    return sparse


def apply_protocol(
    protocol: str,
    nyu_like: bool,
    rgb: np.ndarray,
    depth: np.ndarray | None,
    labels: np.ndarray | None,
    intrinsics: Intrinsics,
    eval_intrinsics: Intrinsics | None = None,
    crop_intrinsics: Intrinsics | None = None,
    name: str = "frame",
) -> tuple[np.ndarray, np.ndarray | None, np.ndarray | None, Intrinsics]:
    """Apply an `open_dataset` protocol to one frame.

    "none" (or "auto" on a non-NYU dataset) returns the arrays unchanged. Otherwise a
    640×480 frame gets `ma_nyu_transform` (with `eval_intrinsics`), a 320×240 frame
    the 304×228 centre crop (with `crop_intrinsics`); any other size is left as is
    under "auto" and is a DataError under "ma". "kitti" gives every frame the
    KITTI bottom-centre 1216×352 crop (`kitti_crop`).
    """
    if protocol == "kitti":
        h, w = rgb.shape[:2]
        if w < KITTI_CROP_SIZE[0] or h < KITTI_CROP_SIZE[1]:  # the frame's file in the message, not only "crop"
            raise DataError(f"{name}: protocol 'kitti': the KITTI {KITTI_CROP_SIZE[0]}x{KITTI_CROP_SIZE[1]} crop does "
                            f"not fit in a {w}x{h} image")
        return kitti_crop(rgb, depth, labels, intrinsics)
    if protocol == "none" or (protocol == "auto" and not nyu_like):
        return rgb, depth, labels, intrinsics
    h, w = rgb.shape[:2]
    if (w, h) == MA_INPUT_SIZE:
        return ma_nyu_transform(rgb, depth, labels, intrinsics, eval_intrinsics)
    if (w, h) == MA_RESIZED_SIZE:
        return center_crop(rgb, depth, labels, intrinsics, *MA_CROP_SIZE, crop_intrinsics=crop_intrinsics)
    if protocol == "ma":
        raise DataError(f"{name}: protocol 'ma' needs 640x480 or 320x240 NYU frames, got {w}x{h}")
    return rgb, depth, labels, intrinsics
