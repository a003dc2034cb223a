"""Build a `Frame` from files given on the command line or in a pipeline's `inputs`."""
from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from depthkit.camera import Intrinsics
from depthkit.errors import DataError, UsageError
from depthkit.frame import Frame
from depthkit.io.images import (
    DEFAULT_MAX_DEPTH,
    parse_scale,
    read_depth,
    read_labels,
    read_rgb,
    warn_exif_orientation,
)
from depthkit.io.points import points_to_sparse, read_sparse

#: Default of `--max-pixels`: larger images are refused before any work (about 2560x1600).
DEFAULT_MAX_PIXELS = 4_000_000
#: Peak memory of the mesh pipelines (samples/room.yaml), measured on synthetic rooms of 0.08-1.2 MP:
#: about 0.35 GB of libraries plus 430 MB per megapixel.
BASE_GB, GB_PER_MEGAPIXEL = 0.35, 0.43


def load_frame(
    rgb: str | Path,
    sparse: str | Path | None,
    intrinsics: str | Path,
    gt: str | Path | None = None,
    labels: str | Path | None = None,
    sparse_scale: float | str | None = None,
    gt_scale: float | str | None = None,
    name: str | None = None,
    max_depth: float | None = DEFAULT_MAX_DEPTH,
    max_pixels: int | None = DEFAULT_MAX_PIXELS,
    max_side: int | None = None,
    sampling: dict[str, Any] | None = None,
    original_size: tuple[int, int] | list[int] | None = None,
) -> Frame:
    """Read and check every input; errors name the file and what was expected.

    `max_depth` (metres): a deeper sample or ground-truth value is refused (a wrong
    scale, usually). `max_side` (pixels): shrink every input so the longer image side
    is at most this (intrinsics and samples follow). `max_pixels`: an image larger
    than this after `max_side` is refused before any work, with a memory estimate.
    `sampling` (see `depthkit.sampling.draw_samples`: sampler, samples, seed and
    options) draws the sparse input from `gt` instead of reading `sparse`, at the
    full input size; sampler "dataset" keeps `sparse` (capped at `samples`). The
    settings go to `frame.aux["sampling"]`. `original_size` ([width, height]): the size the inputs had before an
    earlier --max-side shrank them to these files (a run folder's pipeline.yaml): a stage's file of that size
    (predict.file, segment.labels' path) is shrunk to the frame, as in that run.
    """
    from depthkit.sampling import draw_samples, sampling_record

    for value, option in ((sparse_scale, "--sparse-scale"), (gt_scale, "--gt-scale")):
        parse_scale(value, option=option)  # a bad setting is a usage error, before any file is read
    check_scales_apply(sparse, sparse_scale, gt, gt_scale)
    def refuse_too_large(shape: tuple[int, int]) -> None:  # before decoding: a huge image fails in a second
        resized, f = resized_shape(shape, max_side)
        check_image_size(resized, str(rgb), max_pixels, resized=f is not None)

    orientation: list[int | None] = []
    image = read_rgb(rgb, refuse_too_large, orientation=orientation)
    h0, w0 = image.shape[:2]
    if min(h0, w0) < 2:
        raise DataError(f"{rgb}: image is {w0}x{h0}; depth completion needs at least 2x2 pixels")
    lens: list = []  # (field, coefficients) of a lens distortion the intrinsics file gives
    k = Intrinsics.from_json(intrinsics, distortion=lens)
    if (k.width, k.height) != (w0, h0):
        raise DataError(f"{intrinsics}: intrinsics are for {k.width}x{k.height} but the RGB image {rgb} is {w0}x{h0}")
    (h, w), factor = resized_shape((h0, w0), max_side)
    check_image_size((h, w), str(rgb), max_pixels, resized=factor is not None)
    stats: dict = {}
    settings = dict(sampling or {})
    sampler = settings.pop("sampler", None) or "dataset"
    sp = None
    subpixel: list = []  # a point list's sub-pixel (u, v, depth), undistorted before rounding
    if sampler == "dataset":
        if sparse is None:
            raise UsageError("missing input: --sparse (or --sampler random|lidar|keypoints with --gt to draw samples)")
        sp = read_sparse(sparse, (h0, w0), sparse_scale, max_depth=max_depth, stats=stats,
                         points=subpixel if lens else None)
    elif gt is None:
        raise UsageError(f"--sampler {sampler}: needs --gt (the samples are drawn from ground truth)")
    def same_size(path: str | Path, what: str):  # the readers check the header before decoding, and the array
        def check(found: tuple[int, int]) -> None:
            if tuple(found) != (h0, w0):
                raise DataError(f"{path}: {what} size {found[1]}x{found[0]} does not match the RGB image {w0}x{h0}")
        return check

    gt_arr = None
    if gt is not None:
        gt_same = same_size(gt, "ground-truth")
        gt_arr = read_depth(gt, gt_scale, what="ground-truth depth", max_depth=max_depth, scale_flag="--gt-scale",
                            check_size=gt_same)
        check_gt_depth(gt_arr, str(gt))
    lab = None
    if labels is not None:
        lab_same = same_size(labels, "label")
        lab = read_labels(labels, check_size=lab_same)
    log: dict = {}
    if lens:
        image, sp, gt_arr, lab, log["undistorted"] = undistort_inputs(image, sp, gt_arr, lab, k, lens[0],
                                                                      str(intrinsics), str(sparse),
                                                                      points=subpixel[0] if subpixel else None)
    if sp is not None and gt_arr is not None:
        ratio = warn_scale_disagreement(sp, gt_arr, str(sparse), str(gt), sparse_scale, gt_scale)
        if ratio is not None:
            log["scale_disagreement"] = round(ratio, 4)
    samples, seed = settings.pop("samples", None), int(settings.pop("seed", 0) or 0)
    noise = settings.pop("noise", None)
    if sampler != "dataset" or samples is not None:
        drawn_from = gt_arr if gt_arr is not None else sp
        assert drawn_from is not None  # --gt was read, or --sparse for the dataset sampler
        sp = draw_samples(sampler, drawn_from, rgb=image, intrinsics=k,
                          given=sp if sampler == "dataset" else None, samples=samples, seed=seed,
                          source=str(sparse or gt), image=str(rgb), **settings)
    assert sp is not None  # read from --sparse or drawn above
    noise_info: dict = {}
    if noise:
        from depthkit.noise import apply_noise

        sp = apply_noise(sp, noise, seed=seed, gt=gt_arr, intrinsics=k, info=noise_info)
        if not np.any(sp > 0):
            raise DataError(f"--noise {noise}: no sample is left")
        if sampler == "dataset":
            from depthkit.noise import note_real_input

            note_real_input(noise)
    if factor is not None:
        image, sp, gt_arr, lab, k = resize_inputs(image, sp, gt_arr, lab, k, (h, w), source=str(sparse))
        log["resized"] = {"from": [w0, h0], "to": [w, h]}
    note_original_size(log, original_size, (w, h))
    if stats.get("duplicates"):
        log["sparse_duplicates_averaged"] = stats["duplicates"]
    frame = Frame(rgb=image, sparse=sp, intrinsics=k, gt=gt_arr, gt_labels=lab, name=name or frame_name(rgb))
    frame.log.update(log)
    if noise_info and factor is None:
        frame.aux["noise_outliers"] = noise_info["outliers"]
    png_scale = gt_scale if gt is not None and gt_scale is not None else sparse_scale
    if png_scale is not None:  # outputs keep the inputs' depth-PNG convention
        frame.aux["depth_png_scale"] = parse_scale(png_scale)
    if sampling:
        frame.aux["sampling"] = sampling_record(sampler, samples, seed, **settings, noise=noise)
    warn_exif_orientation(rgb, orientation[0] if orientation else None)  # only once every input is read
    return frame


