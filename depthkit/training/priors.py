"""The prior cache: K (augmentation geometry, sample draw, prior) triples per training frame, on disk.

A prior-fed model's fifth channel is the output of weight-free stages (e.g. felzenszwalb →
guided, ~0.15 s a frame), too slow to recompute every iteration. So each training frame gets
`draws` = K draws, computed once: draw k of frame `name` seeds a generator with
(seed, crc32(name), k), which picks the augmentation geometry (scale s, rotation), the
sample count and the sampler; the RGB and ground truth are warped and cropped by that
geometry, the samples drawn from the warped ground truth, and the prior stages run on the
crop exactly as a pipeline would run them on a test frame. Each epoch a training item picks
one of its K draws and adds a fresh horizontal flip and colour jitter (the prior is flipped
with the image; colour jitter leaves it as computed). Validation frames get one draw:
the centre crop and `Sample.to_frame`'s samples (`sample_sparse(gt, n, sample_seed(seed, name))`),
so validation scores match `depthkit evaluate` of the network on those frames.

Files: `<folder>/<tag>/<frame>.d<k>.npz` (`.val.npz` for validation), `tag` = a hash of the
key: the prior stages with all their parameters, crop, augmentation ranges, sample counts,
samplers and seed. Every file also stores its full key (with the frame name, the draw and a
checksum of the frame's pixels); a file whose stored key differs from the one expected
(other parameters, other data, a damaged file) is rebuilt with a note on stderr, never reused.
"""
from __future__ import annotations

import hashlib
import json
import zlib
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from depthkit.errors import DataError
from depthkit.progress import eprint

CACHE_VERSION = 1


@dataclass
class CachedDraw:
    """One cached draw: geometry, sparse samples and prior in crop coordinates (H×W metres)."""

    scale: float
    angle_deg: float
    sparse: np.ndarray
    prior: np.ndarray


def draw_count(samples: int | list[int], rng: np.random.Generator, dist: str = "uniform") -> int:
    """A sample count: `samples` itself, or one drawn from [min, max] (uniform, or log-uniform with `dist="log"`)."""
    if isinstance(samples, int):
        return samples
    lo, hi = int(samples[0]), int(samples[1])
    if dist == "log":
        return int(min(hi, max(lo, round(float(np.exp(rng.uniform(np.log(lo), np.log(hi + 1) - 1e-9)) - 0.5)))))
    return int(rng.integers(lo, hi + 1))


def draw_sparse(gt: np.ndarray, n: int, seed: int, sampler: str = "random") -> np.ndarray:
    """H×W sparse metres: `n` samples of `gt` drawn by `sampler` with `seed`."""
    from depthkit.sampling import sample_sparse

    if sampler != "random":
        raise DataError(f"samplers: sampler '{sampler}' is not available (available: random)")
    return sample_sparse(gt, n, seed=seed)


def frame_checksum(sample: Any) -> int:
    """crc32 of a sample's RGB and ground-truth bytes (so changed data is never served from the cache)."""
    crc = zlib.crc32(np.ascontiguousarray(sample.rgb).tobytes())
    return zlib.crc32(np.ascontiguousarray(sample.gt, np.float32).tobytes(), crc)


