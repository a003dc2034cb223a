"""Realistic sparse input: seeded noise models applied to a sparse depth map after any sampler.

A noise specification is a comma-separated list of models applied in the order written,
each `name` or `name:p1[:p2…]` (`--noise relative:0.05,outliers:0.05`). With d a sample's
depth in metres, ε ~ N(0, 1) and U a uniform draw, each model does:

- `relative:σ` (σ ≥ 0, default 0.05): d' = d·(1 + σ·ε), an error proportional to depth
  (time of flight, structured light);
- `stereo:c` (c ≥ 0 in 1/m, default 0.01): d' = d + c·d²·ε, triangulation (a disparity noise σ_δ
  pixels with focal f pixels and baseline b metres gives c = σ_δ/(f·b));
- `outliers:p` (0 ≤ p < 1, default 0.05): max(1, round(p·N)) of the N samples, drawn at random,
  get d' = d·F with F drawn uniformly from `OUTLIER_FACTORS` (a wrong match, a multipath return);
- `quantize:q` (q > 0 in metres, default 0.01): d' = q·round(d/q), a sensor's depth step (never below
  q; a step above every sample's depth, which would make them all q, is a `UsageError`);
- `parallax:h` (metres, default 0.1) or `parallax:dx:dy:dz`, first in the list and only once (it
  resamples from the ground truth, so a model before it would be discarded): the samples are what a range sensor
  h metres above the camera, or at O = (dx, dy, dz) in the camera frame (x right, y down,
  z forward), sees: background bleeds onto the foreground beside occlusion edges, as KITTI's
  LiDAR does.

The parallax model needs the scene: the dense ground truth and the intrinsics. It builds a
two-layer scene from the ground truth (the visible surface, and behind it the hidden
background, extended under the foreground within `HIDDEN_BAND` pixels of a depth step of
more than `HIDDEN_STEP` relative depth by the largest depth nearby), z-buffers both layers
from O with a one-pixel splat, and takes, at every sample pixel of the sensor's pattern, the
point the sensor sees there; that point goes back into the camera at its own pixel and
depth, without a visibility test (the sensor does not know what the camera sees). Points of
the hidden layer so land on foreground pixels with a background depth.

Depths never turn non-positive: d' is clipped to at least `MIN_FRACTION`·d. Every model draws
from its own generator, seeded by (seed, the model's position in the list), so adding a model
at the end leaves the earlier draws alone, and the same (sparse, spec, seed) always gives the
same result. Parameters are ASCII decimal numbers (`0.05`, `5e-2`; not `0_05` or other scripts'
digits), and `NoiseSpec.text` writes each as the exact value applied.

>>> spec = parse_noise("relative:0.05,outliers:0.1")
>>> spec.text
'relative:0.05,outliers:0.1'
>>> sp = np.zeros((8, 8), np.float32); sp[::2, ::2] = 2.0
>>> noisy = apply_noise(sp, spec, seed=0)
>>> bool(np.all((noisy > 0) == (sp > 0)))
True
"""
from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from depthkit.arrays import plain_array
from depthkit.camera import Intrinsics
from depthkit.errors import DataError, UsageError
from depthkit.frame import check_depth

#: Factors an outlier sample is multiplied by (drawn uniformly): a wrong match lands well off the surface.
OUTLIER_FACTORS: tuple[float, ...] = (0.5, 0.6, 0.7, 1.4, 1.6, 1.8)
#: A noisy depth is at least this fraction of the true one (the Gaussian tail never makes it ≤ 0).
MIN_FRACTION: float = 0.05
#: Parallax: a depth step of more than this fraction between neighbours is an occlusion edge.
HIDDEN_STEP: float = 0.05
#: Parallax: how far (pixels) the hidden background layer reaches under the foreground from an edge.
HIDDEN_BAND: int = 12