def check_gt_depth(gt: np.ndarray, source: str) -> None:
    """DataError when a ground-truth map holds no depth: metrics, error.png and gt-drawn samples would all be
    silently missing."""
    if not (gt > 0).any():
        raise DataError(f"{source}: holds no ground-truth depth (every value is 0, which means 'no value')")


def check_scales_apply(sparse: Any, sparse_scale: float | str | None, gt: Any, gt_scale: float | str | None,
                       flags: tuple[str, str] = ("--sparse-scale", "--gt-scale")) -> None:
    """UsageError for a depth scale given with a file it does not apply to, a point list or a float .npy (both
    metres): it was ignored without a word (a .npy of centimetres with --sparse-scale 100 read as 150 m).
    `flags`: the names of the two settings (the API's keywords)."""
    from depthkit.io.images import is_float_npy
    from depthkit.io.points import is_point_list

    for path, scale, flag, role in ((sparse, sparse_scale, flags[0], "sparse"), (gt, gt_scale, flags[1], "gt")):
        if scale is None or not isinstance(path, (str, Path)):
            continue
        if role == "sparse" and is_point_list(path):
            what = "a point list, whose depths are metres"
        elif is_float_npy(Path(path)):
            what = "a float .npy, whose values are metres"
        else:
            continue
        got = f"{flag} {scale}" if flag.startswith("--") else f"{flag}={scale!r}"
        raise UsageError(f"{flag}: only applies to a depth PNG or an integer .npy; {path} is {what} (drop {flag}, "
                         f"or save the depths in metres), got {got}")


