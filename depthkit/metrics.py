"""Depth-completion metrics over valid ground-truth pixels (gt > 0), in metres.

Per image: `compute_metrics(pred, gt)`. Over a dataset, Ma et al. report the mean
of per-image metrics (`mean_metrics`); `PooledMetrics` accumulates the pooled
figure over all pixels of all images.

>>> m = compute_metrics(np.array([[1.0, 2.0]]), np.array([[1.0, 4.0]]))
>>> round(m["mae"], 3), round(m["rmse"], 4), round(m["rel"], 3), m["delta1"]
(1.0, 1.4142, 0.25, 0.5)
"""
from __future__ import annotations

from collections.abc import Iterable
from typing import Any

import numpy as np

from depthkit.errors import DataError

METRIC_NAMES: tuple[str, ...] = ("rmse", "mae", "rel", "delta1", "delta2", "delta3", "irmse", "imae")


def _depth_array(value: Any, what: str) -> np.ndarray:
    """`value` (numpy, torch, nested lists; a masked entry is 0: no depth) as float64, or one DataError naming `what`:
    a path, text, or an array of booleans, complex numbers or objects is no depth map."""
    from depthkit.arrays import plain_array

    if isinstance(value, (str, bytes)) or hasattr(value, "__fspath__"):
        raise DataError(f"metrics: the {what} must be a depth array of metres, got {type(value).__name__} (read a "
                        "file with depthkit.io.images.read_depth first)")
    a = plain_array(value, f"metrics: the {what}", "a depth array of metres", fill=0.0)
    if a.dtype.kind not in "iuf":  # a boolean map was 0/1 metres, a complex one lost its imaginary part with a warning
        raise DataError(f"metrics: the {what} must be a depth array of metres (numbers), got dtype {a.dtype}")
    return a.astype(np.float64)


