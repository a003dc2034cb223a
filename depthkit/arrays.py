"""Plain numpy arrays from what a Python caller passes: torch tensors, PIL images, masked arrays, nested lists."""
from __future__ import annotations

import functools
from collections.abc import Callable
from typing import Any, TypeVar

import numpy as np

from depthkit.errors import DataError, UsageError

F = TypeVar("F", bound=Callable[..., Any])


def numpy_defaults() -> np.errstate:
    """numpy's default floating-point error handling, which depthkit's maths is written for, for one block: a caller's
    `np.seterr(all="raise")` made an underflow nobody cares about (a float64 weight cast to float32) a
    FloatingPointError. The caller's settings are back after the block (`np.errstate` is per thread)."""
    return np.errstate(divide="warn", over="warn", under="ignore", invalid="warn")


def with_numpy_defaults(func: F) -> F:
    """`func` run under `numpy_defaults` (for the public entry points: `depthkit.complete`, `depthkit.fuse`)."""
    @functools.wraps(func)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        with numpy_defaults():
            return func(*args, **kwargs)
    return wrapper  # type: ignore[return-value]

F32_MAX = float(np.finfo(np.float32).max)
F32_TINY = float(np.finfo(np.float32).tiny)


def is_pil(value: Any) -> bool:
    """Whether `value` is a PIL image (without importing PIL)."""
    return type(value).__module__.startswith("PIL.") and hasattr(value, "getbands")


def is_tensor(value: Any) -> bool:
    """Whether `value` looks like a torch tensor (without importing torch)."""
    return hasattr(value, "detach") and hasattr(value, "cpu") and hasattr(value, "numpy")


def plain_array(value: Any, name: str, expected: str, fill: float | None = None) -> np.ndarray:
    """`value` as a numpy array: a torch tensor detached and on the CPU (`requires_grad` or not), a PIL image as its
    pixels (palette images as RGB/RGBA), a masked array with its masked entries set to `fill` (None: the data
    underneath). A ragged nested list is a UsageError naming `name` and `expected`."""
    if is_tensor(value):
        value = _tensor_array(value, name, expected)
    if is_pil(value):
        if value.mode in ("P", "PA", "CMYK", "YCbCr", "LAB", "HSV"):
            value = value.convert("RGBA" if "A" in value.mode or "transparency" in value.info else "RGB")
        value = np.asarray(value)
    if isinstance(value, np.ma.MaskedArray):
        value = value.filled(fill) if fill is not None else value.data
    try:
        return np.asarray(value)
    except ValueError:  # nested lists of different lengths
        raise UsageError(f"{name}: expected {expected}, got a ragged nested list (rows of different lengths)") from None


def _tensor_array(tensor: Any, name: str, expected: str) -> np.ndarray:
    """A torch tensor's values as numpy: detached, on the CPU, dense (a sparse-layout tensor's zeros filled in), and
    a float type numpy lacks (bfloat16, float8) as float32. Was torch's "TypeError: Got unsupported ScalarType
    BFloat16" (or "can't convert Sparse layout tensor to numpy") from inside `complete`."""
    t = tensor.detach()
    if str(getattr(t, "device", "cpu")) == "meta":
        raise UsageError(f"{name}: expected {expected}, got a torch tensor on the meta device (it holds no values)")
    if str(getattr(t, "layout", "torch.strided")) != "torch.strided":
        try:
            t = t.to_dense()
        except (RuntimeError, TypeError, NotImplementedError):
            raise UsageError(f"{name}: expected {expected}, got a torch tensor of layout {t.layout} that does not "
                             "convert to a dense one") from None
    t = t.cpu()
    try:
        return t.numpy()
    except TypeError:  # a dtype numpy has no counterpart for
        if t.is_floating_point():
            return t.float().numpy()
        raise UsageError(f"{name}: expected {expected}, got a torch tensor of dtype {t.dtype}, which numpy cannot "
                         "hold; convert it first (e.g. tensor.float() or tensor.int())") from None


def metres_float32(values: np.ndarray, source: str, what: str = "depth") -> np.ndarray:
    """`values` (metres) as float32, a finite value float32 cannot hold being a DataError naming `source`.

    Was: 1e40 m became inf in the cast (numpy's "RuntimeWarning: overflow encountered in cast", then "NaN or
    infinite" about a finite value), 2e-300 m became 0 ("every value is 0", untrue). NaN and inf pass as they are
    (the caller's own check names them)."""
    a = np.asarray(values, dtype=np.float64)
    mag = np.abs(a[np.isfinite(a) & (a != 0)])
    if mag.size:
        big, small = float(mag.max()), float(mag.min())
        if big > F32_MAX:
            raise DataError(f"{source}: {what} {big:.6g} m is beyond what float32 depth maps hold ({F32_MAX:.3g} m); "
                            "values are metres: check the unit")
        if small < F32_TINY:
            raise DataError(f"{source}: {what} {small:.6g} m is below the smallest depth float32 holds "
                            f"({F32_TINY:.3g} m) and would read as 0 (no value); values are metres: check the unit")
    return a.astype(np.float32)


def median_ratio(num: np.ndarray, den: np.ndarray, min_pixels: int = 1) -> float | None:
    """Median of `num` / `den` (two H×W depth maps, 0 = none) over the pixels where both hold a depth; None where
    fewer than `min_pixels` do. How far two depths of one frame disagree in scale (samples against ground truth,
    a prediction against the samples).

    >>> median_ratio(np.array([[2.0, 0.0], [4.0, 6.0]]), np.array([[1.0, 1.0], [2.0, 0.0]]))
    2.0
    """
    both = (num > 0) & (den > 0)
    if int(both.sum()) < max(1, min_pixels):
        return None
    return float(np.median(num[both].astype(np.float64) / den[both]))
