"""Sparse samplers: plain functions on arrays that turn ground truth into the sparse input a sensor would give.

| sampler     | function            | pattern                                                                  |
|-------------|---------------------|--------------------------------------------------------------------------|
| `random`    | `sample_sparse`     | exactly N valid pixels, uniformly at random (Ma et al.; the default)     |
| `dataset`   | `sample_dataset`    | the dataset's own sparse input (KITTI `velodyne_raw`, a `sparse/` folder) |
| `lidar`     | `sample_lidar`      | an N-beam spinning LiDAR: the rows its beams hit, at its azimuth step    |
| `keypoints` | `sample_keypoints`  | N image corners (OpenCV FAST or ORB) that have valid depth, as SLAM/VIO  |

Every function returns an H×W float32 map in metres (0 = no sample) holding the
ground truth at the chosen pixels, and is deterministic for a given seed.
`draw_samples(sampler, ...)` dispatches by name; `Sample.to_frame(sampler=...)`
and the training data call it.
"""
from __future__ import annotations

import math
from typing import Any

import numpy as np

from depthkit.camera import Intrinsics
from depthkit.errors import DataError, UsageError

#: Sampler names accepted by `draw_samples` and `--sampler`.
SAMPLERS: tuple[str, ...] = ("random", "dataset", "lidar", "keypoints")

#: Velodyne HDL-64E (the KITTI sensor): elevation span of its 64 beams (degrees, +up) and azimuth step at 10 Hz.
HDL64_ELEVATION_DEG: tuple[float, float] = (-24.9, 2.0)
HDL64_AZIMUTH_STEP_DEG: float = 0.08

#: Keypoint detectors of `sample_keypoints`.
DETECTORS: tuple[str, ...] = ("fast", "orb")


def _check_gt(gt: np.ndarray) -> np.ndarray:
    from depthkit.arrays import plain_array

    if isinstance(gt, (str, bytes)) or hasattr(gt, "__fspath__"):
        raise DataError(f"sampling: expected an H×W ground-truth array of metres, got {type(gt).__name__} (read a "
                        "file with depthkit.io.images.read_depth first)")
    a = plain_array(gt, "sampling", "an H×W ground-truth array of metres", fill=0.0)
    if a.dtype.kind not in "iuf":
        raise DataError(f"sampling: expected an H×W ground-truth array of metres (numbers), got dtype {a.dtype}")
    gt = a.astype(np.float32)
    if gt.ndim != 2 or gt.size == 0:  # 0×0 reached OpenCV's cvtColor assertion in sample_keypoints
        raise DataError(f"sampling: expected an H×W ground truth, got shape {gt.shape}")
    return gt


def _valid(gt: np.ndarray, valid: np.ndarray | None) -> np.ndarray:
    ok = (gt > 0) & np.isfinite(gt)
    if valid is not None:
        mask = np.asarray(valid) if not isinstance(valid, (str, bytes)) else None
        if mask is None or mask.shape != gt.shape or mask.dtype.kind not in "biuf":
            got = f"shape {mask.shape}" if mask is not None else type(valid).__name__
            raise UsageError(f"valid: expected an H×W mask of the ground truth's size {gt.shape[1]}x{gt.shape[0]}, "
                             f"got {got}")
        ok &= mask.astype(bool)
    return ok


def too_few_pixels(n: int, have: int) -> DataError:
    """The error of a frame with fewer valid ground-truth pixels than `n` samples: "only 1 valid pixel" (was
    "1 valid pixels"), "no valid pixel" (was "only 0 valid pixels")."""
    has = "no valid pixel" if have == 0 else f"only {have} valid pixel{'' if have == 1 else 's'}"
    return DataError(f"sampling: asked for {n} sample{'' if n == 1 else 's'} but the ground truth has {has}")