#: `warn_scale_disagreement` speaks when the median ground truth ÷ sample ratio is outside 1/x … x.
SCALE_WARN_RATIO = 1.25
#: ... at this many shared pixels at least.
SCALE_WARN_MIN_PIXELS = 10


def _takes_scale(path: str | None) -> bool:
    """Whether the depth file `path` is read at a depth scale (a PNG, an integer .npy; None: an array)."""
    from depthkit.io.images import is_float_npy
    from depthkit.io.points import is_point_list

    return path is not None and Path(path).is_file() and not is_point_list(path) and not is_float_npy(Path(path))


def warn_scale_disagreement(sparse: np.ndarray, gt: np.ndarray, sparse_path: str | None, gt_path: str | None,
                            sparse_scale: float | str | None, gt_scale: float | str | None,
                            flags: tuple[str, str] = ("--sparse-scale", "--gt-scale")) -> float | None:
    """The median gt ÷ sample ratio at the pixels both hold, with one warning line when it is far from 1; else None.

    H×W metres both. A sensor agrees with its own ground truth to a few per cent (KITTI's velodyne_raw:
    median 1.00), so a ratio past `SCALE_WARN_RATIO` is nearly always a depth PNG read at the wrong scale
    (a KITTI PNG, 1/256 m, read as millimetres is ×3.9 off) — or samples in other units (an SfM model), where
    the metrics mean nothing either. Where another named scale (`DEPTH_SCALES`) of one PNG makes them agree
    within 3 %, the line names it. Only a warning: the completion itself is right in the samples' units.
    A path None is an array (the API's; named by its argument). `flags`: the names of the two scale settings.
    """
    import logging

    from depthkit.arrays import median_ratio
    from depthkit.io.images import DEPTH_SCALES

    ratio = median_ratio(gt, sparse, SCALE_WARN_MIN_PIXELS)
    if ratio is None or 1 / SCALE_WARN_RATIO <= ratio <= SCALE_WARN_RATIO:
        return None
    fixes = []
    for path, flag, current, implied in ((sparse_path, flags[0], sparse_scale, lambda a: a / ratio),
                                         (gt_path, flags[1], gt_scale, lambda a: a * ratio)):
        if not _takes_scale(path):
            continue
        now = parse_scale(current)
        want = implied(now)
        for name, value in DEPTH_SCALES.items():
            if value != now and abs(value / want - 1) < 0.03:
                fixes.append(f"{flag} {name} ({value:g})" if flag.startswith("--") else f"{flag}={name!r} ({value:g})")
                break
    hint = f"; {' or '.join(fixes)} would make them agree" if fixes else ""
    logging.getLogger("depthkit").warning(
        "%s vs %s: at the %d pixels both hold the ground truth is %.3g× the samples (median); their depth scales "
        "disagree (check %s and %s)%s", sparse_path or "sparse", gt_path or "gt",
        int(((sparse > 0) & (gt > 0)).sum()), ratio, flags[0], flags[1], hint)
    return ratio