def _valid_pairs(pred: np.ndarray, gt: np.ndarray, mask: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    pred = _depth_array(pred, "prediction")
    gt = _depth_array(gt, "ground truth")
    if pred.shape != gt.shape:
        raise DataError(f"metrics: prediction shape {pred.shape} does not match ground truth {gt.shape}")
    valid = np.isfinite(gt) & (gt > 0)  # as `kitti_metrics`: an infinite gt is no measurement
    if mask is not None:
        m = None if isinstance(mask, (str, bytes)) else np.asarray(mask)
        if m is None or m.shape != gt.shape or m.dtype.kind not in "biuf":
            got = type(mask).__name__ if m is None else f"shape {m.shape} of dtype {m.dtype}"
            raise DataError(f"metrics: mask must be a boolean array of the ground truth's shape {gt.shape}, got {got}")
        valid &= m.astype(bool)
    p = pred[valid]
    return np.where(np.isfinite(p), p, 0.0), gt[valid]  # a NaN/inf prediction is a hole: an error, like ≤ 0


def compute_metrics(pred: np.ndarray, gt: np.ndarray, mask: np.ndarray | None = None) -> dict[str, float]:
    """RMSE, MAE (m), REL, δ1–δ3 (fractions), iRMSE, iMAE (1/km) over pixels with a finite gt > 0 (and `mask`).

    Predictions ≤ 0 or not finite (read as 0) count as errors against gt (their ratio is infinite for δ and
    they and ground truth below 1 mm are clamped to 1 mm for the inverse metrics).
    """
    p, g = _valid_pairs(pred, gt, mask)
    if g.size == 0:
        raise DataError("metrics: no valid ground-truth pixels (gt > 0)")
    return _from_sums(_sums(p, g))


def _sums(p: np.ndarray, g: np.ndarray) -> dict[str, float]:
    err = p - g
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = np.where(p > 0, np.maximum(p / g, g / p), np.inf)
    ip = 1.0 / np.maximum(p, 1e-3)
    ig = 1.0 / np.maximum(g, 1e-3)  # the same 1 mm floor: a prediction equal to a sub-millimetre gt has no error
    ierr = (ip - ig) * 1000.0  # 1/km
    return {
        "n": float(g.size),
        "se": float(np.sum(err**2)),
        "ae": float(np.sum(np.abs(err))),
        "re": float(np.sum(np.abs(err) / g)),
        "d1": float(np.sum(ratio < 1.25)),
        "d2": float(np.sum(ratio < 1.25**2)),
        "d3": float(np.sum(ratio < 1.25**3)),
        "ise": float(np.sum(ierr**2)),
        "iae": float(np.sum(np.abs(ierr))),
    }


def _from_sums(s: dict[str, float]) -> dict[str, float]:
    n = s["n"]
    return {
        "rmse": float(np.sqrt(s["se"] / n)),
        "mae": s["ae"] / n,
        "rel": s["re"] / n,
        "delta1": s["d1"] / n,
        "delta2": s["d2"] / n,
        "delta3": s["d3"] / n,
        "irmse": float(np.sqrt(s["ise"] / n)),
        "imae": s["iae"] / n,
    }


class PooledMetrics:
    """Accumulates sums over all valid pixels of many images (the pooled figure)."""

    def __init__(self) -> None:
        self._sums: dict[str, float] = {}

    def add(self, pred: np.ndarray, gt: np.ndarray, mask: np.ndarray | None = None) -> None:
        p, g = _valid_pairs(pred, gt, mask)
        if g.size == 0:
            return
        for k, v in _sums(p, g).items():
            self._sums[k] = self._sums.get(k, 0.0) + v

    def add_sums(self, sums: dict[str, float]) -> None:
        """Add one image's `pixel_sums` (e.g. read back from a finished frame's record)."""
        for k, v in sums.items():
            self._sums[k] = self._sums.get(k, 0.0) + float(v)

    def result(self) -> dict[str, float]:
        if not self._sums:
            raise DataError("metrics: no valid ground-truth pixels in any image")
        return _from_sums(self._sums)


def pixel_sums(pred: np.ndarray, gt: np.ndarray) -> dict[str, float]:
    """One image's sums over valid pixels (`n`, squared/absolute/relative errors, δ counts, inverse errors).

    `metrics_from_sums(pixel_sums(p, g)) == compute_metrics(p, g)`; summing them over images gives
    the pooled figure (`PooledMetrics.add_sums`).
    """
    p, g = _valid_pairs(pred, gt)
    if g.size == 0:
        raise DataError("metrics: no valid ground-truth pixels (gt > 0)")
    return _sums(p, g)


def metrics_from_sums(sums: dict[str, float]) -> dict[str, float]:
    """The metrics of `compute_metrics` from `pixel_sums`."""
    return _from_sums(sums)


def mean_metrics(per_image: Iterable[dict[str, float]]) -> dict[str, float]:
    """Mean of per-image metrics (the figure Ma et al. and the paper report)."""
    rows = list(per_image)
    if not rows:
        raise DataError("metrics: no images to average")
    return {k: float(np.mean([r[k] for r in rows])) for k in METRIC_NAMES if all(k in r for r in rows)}


def absolute_errors(pred: np.ndarray, gt: np.ndarray) -> np.ndarray:
    """|pred − gt| (m) at valid ground-truth pixels, 1-D."""
    p, g = _valid_pairs(pred, gt)
    return np.abs(p - g)


# -- the KITTI depth-completion devkit ---------------------------------------------------------------
#: KITTI devkit metrics in the units the benchmark reports.
KITTI_METRIC_NAMES: tuple[str, ...] = ("mae_mm", "rmse_mm", "imae_1km", "irmse_1km", "silog", "log_rmse", "abs_rel",
                                       "sq_rel")
KITTI_UNITS: dict[str, str] = {"mae_mm": "mm", "rmse_mm": "mm", "imae_1km": "1/km", "irmse_1km": "1/km",
                               "silog": "100·log(m)", "log_rmse": "log(m)", "abs_rel": "", "sq_rel": ""}


def interpolate_background(pred: np.ndarray) -> np.ndarray:
    """The devkit's `interpolateBackground` of a prediction with holes (≤ 0): H×W float64.

    Per row, a run of missing pixels between two valid ones takes the smaller
    (nearer) of those two depths; runs at the row ends take the nearest valid
    value of the row; a row without any valid pixel takes the nearest row that
    has one (the devkit extrapolates such rows per column from above/below).
    """
    d = np.asarray(pred, dtype=np.float64).copy()
    valid = np.isfinite(d) & (d > 0)
    if valid.all() or not valid.any():
        return d
    h, w = d.shape
    cols = np.arange(w)
    for v in range(h):
        ok = valid[v]
        if ok.all() or not ok.any():
            continue
        left = np.maximum.accumulate(np.where(ok, cols, -1))
        right = np.minimum.accumulate(np.where(ok, cols, w)[::-1])[::-1]
        row = d[v]
        lv = np.where(left >= 0, row[np.clip(left, 0, w - 1)], np.nan)
        rv = np.where(right < w, row[np.clip(right, 0, w - 1)], np.nan)
        fill = np.where(np.isnan(lv), rv, np.where(np.isnan(rv), lv, np.minimum(lv, rv)))
        d[v] = np.where(ok, row, fill)
        valid[v] = True
    if not valid.all():  # whole rows without a value: nearest filled row per column
        filled = np.flatnonzero(valid.all(axis=1))
        for v in np.flatnonzero(~valid.all(axis=1)).tolist():
            d[v] = d[filled[np.argmin(np.abs(filled - v))]]
    return d


def kitti_metrics(pred: np.ndarray, gt: np.ndarray) -> dict[str, float]:
    """The KITTI depth-completion devkit's per-image errors over gt > 0, in benchmark units.

    As `evaluate_depth.cpp`: holes in `pred` are filled by `interpolate_background`;
    MAE and RMSE in mm, iMAE and iRMSE of the inverse depth in 1/km, SILog =
    100·sqrt(mean(d²) − mean(d)²) with d = log(gt) − log(pred), log-RMSE =
    sqrt(mean(d²)), abs-rel = mean(|e|/gt), sq-rel = mean(e²/gt²). The devkit
    reports the mean of these per-image values over the images.

    >>> m = kitti_metrics(np.array([[1.0, 2.0]]), np.array([[1.0, 4.0]]))
    >>> round(m["mae_mm"], 3), round(m["rmse_mm"], 3), round(m["imae_1km"], 3), round(m["sq_rel"], 4)
    (1000.0, 1414.214, 125.0, 0.125)
    """
    pred = _depth_array(pred, "prediction")
    gt = _depth_array(gt, "ground truth")
    if pred.shape != gt.shape:
        raise DataError(f"metrics: prediction shape {pred.shape} does not match ground truth {gt.shape}")
    if pred.ndim != 2:  # was "ValueError: not enough values to unpack" from the row-wise hole filling
        raise DataError(f"metrics: the KITTI devkit fills a prediction's holes row by row: an H×W map, got shape "
                        f"{pred.shape}")
    mask = np.isfinite(gt) & (gt > 0)
    if not mask.any():
        raise DataError("metrics: no valid ground-truth pixels (gt > 0)")
    p = interpolate_background(pred)[mask]
    g = gt[mask]
    if not np.all(p > 0):
        raise DataError("metrics: the prediction holds no valid depth to compare with (every value ≤ 0)")
    e = np.abs(g - p)
    ie = np.abs(1.0 / g - 1.0 / p)
    d = np.log(g) - np.log(p)
    msl = float(np.mean(d * d))
    return {
        "mae_mm": float(np.mean(e)) * 1000.0,
        "rmse_mm": float(np.sqrt(np.mean(e * e))) * 1000.0,
        "imae_1km": float(np.mean(ie)) * 1000.0,
        "irmse_1km": float(np.sqrt(np.mean(ie * ie))) * 1000.0,
        "silog": float(np.sqrt(max(msl - float(np.mean(d)) ** 2, 0.0))) * 100.0,
        "log_rmse": float(np.sqrt(msl)),
        "abs_rel": float(np.mean(e / g)),
        "sq_rel": float(np.mean(e * e / (g * g))),
    }


def mean_kitti(per_image: Iterable[dict[str, float]]) -> dict[str, float]:
    """Mean of per-image `kitti_metrics` (what the devkit reports)."""
    rows = list(per_image)
    if not rows:
        raise DataError("metrics: no images to average")
    return {k: float(np.mean([r[k] for r in rows])) for k in KITTI_METRIC_NAMES}


def kitti_markdown(block: dict[str, float]) -> str:
    """A two-row Markdown table of a `kitti` block (devkit units in the header)."""
    head = "| KITTI devkit | " + " | ".join(f"{k} ({KITTI_UNITS[k]})" if KITTI_UNITS[k] else k
                                            for k in KITTI_METRIC_NAMES) + " |"
    sep = "|" + "---|" * (len(KITTI_METRIC_NAMES) + 1)
    row = "| per-image mean | " + " | ".join(f"{block[k]:.4f}" if block[k] < 10 else f"{block[k]:.1f}"
                                             for k in KITTI_METRIC_NAMES) + " |"
    return "\n".join([head, sep, row])


def sparsification_curve(pred: np.ndarray, gt: np.ndarray, uncertainty: np.ndarray,
                         steps: int = 100, metric: str = "mae") -> tuple[np.ndarray, np.ndarray]:
    """(curve, oracle): the metric left after removing the least trusted pixels, relative to all pixels.

    Pixels with gt > 0 are sorted by `uncertainty` (H×W, larger = less trusted; e.g. a
    completion's expected error) and by their true absolute error (the oracle); entry i
    of each `steps`-long curve is the MAE (or RMSE with `metric="rmse"`) of the pixels
    left after removing the first i/steps of them, divided by the metric of all pixels.
    Ties are broken by pixel order. (Ilg et al. 2018; PNCNN, Eldesokey et al. 2020.)

    >>> gt = np.ones((1, 4)); pred = np.array([[1.0, 1.0, 1.0, 5.0]])
    >>> c, o = sparsification_curve(pred, gt, np.array([[0.0, 0, 0, 1]]), steps=4)
    >>> c.tolist() == o.tolist() == [1.0, 0.0, 0.0, 0.0]
    True
    """
    if metric not in ("mae", "rmse"):
        raise ValueError(f"sparsification: metric must be mae or rmse, got {metric!r}")
    if isinstance(steps, bool) or not isinstance(steps, (int, np.integer)) or steps < 1:  # was an IndexError
        raise ValueError(f"sparsification: steps must be a whole number ≥ 1, got {steps!r}")
    unc_map = _depth_array(uncertainty, "uncertainty")
    gt_map = _depth_array(gt, "ground truth")
    if unc_map.shape != gt_map.shape:  # was an IndexError from the boolean mask
        raise DataError(f"metrics: uncertainty shape {unc_map.shape} does not match ground truth {gt_map.shape}")
    if np.isnan(unc_map).any():  # NaN sorted as the most trusted pixel, without a word
        raise DataError("metrics: the uncertainty holds NaN values (give every pixel a number; inf = least trusted)")
    # as `compute_metrics`: a NaN/inf/≤ 0 prediction is an error against gt (it made every curve 0 and cut10 1.0)
    p, g = _valid_pairs(pred, gt_map)
    if g.size == 0:
        raise DataError("metrics: no valid ground-truth pixels (gt > 0)")
    unc = unc_map[np.isfinite(gt_map) & (gt_map > 0)]
    err = np.abs(p - g)
    values = err if metric == "mae" else err * err
    curves = []
    for key in (unc, err):
        order = np.argsort(-key, kind="stable")
        tail = np.cumsum(values[order][::-1])[::-1]                         # sum over the pixels kept
        kept = np.arange(err.size, 0, -1, dtype=np.float64)
        start = (np.arange(steps) * err.size) // steps
        m = tail[start] / kept[start]
        m = m if metric == "mae" else np.sqrt(m)
        curves.append(m / m[0] if m[0] > 0 else np.zeros_like(m))
    return curves[0], curves[1]


def ause(pred: np.ndarray, gt: np.ndarray, uncertainty: np.ndarray, steps: int = 100,
         metric: str = "mae") -> dict[str, float]:
    """Area under the sparsification error (curve − oracle, mean over the steps) and what removing 10 % does.

    Returns {"ause": …, "cut10": share of the metric removed with the 10 % least trusted pixels,
    "oracle_cut10": the same for the oracle}.
    """
    curve, oracle = sparsification_curve(pred, gt, uncertainty, steps, metric)
    i10 = steps // 10
    return {"ause": float(np.mean(curve - oracle)), "cut10": float(1.0 - curve[i10]),
            "oracle_cut10": float(1.0 - oracle[i10])}