def check_seed(seed: Any) -> int:
    """`seed` as a Python int: an integer ≥ 0 (numpy's generators take no negative seed), never a bool or None."""
    if isinstance(seed, (bool, np.bool_)) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise UsageError(f"seed: expected an integer ≥ 0, got {seed!r}")
    return int(seed)


def _check_count(n: Any, what: str = "samples") -> int:
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n <= 0:
        raise UsageError(f"{what}: expected a positive integer, got {n!r}")
    return int(n)


def _keep_at_most(flat_idx: np.ndarray, cap: int | None, rng: np.random.Generator) -> np.ndarray:
    """`flat_idx` itself, or `cap` of its entries drawn without replacement (sorted)."""
    if cap is None or flat_idx.size <= cap:
        return flat_idx
    return np.sort(rng.choice(flat_idx, size=cap, replace=False))


def _sparse_at(gt: np.ndarray, flat_idx: np.ndarray) -> np.ndarray:
    out = np.zeros_like(gt, dtype=np.float32)
    out.flat[flat_idx] = gt.flat[flat_idx]
    return out


def sample_sparse(gt: np.ndarray, n: int, seed: int = 0, valid: np.ndarray | None = None) -> np.ndarray:
    """H×W float32 sparse map holding `gt` at exactly `n` random valid pixels (gt > 0), 0 elsewhere.

    The pixels are drawn without replacement by `numpy.random.default_rng(seed)`, so
    the same (gt, n, seed) always gives the same samples.

    >>> s = sample_sparse(np.ones((10, 10)), 7, seed=0)
    >>> int((s > 0).sum())
    7
    """
    gt = _check_gt(gt)
    n = _check_count(n)
    seed = check_seed(seed)
    idx = np.flatnonzero(_valid(gt, valid))
    if idx.size < n:
        raise too_few_pixels(n, idx.size)
    rng = np.random.default_rng(seed)
    chosen = rng.choice(idx, size=n, replace=False)
    return _sparse_at(gt, chosen)


#: What a dataset kind's own sparse input is, for the line when it has none: (what is missing, a way to get samples
#: other than a sampler). A TUM or Open3D sequence never has one: its samples come from a point map or a sampler.
_OWN_SPARSE: dict[str, tuple[str, str]] = {
    "tum": ("a TUM RGB-D sequence holds dense depth only",
            "project a point map with --sparse-map MAP.ply (posed by its groundtruth.txt, or --poses FILE), or "),
    "open3d": ("an Open3D dataset holds dense depth only",
               "project a point map with --sparse-map MAP.ply --poses TRAJECTORY, or "),
    "nyu": ("expected a sparse/ folder beside rgb/; NYU frames hold dense depth only", ""),
    "folder": ("expected a sparse/ folder beside rgb/", ""),
    "kitti": ("expected velodyne_raw/, KITTI's projected LiDAR", ""),
}


def own_sparse_hint(kind: str | None) -> tuple[str, str]:
    """(why, remedy) for a dataset of `kind` without a sparse input of its own: the parenthesis of the refusal and
    what to do before "use --sampler random, lidar or keypoints" (empty, or ending in ", or ")."""
    return _OWN_SPARSE.get(str(kind or ""), ("expected velodyne_raw/ or sparse/", ""))


def sample_dataset(sparse: np.ndarray | None, samples: int | None = None, seed: int = 0,
                   source: str = "dataset", kind: str | None = None) -> np.ndarray:
    """The dataset's own sparse input (H×W metres), or `samples` of its points drawn at random (seeded).

    `sparse` None (the dataset has no sparse input) is a DataError naming `source` and what a dataset of `kind`
    ("tum", "kitti", "folder", …) would need.
    """
    if sparse is None:
        why, remedy = own_sparse_hint(kind)
        raise DataError(f"--sampler dataset: {source} has no sparse input of its own ({why}); "
                        f"{remedy}use --sampler random, lidar or keypoints")
    sparse = _check_gt(sparse)
    seed = check_seed(seed)
    idx = np.flatnonzero(_valid(sparse, None))
    if idx.size == 0:
        raise DataError(f"--sampler dataset: the sparse input of {source} holds no samples (every value is 0)")
    cap = None if samples is None else _check_count(samples)
    return _sparse_at(sparse, _keep_at_most(idx, cap, np.random.default_rng(seed)))