@dataclass(frozen=True)
class NoiseModel:
    """One model of a noise specification: its name and parameters."""

    name: str
    params: tuple[float, ...]

    @property
    def text(self) -> str:
        return self.name + "".join(f":{_fmt(p)}" for p in self.params)


@dataclass(frozen=True)
class NoiseSpec:
    """A parsed `--noise` value: models applied in order. Empty = exact samples."""

    models: tuple[NoiseModel, ...] = ()

    @property
    def text(self) -> str:
        """The canonical specification (what summaries, manifests and the resume key record)."""
        return ",".join(m.text for m in self.models)

    @property
    def needs_scene(self) -> bool:
        """True when a model needs the dense ground truth and the intrinsics (parallax)."""
        return any(m.name == "parallax" for m in self.models)

    def __bool__(self) -> bool:
        return bool(self.models)

    def record(self) -> list[dict[str, Any]]:
        """JSON-ready list of {model, params} in order."""
        return [{"model": m.name, "params": list(m.params)} for m in self.models]


def _fmt(x: float) -> str:
    """`x` short (`:g`) when that reads back as `x`, else in full: the recorded text is the value applied."""
    short = f"{x:g}"
    return short if float(short) == x else repr(float(x))


def _check(name: str, value: float, ok: Callable[[float], bool], expected: str) -> float:
    if not (math.isfinite(value) and ok(value)):
        raise UsageError(f"--noise {name}: expected {expected}, got {_fmt(value)}")
    return value


def _parse_model(part: str) -> NoiseModel:
    name, *raw = part.strip().split(":")
    name = name.strip().lower()
    if name not in MODELS:
        comma = " (',' separates models: write a decimal point, e.g. relative:0.05)" if name.isdigit() else ""
        raise UsageError(f"--noise: unknown model {name!r} "
                         f"(expected {', '.join(MODELS)}, e.g. relative:0.05,outliers:0.05){comma}")
    from depthkit.numbers import parse_number

    # ASCII decimals only (depthkit.numbers): float() also reads "1_0" as 10 and Arabic-Indic "١" as 1
    parsed = [parse_number(r, whole=False) for r in raw]
    values = [float(v) for v in parsed if v is not None]
    if len(values) != len(raw):
        raise UsageError(f"--noise {name}: parameters must be numbers, got {':'.join(raw)!r}")
    n_ok, default, checks = _SIGNATURES[name]
    if len(values) not in n_ok:
        want = " or ".join(str(n) for n in n_ok)
        raise UsageError(f"--noise {name}: takes {want} parameter(s), got {len(values)} ({part.strip()!r})")
    if not values:
        values = list(default)
    for v in values:
        checks(name, v)
    if name == "parallax" and len(values) == 1:
        values = [0.0, -values[0], 0.0]  # h metres above the camera (camera y points down)
    return NoiseModel(name, tuple(v + 0.0 for v in values))  # -0 as 0: parallax:0 was recorded as parallax:0:-0:0


def parse_noise(spec: str | NoiseSpec | None) -> NoiseSpec:
    """Parse `"relative:0.05,outliers:0.05"` into a `NoiseSpec` (None or "" or "none": no noise).

    A bad model name or parameter (negative, NaN, an outlier fraction ≥ 1, a zero step) is a
    one-line `UsageError`.

    >>> parse_noise("parallax:0.08").text
    'parallax:0:-0.08:0'
    >>> parse_noise(None).text
    ''
    """
    if isinstance(spec, NoiseSpec):  # built by hand: checked as its text is (relative:-5 or a 'bogus' model ran)
        return parse_noise(_spec_text(spec))
    if spec is None:
        return NoiseSpec()
    if not isinstance(spec, str):
        raise UsageError(f"--noise: expected a text such as relative:0.05,outliers:0.05, got {spec!r}")
    text = spec.strip()
    if text.lower() in ("", "none", "exact"):
        return NoiseSpec()
    parts = [p for p in text.split(",")]
    if len(parts) > MAX_MODELS:
        raise UsageError(f"--noise: {len(parts)} models, at most {MAX_MODELS} (each is applied in turn)")
    if any(not p.strip() for p in parts):
        raise UsageError(f"--noise: empty model in {spec!r} (models are separated by single commas)")
    models = tuple(_parse_model(p) for p in parts)
    later = [i for i, m in enumerate(models) if m.name == "parallax" and i > 0]
    if later:
        raise UsageError(f"--noise: parallax must be the first model, and only once (it is model {later[0] + 1} in "
                         f"{text!r}): it resamples the samples from the ground truth, which would discard the models "
                         "before it")
    return NoiseSpec(models)