def undistort_inputs(rgb: np.ndarray, sparse: np.ndarray | None, gt: np.ndarray | None, labels: np.ndarray | None,
                     k: Intrinsics, lens: tuple[str, np.ndarray], source: str, sparse_source: str,
                     points: np.ndarray | None = None):
    """Every input moved onto the pinhole camera of the same `k` (see `depthkit.distortion`): (rgb, sparse, gt,
    labels, record). `lens` is the (field, coefficients) of the intrinsics file `source`; a warning says so.
    `points`: the sub-pixel N×3 (u, v, depth) the samples of `sparse` were rounded from (a point list), undistorted
    from there."""
    import logging

    from depthkit.distortion import check_coefficients, undistort_image, undistort_sparse, undistortion_maps

    field, coeffs = lens
    check_coefficients(k, coeffs, source, field)
    maps = undistortion_maps(k, coeffs)
    rgb = undistort_image(rgb, maps, nearest=False)
    gt = None if gt is None else undistort_image(gt, maps, nearest=True)
    labels = None if labels is None else undistort_image(labels, maps, nearest=True)
    dropped = 0
    if sparse is not None:
        sparse, dropped = undistort_sparse(sparse, k, coeffs, points=points)
        if not np.any(sparse > 0):
            raise DataError(f"{sparse_source}: no sample lands inside the image once undistorted ({source} field "
                            f"'{field}')")
    note = f"; {dropped} sample(s) land outside the undistorted image and are dropped" if dropped else ""
    logging.getLogger("depthkit").warning(
        "%s: lens distortion '%s' (%s) is undone: the inputs are resampled onto the pinhole camera of the same "
        "fx, fy, cx, cy, and every output is in that camera%s", source, field, ", ".join(f"{c:g}" for c in coeffs),
        note)
    return rgb, sparse, gt, labels, {"field": field, "coefficients": [float(c) for c in coeffs],
                                     "samples_dropped": dropped}


def resize_factor(shape: tuple[int, int], max_side: int | None) -> float | None:
    """The scale that brings the longer side of `shape` (H, W) down to `max_side`; None when none is needed."""
    if max_side is None:
        return None
    if isinstance(max_side, bool) or not isinstance(max_side, (int, np.integer)) or max_side < 2:
        raise UsageError(f"--max-side: must be an integer of at least 2 pixels, got {max_side!r}")
    longest = max(shape)
    return None if longest <= max_side else max_side / longest


def resized_shape(shape: tuple[int, int], max_side: int | None) -> tuple[tuple[int, int], float | None]:
    """(H, W) after `--max-side` (each side at least 2 px) and the scale used (None: unchanged)."""
    factor = resize_factor(shape, max_side)
    if factor is None:
        return shape, None
    return (max(2, round(shape[0] * factor)), max(2, round(shape[1] * factor))), factor


def check_image_size(shape: tuple[int, int], source: str, max_pixels: int | None, resized: bool = False) -> None:
    """DataError before any work when an H×W image has more than `max_pixels` pixels, with a memory estimate."""
    if max_pixels is None:
        return
    if isinstance(max_pixels, bool) or not isinstance(max_pixels, (int, np.integer)) or max_pixels < 1:
        raise UsageError(f"--max-pixels: must be a positive integer, got {max_pixels!r}")
    h, w = shape
    n = h * w
    if n <= max_pixels:
        return
    mp = n / 1e6
    gb = BASE_GB + GB_PER_MEGAPIXEL * mp
    side = fitting_side(shape, max_pixels)
    what = "after --max-side " if resized else ""
    shrink = f"pass --max-side {side} to shrink the inputs, or" if side is not None else \
        f"no --max-side fits {max_pixels} pixels (the smallest image is 2x2); pass"
    raise DataError(f"{source}: {what}{w}x{h} is {mp:.3g} megapixels, above --max-pixels {max_pixels} (a mesh "
                    f"pipeline needs about {gb:.1f} GB of memory and ~10 s per megapixel); {shrink} "
                    f"--max-pixels {n} to run it as it is")


