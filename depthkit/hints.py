"""A prior reliability per sparse sample from its reliability hints (SfM track length, triangulation angle, error).

`prior_weights(hints, shape)` turns the `Sample.sparse_hints` of a COLMAP model
(`depthkit.datasets.colmap`: H×W float32 maps, 0 where there is no sample) into one H×W float32
map in [0, 1]: how far to trust each sample before looking at the image, 0 where there is no
sample. The robust completion multiplies it into its own per-sample reliability.

The rule is a product of one factor per hint that is present (a missing hint counts as 1):

- **triangulation angle** θ (degrees, the largest angle between two of the point's viewing
  rays): 0 up to `ANGLE_ZERO`, rising linearly to 1 at `ANGLE_FULL`. The depth of a point seen
  under a small angle rests on a short baseline: on a camera that mostly turns in place its
  error is of the order of the depth itself.
- **track length** L (images that observe the point): (L − 1) / (`TRACK_FULL` − 1), at most 1.
  A point seen twice has one pair of rays and no check; each further image is one.
- **reprojection error** e (pixels, the point's mean): 1 / (1 + (e / `ERROR_HALF`)²).

Tuned on two models `benchmarks/sfm.py` builds (TUM fr1/rpy every 3rd frame with its published
distortion, 19,047 observations with sensor depth; NYU office_0011, 16,886): a grid over the four
constants for the mean over both of the ROC AUC with which the weight separates points within
10 % of the sensor depth from the others; the surface is flat (best 0.694, these rounded values
0.687), and the values chosen keep most good TUM points near 1. In the benchmark run the AUC is
0.76 (TUM every 3rd), 0.60 (TUM's last 40 frames, not tuned on), 0.62 (NYU); the angle factor
alone 0.71 / 0.60 / 0.54. On the tuning data the share of points within 10 % was, by angle, 12 %
under 2°, 20–25 % at 2–3° and 57–66 % above 3° (TUM); by track length 21 % for L = 2 up to 54 %
for L ≥ 8 (TUM), 34 % to 52 % (NYU); by error 71 % under 0.5 px and 40 % over 1.5 px (NYU).

>>> import numpy as np
>>> hints = {"track_length": np.array([[0, 2, 6]], np.float32),
...          "triangulation_angle": np.array([[0, 5, 1]], np.float32)}
>>> [round(float(w), 2) for w in prior_weights(hints, (1, 3))[0]]
[0.0, 0.2, 0.0]
"""
from __future__ import annotations

import numpy as np

from depthkit.errors import DataError

#: Triangulation angle (degrees) at and below which a sample gets weight 0 (COLMAP's own filter keeps ≥ 1.5°).
ANGLE_ZERO = 1.5
#: Triangulation angle (degrees) from which the angle factor is 1.
ANGLE_FULL = 4.0
#: Track length (images) from which the track factor is 1.
TRACK_FULL = 6
#: Reprojection error (pixels) at which the error factor is 1/2.
ERROR_HALF = 2.0
#: The hints `prior_weights` reads; other keys are ignored.
KNOWN_HINTS = ("track_length", "triangulation_angle", "reprojection_error")


def angle_factor(angle: np.ndarray) -> np.ndarray:
    """Weight in [0, 1] of triangulation angles (degrees): a ramp from `ANGLE_ZERO` to `ANGLE_FULL`."""
    return np.clip((np.asarray(angle, np.float64) - ANGLE_ZERO) / (ANGLE_FULL - ANGLE_ZERO), 0.0, 1.0)


def track_factor(track_length: np.ndarray) -> np.ndarray:
    """Weight in [0, 1] of track lengths (images): (L − 1) / (`TRACK_FULL` − 1), clipped."""
    return np.clip((np.asarray(track_length, np.float64) - 1.0) / (TRACK_FULL - 1.0), 0.0, 1.0)


def error_factor(error: np.ndarray) -> np.ndarray:
    """Weight in (0, 1] of reprojection errors (pixels): 1 / (1 + (e / `ERROR_HALF`)²)."""
    e = np.maximum(np.asarray(error, np.float64), 0.0)
    return 1.0 / (1.0 + (e / ERROR_HALF) ** 2)


FACTORS = {"triangulation_angle": angle_factor, "track_length": track_factor, "reprojection_error": error_factor}


def prior_weights(hints: dict[str, np.ndarray], shape: tuple[int, int]) -> np.ndarray | None:
    """H×W float32 prior reliability in [0, 1] of a frame's samples (module docstring), or None without hints.

    `hints` maps hint names to H×W maps (0 where there is no sample; unknown keys are ignored);
    `shape` is the frame's (H, W). A pixel is a sample where any known hint is non-zero (a COLMAP
    sample always has a track length ≥ 2). Non-finite hints give weight 0. None when no known
    hint is given (e.g. a point map or a sensor: nothing to judge by). A map of another shape is
    a DataError naming the hint.
    """
    present = [k for k in KNOWN_HINTS if k in hints and hints[k] is not None]
    if not present:
        return None
    h, w = int(shape[0]), int(shape[1])
    weight = np.ones((h, w), np.float64)
    sample = np.zeros((h, w), bool)
    for key in present:
        arr = np.asarray(hints[key])
        if arr.shape != (h, w):
            raise DataError(f"sparse hint {key!r}: expected an H×W map of shape {(h, w)}, got {arr.shape}")
        finite = np.isfinite(arr)
        sample |= ~finite | (arr != 0)
        weight *= np.where(finite, FACTORS[key](np.where(finite, arr, 0.0)), 0.0)
    return np.where(sample, weight, 0.0).astype(np.float32)