class PriorCache:
    """K cached draws per training frame (+ one per validation frame) of a prior; see the module docstring."""

    def __init__(self, stages: list[dict[str, Any]], folder: str | Path, *, crop: Sequence[int], augment: Any,
                 samples: int | list[int], samples_dist: str = "uniform", val_samples: int = 200, seed: int = 0,
                 draws: int = 8, samplers: dict[str, float] | None = None, noise: str | None = None) -> None:
        from depthkit.models.prior import build_prior

        self.stages, self.draws = stages, int(draws)
        self.crop = (int(crop[0]), int(crop[1]))
        self.augment = augment
        self.samples, self.samples_dist, self.val_samples, self.seed = (samples, samples_dist, int(val_samples),
                                                                        int(seed))
        self.samplers = dict(samplers or {"random": 1.0})
        self.noise = noise
        geometry = {"enabled": augment.enabled, "scale": list(augment.scale), "rotation_deg": augment.rotation_deg}
        self.params = {"version": CACHE_VERSION, "prior": stages, "crop": list(self.crop), "geometry": geometry,
                       "samples": samples, "samples_dist": samples_dist, "val_samples": self.val_samples,
                       "seed": self.seed, "samplers": self.samplers}
        if noise:  # only when set, so the caches of noise-free configs keep their keys
            self.params["noise"] = noise
        self.tag = hashlib.sha1(json.dumps(self.params, sort_keys=True, default=str).encode()).hexdigest()[:12]
        self.folder = Path(folder) / self.tag
        self._plugins = build_prior(stages)
        self.rebuilt = 0  # files found with another key and rebuilt (for tests and logs)
        self.computed = 0

    # -- keys and files -----------------------------------------------------------
    def key(self, sample: Any, draw: int | None) -> str:
        """The full key of one entry: cache parameters + frame name + draw + pixel checksum (JSON text)."""
        return json.dumps({**self.params, "frame": str(sample.name), "draw": "val" if draw is None else int(draw),
                           "shape": list(np.shape(sample.gt)), "checksum": frame_checksum(sample)},
                          sort_keys=True, default=str)

    def path(self, name: str, draw: int | None) -> Path:
        return self.folder / f"{name}.{'val' if draw is None else f'd{draw}'}.npz"

    def _write_info(self) -> None:
        info = self.folder / "cache.json"
        if not info.is_file():
            from depthkit.io.atomic import write_text_atomic
            from depthkit.io.jsonio import dumps

            self.folder.mkdir(parents=True, exist_ok=True)
            write_text_atomic(info, dumps(self.params, indent=2, default=str) + "\n")

    def _read(self, path: Path, key: str) -> CachedDraw | None:
        if not path.is_file():
            return None
        try:
            with np.load(path, allow_pickle=False) as f:
                if str(f["key"]) != key:
                    raise ValueError("key")
                prior = f["prior"]
                sparse = np.zeros(prior.shape, np.float32)
                sparse.flat[f["index"]] = f["depth"]
                return CachedDraw(float(f["scale"]), float(f["angle"]), sparse, prior)
        except Exception:  # another key, or a damaged / foreign file: rebuild it
            self.rebuilt += 1
            eprint(f"depthkit train: prior cache {path} was built with other parameters or is damaged; rebuilding it")
            return None

    # -- computing ----------------------------------------------------------------
    def compute(self, sample: Any, draw: int | None) -> CachedDraw:
        """Warp, sample and run the prior stages for one (frame, draw); nothing is written."""
        from depthkit.datasets import sample_seed
        from depthkit.training.augment import Draw, apply_augmentation, draw_augmentation
        from depthkit.training.data import check_crop_fits

        check_crop_fits(sample, self.crop)
        gt = np.asarray(sample.gt, np.float32)
        given = getattr(sample, "sparse", None)
        if draw is None:
            geo, n, seed, sampler = Draw(), self.val_samples, sample_seed(self.seed, sample.name), "random"
        else:
            rng = np.random.default_rng([self.seed, zlib.crc32(str(sample.name).encode()), int(draw)])
            d = draw_augmentation(rng, self.augment)
            geo = Draw(d.scale, d.angle_deg)
            n = draw_count(self.samples, rng, self.samples_dist)
            names = sorted(self.samplers)
            weights = np.array([float(self.samplers[k]) for k in names])
            sampler = names[int(rng.choice(len(names), p=weights / weights.sum()))]
            seed = int(rng.integers(2**31))
        aug = apply_augmentation(sample.rgb, gt, self.crop, geo, sparse=given)
        if aug.sparse is not None:
            sparse = aug.sparse
        else:
            n = min(n, int(np.count_nonzero(aug.gt > 0)))
            if n == 0:
                raise DataError(f"{sample.name}: no valid ground truth inside the {self.crop[0]}x{self.crop[1]} crop")
            sparse = draw_sparse(aug.gt, n, seed, sampler)
        if self.noise:
            from depthkit.noise import apply_noise

            sparse = apply_noise(sparse, self.noise, seed=seed, gt=aug.gt)
        prior = compute_prior_for(self._plugins, aug.rgb, sparse, sample)
        self.computed += 1
        return CachedDraw(geo.scale, geo.angle_deg, sparse, prior)

    def entry(self, sample: Any, draw: int | None) -> CachedDraw:
        """The cached draw `draw` (None = validation) of `sample`, computed and stored when missing or stale."""
        from depthkit.io.atomic import atomic_path

        key = self.key(sample, draw)
        path = self.path(str(sample.name), draw)
        hit = self._read(path, key)
        if hit is not None:
            return hit
        out = self.compute(sample, draw)
        self._write_info()
        index = np.flatnonzero(out.sparse > 0).astype(np.int32)
        with atomic_path(path) as tmp, open(tmp, "wb") as fh:
            np.savez(fh, key=np.array(key), prior=out.prior.astype(np.float32), index=index,
                     depth=out.sparse.flat[index].astype(np.float32), scale=np.float64(out.scale),
                     angle=np.float64(out.angle_deg))
        return out

    def build(self, source: Sequence[Any], train_idx: Sequence[int], val_idx: Sequence[int] = (),
              progress: bool = False, shard: tuple[int, int] = (0, 1)) -> int:
        """Fill the cache for the given frames (all K draws of training frames, the validation draw of the others).

        Returns the number of entries computed (0 when everything was cached). `shard` (i, n)
        builds every n-th frame only, so n processes can share the work.
        """
        from depthkit.progress import Progress

        # validation first, then draw by draw over all frames (a run with fewer draws can start early)
        jobs = [(i, None) for i in val_idx] + [(i, d) for d in range(self.draws) for i in train_idx]
        jobs = [j for j in jobs if (j[0] % shard[1]) == shard[0]]
        before = self.computed
        with Progress(len(jobs), f"prior cache {self.tag}", progress, unit="draw", log_quarters=True) as bar:
            for i, d in jobs:
                self.entry(source[i], d)  # reads and checks the stored key; computes when missing or stale
                bar.step()
        return self.computed - before

    def describe(self) -> dict[str, Any]:
        return {"folder": str(self.folder), "draws": self.draws,
                **{k: v for k, v in self.params.items() if k != "version"}}


def cache_for_config(cfg: Any, stages: list[dict[str, Any]]) -> PriorCache:
    """The prior cache a training config uses (folder `prior_cache`, default `out_dir/prior_cache`)."""
    from depthkit.training.data import augment_config

    folder = Path(cfg.prior_cache) if cfg.prior_cache else Path(cfg.out_dir) / "prior_cache"
    return PriorCache(stages, folder, crop=cfg.crop, augment=augment_config(cfg), samples=cfg.samples,
                      samples_dist=cfg.samples_dist, val_samples=cfg.val_samples, seed=cfg.seed,
                      draws=cfg.prior_draws, samplers=cfg.samplers, noise=cfg.noise)


def compute_prior_for(plugins: list[Any], rgb: np.ndarray, sparse: np.ndarray, sample: Any) -> np.ndarray:
    """The prior of one crop (H×W metres), with the sample's name in the error when a prior stage fails."""
    from depthkit.models.prior import compute_prior

    try:
        return compute_prior(plugins, rgb, sparse)
    except DataError as err:
        raise DataError(f"{sample.name}: prior: {err}") from None