def _spec_text(spec: NoiseSpec) -> str:
    """The text of a `NoiseSpec` built by hand, or one UsageError when its models are not `NoiseModel`s of numbers."""
    try:
        return spec.text
    except (AttributeError, TypeError, ValueError):
        raise UsageError(f"--noise: expected a NoiseSpec of NoiseModel(name, numbers) models, got "
                         f"{spec.models!r}") from None


def _model_rng(seed: int, index: int) -> np.random.Generator:
    """The generator of model `index`: one stream per (seed, index), for every integer seed.

    Seeds 0 .. 2**32 - 1 keep their entropy (seed, "nois", index); a larger or a negative seed adds its high bits
    (nonzero, so never a smaller seed's stream: SeedSequence reads a missing word as 0), negative ones under
    their own tag: 2**32 + 1 and -1 no longer draw the noise of 1 and 2**32 - 1.
    """
    seed = int(seed)
    if 0 <= seed <= 0xFFFFFFFF:
        return np.random.default_rng([seed, 0x6E6F6973, index])  # "nois"
    magnitude = -seed if seed < 0 else seed
    tag = 0x6E6F6974 if seed < 0 else 0x6E6F6973  # "noit": a negative seed's streams
    return np.random.default_rng([magnitude & 0xFFFFFFFF, tag, index, (magnitude >> 32) + 1])


def _floor(d: np.ndarray, noisy: np.ndarray) -> np.ndarray:
    return np.maximum(noisy, MIN_FRACTION * d)


def add_relative(d: np.ndarray, sigma: float, rng: np.random.Generator) -> np.ndarray:
    """d·(1 + σ·ε) for N depths `d` (metres)."""
    return _floor(d, d * (1.0 + sigma * rng.standard_normal(d.shape)))


def add_stereo(d: np.ndarray, c: float, rng: np.random.Generator) -> np.ndarray:
    """d + c·d²·ε for N depths `d` (metres; c in 1/m)."""
    return _floor(d, d + c * d * d * rng.standard_normal(d.shape))