def fitting_side(shape: tuple[int, int], max_pixels: int) -> int | None:
    """The largest `--max-side` (≥ 2) that brings an H×W image to at most `max_pixels` pixels; None when none does.

    >>> fitting_side((3000, 4000), 4_000_000), fitting_side((36, 48), 3)
    (2309, None)
    """
    h, w = shape
    longest = max(h, w)
    side = min(longest, int((max_pixels / (h * w)) ** 0.5 * longest) + 1)
    while side >= 2:
        f = side / longest
        if max(2, round(h * f)) * max(2, round(w * f)) <= max_pixels:
            return side
        side -= 1
    return None


def resize_inputs(rgb: np.ndarray, sparse: np.ndarray, gt: np.ndarray | None, labels: np.ndarray | None,
                  k: Intrinsics, shape: tuple[int, int], source: str = "sparse"):
    """Every input at the new size `shape` (H, W): RGB area-averaged, ground truth and labels nearest,
    samples moved to the pixel holding their centre (several on one pixel averaged), intrinsics scaled."""
    import cv2

    h0, w0 = rgb.shape[:2]
    h, w = shape
    sx, sy = w / w0, h / h0
    rgb2 = cv2.resize(rgb, (w, h), interpolation=cv2.INTER_AREA)
    v, u = np.nonzero(sparse > 0)
    pts = np.stack([(u + 0.5) * sx - 0.5, (v + 0.5) * sy - 0.5, sparse[v, u]], axis=1)
    sp2 = points_to_sparse(pts, (h, w), source=source, warn=False)
    gt2 = None if gt is None else resize_nearest(gt, shape)
    lab2 = None if labels is None else resize_nearest(labels, shape)
    cx = min(max((k.cx + 0.5) * sx - 0.5, -0.5), float(w))  # Intrinsics' range: -0.5 (pixel 0's edge) .. W
    cy = min(max((k.cy + 0.5) * sy - 0.5, -0.5), float(h))
    k2 = Intrinsics(k.fx * sx, k.fy * sy, cx, cy, w, h)
    return rgb2, sp2, gt2, lab2, k2


def resize_nearest(array: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """H0×W0 `array` at `shape` (H, W): each pixel takes the input pixel holding its centre (depth, labels)."""
    h0, w0 = array.shape[:2]
    h, w = shape
    rows = np.clip(np.floor((np.arange(h) + 0.5) * h0 / h).astype(np.int64), 0, h0 - 1)
    cols = np.clip(np.floor((np.arange(w) + 0.5) * w0 / w).astype(np.int64), 0, w0 - 1)
    return np.ascontiguousarray(array[rows][:, cols])


def at_frame_size(array: np.ndarray, resized: dict | None, shape: tuple[int, int]) -> np.ndarray:
    """`array` resized nearest to `shape` (H, W) when it has the size the inputs had before `--max-side` shrank
    them (`resized`: a frame's `log["resized"]`, {"from": [W0, H0], "to": [W, H]}); else `array` as it is."""
    if resized and tuple(array.shape[:2]) == (resized["from"][1], resized["from"][0]) \
            and tuple(array.shape[:2]) != tuple(shape):
        return resize_nearest(array, shape)
    return array


def note_original_size(log: dict, original_size: tuple[int, int] | list[int] | None, size: tuple[int, int]) -> None:
    """`log["resized"]` for the rerun of a --max-side run's folder (its pipeline.yaml's `original_size` [W0, H0],
    the frame `size` (W, H)): a stage's file of the original size is shrunk to the frame, as in that run."""
    if original_size is not None and tuple(original_size) != tuple(size):
        log["resized"] = {"from": [int(n) for n in original_size], "to": list(size)}


def resized_note(resized: dict | None) -> str:
    """' (48x36 before --max-side)' for a frame's `log["resized"]`, '' when it was not shrunk (for messages)."""
    return f" ({resized['from'][0]}x{resized['from'][1]} before --max-side)" if resized else ""


def frame_name(rgb: str | Path) -> str:
    """A readable frame name: the RGB file's stem, or its folder's name for generic stems like `rgb`.

    >>> frame_name("samples/room/rgb.png"), frame_name("nyu/rgb/0001.png")
    ('room', '0001')
    """
    path = Path(rgb)
    if path.stem.lower() in ("rgb", "image", "color", "colour", "img") and path.parent.name:
        return path.parent.name
    return path.stem