#: Finest azimuth step of `sample_lidar` (degrees; the HDL-64E's is 0.08): finer adds azimuths, not pixels.
MIN_AZIMUTH_STEP_DEG = 0.001

#: Most LiDAR beams (scanners have 16 to 128; more rows than any image has is a typo, and a billion hangs).
MAX_BEAMS = 4096


def lidar_beam_angles(beams: int, elevation: tuple[float, float] = HDL64_ELEVATION_DEG) -> np.ndarray:
    """Elevation of each beam (radians, +up), evenly spaced over `elevation` = (lowest, highest) degrees, top first.

    >>> np.degrees(lidar_beam_angles(3, (-20.0, 0.0))).round(3).tolist()
    [0.0, -10.0, -20.0]
    """
    beams = _check_count(beams, "beams")
    if beams > MAX_BEAMS:
        raise UsageError(f"beams: expected a number of LiDAR beams in 1..{MAX_BEAMS}, got {beams}")
    try:
        if isinstance(elevation, (str, bytes)) or len(elevation) != 2:
            raise TypeError
        lo, hi = (float(elevation[0]), float(elevation[1]))
    except (TypeError, ValueError):
        raise UsageError(f"elevation: expected (LOW, HIGH) degrees, got {elevation!r}") from None
    if not (math.isfinite(lo) and math.isfinite(hi)) or not -90.0 < lo < hi < 90.0:
        raise UsageError(f"elevation: expected LOW,HIGH degrees with -90 < LOW < HIGH < 90, got {elevation!r}")
    if beams == 1:
        return np.radians(np.array([(lo + hi) / 2.0]))
    return np.radians(np.linspace(hi, lo, beams))


def check_lidar_view(intrinsics: Intrinsics, beams: int = 64,
                     elevation: tuple[float, float] = HDL64_ELEVATION_DEG, where: str = "the camera") -> None:
    """A UsageError naming --elevation when no beam of the LiDAR falls on the image, whatever the frame.

    A beam at elevation θ lands on row cy − fy·tan θ / cos φ, nearest the image's centre row at azimuth φ = 0:
    when its row at φ = 0 is outside the image, every row of the beam is. So
    the check depends only on the camera and the elevations (never refuses a pattern that would hit a pixel);
    before it every frame of a batch failed one by one with "the LiDAR hits no valid ground-truth pixel".
    """
    theta = lidar_beam_angles(beams, elevation)
    h, fy, cy = intrinsics.height, intrinsics.fy, intrinsics.cy
    rows = cy - fy * np.tan(theta)
    if np.any((rows >= -0.5) & (rows < h - 0.5)):
        return
    top = math.degrees(math.atan((cy + 0.5) / fy))
    bottom = -math.degrees(math.atan((h - 0.5 - cy) / fy))
    lo, hi = float(elevation[0]), float(elevation[1])
    span = f"{lo:g},{hi:g}"
    seen = f"the elevations {where} sees ({bottom:.1f}..{top:.1f} degrees, its vertical field of view)"
    if hi < bottom or lo > top:
        why = f"lies outside {seen}; give LOW,HIGH degrees that overlap them (the default is " \
              f"{HDL64_ELEVATION_DEG[0]:g},{HDL64_ELEVATION_DEG[1]:g})"
    else:
        why = (f"overlaps {seen}, but none of its {beams} beam{'s' if beams != 1 else ''} falls inside them; "
               "give more --beams or a narrower span")
    raise UsageError(f"--elevation {span}: no LiDAR beam falls on the image: the span {why}")