def add_outliers(d: np.ndarray, fraction: float, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """(depths, outlier mask): max(1, round(fraction·N)) of the N depths multiplied by a factor of `OUTLIER_FACTORS`."""
    n = d.size
    out = d.copy()
    bad = np.zeros(n, dtype=bool)
    if n == 0 or fraction <= 0:
        return out, bad
    k = min(n, max(1, int(round(fraction * n))))
    idx = rng.choice(n, size=k, replace=False)
    out[idx] = d[idx] * rng.choice(np.asarray(OUTLIER_FACTORS), size=k)
    bad[idx] = True
    return out, bad


def quantize(d: np.ndarray, step: float) -> np.ndarray:
    """q·round(d/q), never below one step."""
    return np.maximum(step * np.round(d / step), step)


def hidden_layer(gt: np.ndarray, band: int = HIDDEN_BAND, step: float = HIDDEN_STEP) -> np.ndarray:
    """H×W depth of the background hidden behind the foreground near occlusion edges, 0 elsewhere.

    A pixel within `band` pixels of a depth step of more than `step` relative depth gets the
    largest valid depth in its (2·band+1)² neighbourhood when that lies more than `step`
    behind it: the background surface continued under the occluder (a crude, local guess).
    """
    from scipy import ndimage

    g = np.where(gt > 0, gt, 0.0).astype(np.float32)
    back = ndimage.maximum_filter(g, size=2 * band + 1, mode="nearest")
    hidden = (gt > 0) & (back > g * (1.0 + step))
    return np.where(hidden, back, 0.0).astype(np.float32)


def parallax_samples(sparse: np.ndarray, gt: np.ndarray, intrinsics: Any,
                     offset: tuple[float, float, float]) -> np.ndarray:
    """The samples a range sensor at camera-frame `offset` (metres) returns at the pixels of `sparse` (H×W).

    See the module docstring. A sample pixel where the sensor sees nothing (its ray leaves
    the scene) returns nothing.
    """
    h, w = gt.shape
    fx, fy, cx, cy = intrinsics.fx, intrinsics.fy, intrinsics.cx, intrinsics.cy
    layers = [np.where(gt > 0, gt, 0.0).astype(np.float64), hidden_layer(gt).astype(np.float64)]
    vv, uu = np.mgrid[0:h, 0:w]
    pts, src = [], []
    for depth in layers:
        ok = depth > 0
        z = depth[ok]
        x = (uu[ok] - cx) / fx * z
        y = (vv[ok] - cy) / fy * z
        pts.append(np.stack([x, y, z], -1))
        src.append(np.stack([uu[ok], vv[ok]], -1))
    p = np.concatenate(pts)
    o = np.asarray(offset, dtype=np.float64)
    q = p - o                                  # the sensor looks along +z like the camera
    front = q[:, 2] > 1e-6
    p, q = p[front], q[front]
    su = np.rint(fx * q[:, 0] / q[:, 2] + cx).astype(np.int64)
    sv = np.rint(fy * q[:, 1] / q[:, 2] + cy).astype(np.int64)
    # z-buffer with a one-pixel splat (each point also covers its 4-neighbours, so a layer's
    # lattice has no pinholes from the sensor's slightly different view): the nearest point wins
    owner = np.full(h * w, -1, dtype=np.int64)
    cand_pix, cand_z, cand_idx = [], [], []
    idx = np.arange(len(q))
    for du, dv in ((0, 0), (1, 0), (-1, 0), (0, 1), (0, -1)):
        uu2, vv2 = su + du, sv + dv
        inside = (uu2 >= 0) & (uu2 < w) & (vv2 >= 0) & (vv2 < h)
        cand_pix.append(vv2[inside] * w + uu2[inside])
        cand_z.append(q[inside, 2])
        cand_idx.append(idx[inside])
    pix, zq, who = np.concatenate(cand_pix), np.concatenate(cand_z), np.concatenate(cand_idx)
    out = np.zeros((h, w), np.float32)
    if pix.size == 0:  # the sensor sees none of the scene inside its image (an offset far beyond it)
        return out
    key = np.lexsort((who, zq, pix))
    pix, who = pix[key], who[key]
    first = np.r_[True, pix[1:] != pix[:-1]]
    owner[pix[first]] = who[first]
    sv_idx, su_idx = np.nonzero(sparse > 0)
    hit = owner[sv_idx * w + su_idx]
    hit = hit[hit >= 0]
    if hit.size == 0:
        return out
    seen = p[hit]
    cu = np.rint(fx * seen[:, 0] / seen[:, 2] + cx).astype(np.int64)
    cv = np.rint(fy * seen[:, 1] / seen[:, 2] + cy).astype(np.int64)
    keep = (cu >= 0) & (cu < w) & (cv >= 0) & (cv < h)
    cu, cv, cz = cu[keep], cv[keep], seen[keep, 2]
    # several returns on one camera pixel: the nearest is kept
    order2 = np.argsort(-cz, kind="stable")
    out[cv[order2], cu[order2]] = cz[order2].astype(np.float32)
    return out


def apply_noise(
    sparse: np.ndarray,
    spec: str | NoiseSpec | None,
    seed: int = 0,
    gt: np.ndarray | None = None,
    intrinsics: Any = None,
    info: dict | None = None,
) -> np.ndarray:
    """`sparse` (H×W metres, 0 = no sample) with the models of `spec` applied in order; H×W float32.

    `gt` and `intrinsics` are needed by `parallax` only (a `UsageError` without them).
    `info`, when given a dict, receives `outliers` (H×W bool: the samples an outlier model
    changed, in the output's pixels) and the count of samples before and after.
    """
    spec = parse_noise(spec)
    out = _sparse_input(sparse)
    if isinstance(seed, (bool, np.bool_)) or not isinstance(seed, (int, np.integer)):
        raise UsageError(f"seed: expected an integer, got {seed!r}")
    if info is not None and not isinstance(info, dict):
        raise UsageError(f"info: expected a dict (or None), got {type(info).__name__}")
    bad = np.zeros(out.shape, dtype=bool)
    n_in = int(np.count_nonzero(out > 0))
    for index, model in enumerate(spec.models):
        rng = _model_rng(seed, index)
        if model.name == "parallax":
            if gt is None or intrinsics is None:
                raise UsageError("--noise parallax: needs the dense ground truth and the intrinsics "
                                 "(--gt, or a dataset with depth)")
            gt_arr = plain_array(gt, "gt", "an H×W depth map of metres", fill=0.0)
            if gt_arr.shape != out.shape:
                raise DataError(f"--noise parallax: ground truth {gt_arr.shape[1]}x{gt_arr.shape[0]} and sparse "
                                f"{out.shape[1]}x{out.shape[0]} differ in size")
            gt_arr = check_depth(gt_arr, "gt")
            if not isinstance(intrinsics, Intrinsics):
                from depthkit.api import as_intrinsics

                intrinsics = as_intrinsics(intrinsics, (out.shape[1], out.shape[0]))
            out = parallax_samples(out, gt_arr, intrinsics, model.params)  # type: ignore[arg-type]
            bad = bad & (out > 0)
            continue
        mask = out > 0
        d = out[mask].astype(np.float64)
        if model.name in ("relative", "stereo"):
            with np.errstate(over="ignore", invalid="ignore"):  # overflow is refused below, not warned of
                d = (add_relative if model.name == "relative" else add_stereo)(d, model.params[0], rng)
            _check_finite(d, spec, index)
        elif model.name == "outliers":
            d, hit = add_outliers(d, model.params[0], rng)
            flat = np.flatnonzero(mask)
            bad.flat[flat[hit]] = True
        elif model.name == "quantize":
            if d.size and model.params[0] > d.max():
                raise UsageError(f"--noise {model.text}: the step is larger than every sample depth (at most "
                                 f"{d.max():.3g} m), so every sample would become {_fmt(model.params[0])} m; use a "
                                 "step below the scene's depths")
            d = quantize(d, model.params[0])
        out[mask] = d.astype(np.float32)
    if info is not None:
        info.update(outliers=bad, samples_in=n_in, samples_out=int(np.count_nonzero(out > 0)))
    return out


def _check_finite(d: np.ndarray, spec: NoiseSpec, index: int) -> None:
    """UsageError naming `--noise` when model `index` took a depth past float32's range (chained stereo models
    square the depth each time: the line said "sparse: contains 4 NaN or infinite value(s)", naming the input)."""
    if d.size and not (np.all(np.isfinite(d)) and float(d.max()) <= FLOAT32_MAX):
        raise UsageError(f"--noise {spec.text}: model {index + 1} ({spec.models[index].text}) takes sample depths "
                         f"beyond {FLOAT32_MAX:.3g} m (no float32 depth); give smaller parameters or fewer models")


#: The deepest depth a float32 map holds (metres).
FLOAT32_MAX = float(np.finfo(np.float32).max)
_NOTED: set[str] = set()


def _sparse_input(sparse: Any) -> np.ndarray:
    """A float32 copy of `sparse` (H×W metres, 0 = no sample; numpy, torch, masked arrays or nested lists), or one
    UsageError/DataError naming `sparse`."""
    expected = "an H×W array of metres (0 = no sample)"
    if sparse is None or isinstance(sparse, (str, bytes, Path)):
        raise UsageError(f"sparse: expected {expected}, got {type(sparse).__name__} (read a file with "
                         "depthkit.io.points.read_sparse first)")
    a = plain_array(sparse, "sparse", expected, fill=0.0)
    if a.dtype == np.bool_:
        raise DataError(f"sparse: expected {expected}, got a boolean array")
    return check_depth(a, "sparse").copy()


def note_real_input(spec: str | NoiseSpec) -> None:
    """Say once per process, in the log, that noise is added to samples that are real sensor input already."""
    import logging

    text = parse_noise(spec).text
    if text and text not in _NOTED:
        _NOTED.add(text)
        logging.getLogger("depthkit").warning(
            "--noise %s on the data's own samples (--sampler dataset, or --sparse): they are real sensor input "
            "already; the noise is added on top of theirs", text)


def own_samples_noise(sampling: dict[str, Any]) -> str:
    """The noise text of a run's `sampling` (`Sample.to_frame` keywords) when it adds noise to the dataset's own
    samples (`--sampler dataset`, or the default sampler without `samples`, which takes them); else ''."""
    own = sampling.get("sampler") == "dataset" or (sampling.get("sampler", "random") == "random"
                                                   and sampling.get("samples") is None)
    return parse_noise(sampling.get("noise")).text if own else ""


def hush_real_input_note(sampling: dict[str, Any]) -> None:
    """Count `note_real_input` as said for a run's `sampling` in this process: a run's workers (pool or Ray
    processes) leave it to the driver, which says it once for the run (it came once per worker, unprefixed)."""
    text = own_samples_noise(sampling)
    if text:
        _NOTED.add(text)


def _nonneg(name: str, v: float) -> float:
    return _check(name, v, lambda x: 0 <= x <= MAX_SIGMA, f"a number ≥ 0 and at most {MAX_SIGMA:g}")


def _fraction(name: str, v: float) -> float:
    return _check(name, v, lambda x: 0 <= x < 1, "a fraction in [0, 1)")


def _positive(name: str, v: float) -> float:
    return _check(name, v, lambda x: MIN_STEP <= x <= MAX_STEP,
                  f"a number > 0 (a step in metres from {MIN_STEP:g} to {MAX_STEP:g})")


def _offset(name: str, v: float) -> float:
    return _check(name, v, lambda x: abs(x) <= 10, "an offset in metres within ±10")


#: Most models in one specification.
MAX_MODELS = 32
#: Largest `relative` σ and `stereo` c: beyond, every noisy depth is far off scale (1e300 overflowed to inf).
MAX_SIGMA = 10.0
#: `quantize` step range (metres): a micrometre to 100 m (1e-320 divided depths into inf; 1e300 rounded them to it).
MIN_STEP, MAX_STEP = 1e-6, 100.0
#: model name -> (accepted parameter counts, defaults, check of one parameter)
_SIGNATURES: dict[str, tuple[tuple[int, ...], tuple[float, ...], Callable[[str, float], float]]] = {
    "relative": ((0, 1), (0.05,), _nonneg),
    "stereo": ((0, 1), (0.01,), _nonneg),
    "outliers": ((0, 1), (0.05,), _fraction),
    "quantize": ((0, 1), (0.01,), _positive),
    "parallax": ((0, 1, 3), (0.1,), _offset),
}
#: The noise models `parse_noise` accepts.
MODELS: tuple[str, ...] = tuple(_SIGNATURES)