def sample_lidar(
    gt: np.ndarray,
    intrinsics: Any,
    beams: int = 64,
    elevation: tuple[float, float] = HDL64_ELEVATION_DEG,
    azimuth_step: float = HDL64_AZIMUTH_STEP_DEG,
    samples: int | None = None,
    seed: int = 0,
    valid: np.ndarray | None = None,
) -> np.ndarray:
    """A spinning LiDAR simulated from ground truth: H×W float32 metres, 0 where no return.

    `beams` lasers at elevations evenly spaced over `elevation` (degrees, lowest
    and highest; default the HDL-64E's −24.9°…+2° that KITTI uses), each firing
    every `azimuth_step` degrees (HDL-64E at 10 Hz: 0.08°). The sensor sits at
    the camera centre with its spin axis along the image's −y. A beam at
    elevation θ and azimuth φ hits pixel (u, v) = (cx + fx·tan φ, cy − fy·tan θ / cos φ),
    rounded: the slightly curved rows of KITTI's `velodyne_raw`. Returns the
    ground truth at those pixels where it is valid (a beam over a hole returns
    nothing). The seed sets the azimuth phase of the spin; `samples` caps the
    count (a seeded random subset of the returns).
    """
    gt = _check_gt(gt)
    h, w = gt.shape
    seed = check_seed(seed)
    if not isinstance(intrinsics, Intrinsics):
        if intrinsics is None:
            raise UsageError("intrinsics: the lidar sampler needs the camera intrinsics, got None")
        from depthkit.api import as_intrinsics

        intrinsics = as_intrinsics(intrinsics, (w, h))
    if (intrinsics.width, intrinsics.height) != (w, h):
        raise DataError(f"sampling: intrinsics are for {intrinsics.width}x{intrinsics.height}, ground truth is {w}x{h}")
    # 1e-300 was numpy's "ValueError: Maximum allowed size exceeded" (an array of 1e302 azimuths)
    if isinstance(azimuth_step, bool) or not isinstance(azimuth_step, (int, float)) \
            or not MIN_AZIMUTH_STEP_DEG <= azimuth_step < 10:
        raise UsageError(f"azimuth_step: expected degrees in [{MIN_AZIMUTH_STEP_DEG:g}, 10), got {azimuth_step!r}")
    theta = lidar_beam_angles(beams, elevation)
    rng = np.random.default_rng(seed)
    step = math.radians(float(azimuth_step))
    # azimuths covering the image's horizontal field of view, with a seeded phase
    phi_lo = math.atan2(-0.5 - intrinsics.cx, intrinsics.fx)
    phi_hi = math.atan2(w - 0.5 - intrinsics.cx, intrinsics.fx)
    phase = float(rng.uniform(0.0, step))
    phi = np.arange(math.floor(phi_lo / step) * step + phase, phi_hi + step, step)
    phi = phi[(phi > -math.pi / 2 + 1e-6) & (phi < math.pi / 2 - 1e-6)]
    u = intrinsics.cx + intrinsics.fx * np.tan(phi)                              # (A,)
    v = intrinsics.cy - intrinsics.fy * np.tan(theta)[:, None] / np.cos(phi)[None, :]  # (B, A)
    ui = np.broadcast_to(np.rint(u)[None, :], v.shape)
    vi = np.rint(v)
    inside = (ui >= 0) & (ui < w) & (vi >= 0) & (vi < h)
    flat = np.unique(vi[inside].astype(np.int64) * w + ui[inside].astype(np.int64))
    ok = _valid(gt, valid)
    flat = flat[ok.flat[flat]]
    if not inside.any():  # the camera's view, not its ground truth, is the reason: say so (a frame's DataError)
        try:
            check_lidar_view(intrinsics, beams, elevation)
        except UsageError as err:
            raise DataError(f"sampling: {err}") from None
    if flat.size == 0:
        raise DataError(f"sampling: the {beams}-beam LiDAR hits no valid ground-truth pixel "
                        f"(elevation {elevation[0]}..{elevation[1]} degrees)")
    cap = None if samples is None else _check_count(samples)
    return _sparse_at(gt, _keep_at_most(flat, cap, rng))


def _suppress_non_maxima(x: np.ndarray, y: np.ndarray, resp: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """Indices of the corners whose response is the strict maximum of their 3×3 neighbourhood.

    Equal responses (common on crisp synthetic images, where OpenCV's own
    suppression drops every tied corner) are broken by raster order.
    """
    import cv2

    h, w = shape
    score = np.zeros((h, w), np.float64)
    xi, yi = x.astype(np.int64), y.astype(np.int64)
    raster = (yi * w + xi).astype(np.float64)
    score[yi, xi] = resp + 1.0 + 0.5 * (1.0 - raster / float(h * w))  # ties: the earlier pixel wins
    peak = cv2.dilate(score.astype(np.float32), np.ones((3, 3), np.uint8)).astype(np.float64)
    return np.flatnonzero(score[yi, xi].astype(np.float32) >= peak[yi, xi])


def detect_corners(gray: np.ndarray, detector: str = "fast",
                   threshold: int = 20) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(x, y, response) of the corners OpenCV's FAST-9 or ORB finds in a uint8 image.

    Coordinates are in pixels (float; FAST gives integers). FAST corners are
    non-maximum suppressed over 3×3 pixels (`_suppress_non_maxima`); ORB runs
    over its 8-level pyramid and reports full-resolution positions.
    """
    import cv2

    if detector == "fast":
        # OpenCV's stubs list only FastFeatureDetector.create / ORB.create; the module functions exist as well
        det = cv2.FastFeatureDetector_create(  # type: ignore[attr-defined]
            threshold=int(threshold), nonmaxSuppression=False)
    elif detector == "orb":
        det = cv2.ORB_create(  # type: ignore[attr-defined]
            nfeatures=max(500, gray.size // 16), fastThreshold=int(threshold), edgeThreshold=15, patchSize=15)
    else:
        raise UsageError(f"detector: expected one of {', '.join(DETECTORS)}, got {detector!r}")
    kps = det.detect(gray, None)
    if not kps:
        empty = np.zeros(0)
        return empty, empty, empty
    xy = np.array([k.pt for k in kps], dtype=np.float64)
    resp = np.array([k.response for k in kps], dtype=np.float64)
    x, y = xy[:, 0], xy[:, 1]
    if detector == "fast":
        keep = _suppress_non_maxima(x, y, resp, gray.shape[:2])
        x, y, resp = x[keep], y[keep], resp[keep]
    return x, y, resp


class NoCornersError(DataError):
    """`sample_keypoints` found no corner on valid depth: the image is textureless (flat or smoothly shaded)."""


def sample_keypoints(
    rgb: np.ndarray,
    gt: np.ndarray,
    samples: int = 200,
    detector: str = "fast",
    seed: int = 0,
    valid: np.ndarray | None = None,
) -> np.ndarray:
    """Up to `samples` image corners that have valid depth: H×W float32 metres, 0 elsewhere.

    Corners come from OpenCV FAST (default) or ORB on the grey image. The FAST
    threshold starts at 20 and is lowered (10, 5, 2) until there are enough
    corners on valid ground truth. They are then spread like a SLAM front end
    does (ORB-SLAM's grid): the image is cut into about `samples` square cells
    and corners are taken by rank within their cell (every cell's strongest
    first, then every cell's second, …), strongest first within a rank; the seed
    breaks ties. As with `sample_sparse`, asking for more samples than the ground truth
    has valid pixels is a DataError; a textureless image that gives fewer corners than
    `samples` gives what it has, with one warning line (the count is what the sparse
    map holds: `metrics.json` `samples`); none at all is a DataError.
    """
    import cv2

    gt = _check_gt(gt)
    seed = check_seed(seed)
    if rgb is None or isinstance(rgb, (str, bytes)) or hasattr(rgb, "__fspath__"):
        raise UsageError(f"rgb: expected an H×W×3 uint8 image array, got {type(rgb).__name__}")
    rgb = np.asarray(rgb)
    if rgb.ndim == 3 and rgb.shape[2] == 1:  # H×W×1 grey: OpenCV's cvtColor refused it ("Bad number of channels")
        rgb = rgb[:, :, 0]
    if rgb.ndim not in (2, 3) or rgb.dtype.kind not in "iu" or (rgb.ndim == 3 and rgb.shape[2] not in (3, 4)):
        raise DataError(f"rgb: expected an H×W×3 uint8 image array, got shape {rgb.shape} of dtype {rgb.dtype}")
    if rgb.dtype != np.uint8 and rgb.size and (int(rgb.min()) < 0 or int(rgb.max()) > 255):
        # uint16 values were cast to uint8 modulo 256: corners of a wrapped image
        raise DataError(f"rgb: expected an H×W×3 uint8 image array (0..255), got {rgb.dtype} values "
                        f"{int(rgb.min())}..{int(rgb.max())}")
    if rgb.shape[:2] != gt.shape:
        raise DataError(f"sampling: RGB {rgb.shape[1]}x{rgb.shape[0]} and ground truth {gt.shape[1]}x{gt.shape[0]} "
                        "differ in size")
    n = _check_count(samples)
    if detector not in DETECTORS:
        raise UsageError(f"detector: expected one of {', '.join(DETECTORS)}, got {detector!r}")
    rgb = np.ascontiguousarray(rgb, dtype=np.uint8)
    gray = rgb if rgb.ndim == 2 else cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY)
    h, w = gt.shape
    ok = _valid(gt, valid)
    if int(ok.sum()) < n:
        raise too_few_pixels(n, int(ok.sum()))
    x = y = resp = np.zeros(0)
    for threshold in (20, 10, 5, 2):
        x, y, resp = detect_corners(gray, detector, threshold)
        ui, vi = np.clip(np.rint(x), 0, w - 1).astype(np.int64), np.clip(np.rint(y), 0, h - 1).astype(np.int64)
        keep = ok[vi, ui]
        x, y, resp = ui[keep], vi[keep], resp[keep]
        if x.size >= n:
            break
    if x.size == 0:
        raise NoCornersError(f"sampling: no {detector.upper()} corner of the image has valid depth (a flat or "
                             "smoothly shaded image has none)")
    flat = y * w + x
    flat, first = np.unique(flat, return_index=True)  # ORB may report one pixel at several pyramid levels
    x, y, resp = x[first], y[first], resp[first]
    rng = np.random.default_rng(seed)
    tie = rng.permutation(x.size)
    cell = max(2.0, math.sqrt(h * w / n))
    cell_id = (y // cell).astype(np.int64) * (int(w // cell) + 1) + (x // cell).astype(np.int64)
    order = np.lexsort((tie, -resp, cell_id))            # by cell, strongest first
    sorted_cells = cell_id[order]
    starts = np.r_[0, np.flatnonzero(np.diff(sorted_cells)) + 1]
    rank = np.arange(order.size) - np.repeat(starts, np.diff(np.r_[starts, order.size]))
    pick = order[np.lexsort((tie[order], -resp[order], rank))][:n]
    if pick.size < n:
        import logging

        logging.getLogger("depthkit").warning("sampling: only %d %s corners have valid depth; using %d of the %d "
                                              "samples asked for", pick.size, detector.upper(), pick.size, n)
    return _sparse_at(gt, np.sort(flat[pick]))


#: The sample count of `random` and `keypoints` when none is given (`--samples`).
DEFAULT_SAMPLES = 200
#: The options each sampler of `draw_samples` takes.
SAMPLER_OPTIONS: dict[str, frozenset[str]] = {
    "random": frozenset(), "dataset": frozenset(), "lidar": frozenset({"beams", "elevation", "azimuth_step"}),
    "keypoints": frozenset({"detector"})}


def check_sampler_options(sampler: Any, options: dict[str, Any]) -> None:
    """UsageError for a sampler that is none of `SAMPLERS`, or an option (not None) that it does not take."""
    if not isinstance(sampler, str) or sampler not in SAMPLER_OPTIONS:
        raise UsageError(f"--sampler: expected one of {', '.join(SAMPLERS)}, got {sampler!r}")
    extra = {k for k, v in options.items() if v is not None} - SAMPLER_OPTIONS[sampler]
    if extra:
        raise UsageError(f"--sampler {sampler}: does not take "
                         f"{', '.join('--' + str(e).replace('_', '-') for e in sorted(map(str, extra)))}")


def draw_samples(
    sampler: str,
    gt: np.ndarray | None,
    *,
    rgb: np.ndarray | None = None,
    intrinsics: Any = None,
    given: np.ndarray | None = None,
    samples: int | None = None,
    seed: int = 0,
    source: str = "frame",
    kind: str | None = None,
    image: str | None = None,
    **options: Any,
) -> np.ndarray:
    """Run sampler `sampler` (one of `SAMPLERS`) on one frame's arrays; H×W float32 metres.

    `samples`: the count for `random` (default 200) and `keypoints` (default 200),
    a cap for `lidar` and `dataset` (default: all). `given` is the dataset's own
    sparse input (for `dataset`; `kind` the dataset kind, for the line when there is none).
    `options`: `beams`, `elevation`, `azimuth_step` (lidar), `detector` (keypoints).
    An option another sampler takes is a UsageError. `image` names the RGB file in the line for an image without
    corners (`keypoints`; a dataset's frame is named by its report instead).
    """
    check_sampler_options(sampler, options)
    opts = {k: v for k, v in options.items() if v is not None}
    if sampler == "dataset":
        return sample_dataset(given, samples, seed=seed, source=source, kind=kind)
    if gt is None:
        raise UsageError(f"--sampler {sampler}: needs ground-truth depth (the samples are drawn from it)")
    if samples is None and sampler in ("random", "keypoints"):
        valid = int(np.count_nonzero(_valid(_check_gt(gt), None)))
        if valid < DEFAULT_SAMPLES:  # was "sampling: asked for 200 samples ...": the caller asked for none
            raise DataError(f"--samples: the default of {DEFAULT_SAMPLES} samples is more than the {valid} pixels "
                            f"with valid ground truth of {source}; pass --samples {valid} or fewer")
        samples = DEFAULT_SAMPLES
    if sampler == "random":
        return sample_sparse(gt, _check_count(samples), seed=seed)
    if sampler == "lidar":
        if intrinsics is None:
            raise UsageError("--sampler lidar: needs the camera intrinsics")
        return sample_lidar(gt, intrinsics, samples=samples, seed=seed, **opts)
    if rgb is None:
        raise UsageError("--sampler keypoints: needs the RGB image")
    try:
        assert samples is not None  # the default is filled in above
        return sample_keypoints(rgb, gt, samples, seed=seed, **opts)
    except NoCornersError as err:  # was "sampling: no FAST corner ...": no option named, no way out given
        where = f"{image}: " if image else ""
        raise NoCornersError(f"{where}--sampler keypoints: {str(err).removeprefix('sampling: ')}; draw the samples "
                             "with --sampler random or lidar instead") from None


def sampling_record(sampler: str = "random", samples: int | None = None, seed: int = 0,
                    **options: Any) -> dict[str, Any]:
    """The `sampling` block recorded in summary.json / metrics.json: sampler, samples, seed and the options set."""
    out: dict[str, Any] = {"sampler": sampler, "samples": samples, "seed": seed}
    out.update({k: (list(v) if isinstance(v, tuple) else v) for k, v in options.items() if v is not None})
    return out
