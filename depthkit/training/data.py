"""From a dataset to training batches: scene-wise split, cached semantic edges, augmentation, sampling.

`source` is any sequence of `depthkit.datasets.Sample`-like items (name, scene, rgb, gt,
intrinsics, sparse). Per item and epoch a generator seeded with (seed, epoch, index)
draws the augmentation and the sparse samples, so runs repeat and every DDP rank draws
the same thing for the same frame. Validation items are centre crops with samples drawn
as `Sample.to_frame` does (`sample_sparse(gt, n, sample_seed(seed, name))`).

A batch is a dict of float32 tensors: `rgb` B×3×H×W in [0, 1], `sparse`, `gt`, `edges`
and, for 5-channel models, `prior` (each B×1×H×W, metres / 0-1); for models with
`aux_inputs`, `aux` B×C×H×W (`depthkit.models.prior.aux_inputs` of the item's samples,
computed on the whole crop before any patch is cut). Priors come from the
prior cache (`depthkit.training.priors`).
"""
from __future__ import annotations

import hashlib
import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from depthkit.errors import DataError, UsageError


def item_keys(source: Sequence[Any]) -> list[tuple[str, str | None]]:
    """(name, scene) per item, read from `source.records` when there is one (no image is loaded)."""
    records = getattr(source, "records", None)
    if records is not None:
        return [(str(r.name), getattr(r, "scene", None)) for r in records]
    out = []
    for i in range(len(source)):
        s = source[i]
        out.append((str(s.name), s.scene))
    return out


def split_by_scene(keys: list[tuple[str, str | None]], val_scenes: Sequence[str],
                   val_fraction: float) -> tuple[list[int], list[int]]:
    """(train indices, validation indices), never splitting a scene.

    Frames without a scene id count as a scene of their own. With `val_scenes` empty,
    whole scenes are held out from the end of the sorted scene list until at least
    `val_fraction` of the frames are held out (never all scenes).

    >>> split_by_scene([("a", "s1"), ("b", "s1"), ("c", "s2")], [], 0.3)
    ([0, 1], [2])
    """
    scenes = [scene if scene is not None else f"frame:{name}" for name, scene in keys]
    if val_scenes:
        unknown = sorted(set(val_scenes) - set(scenes))
        if unknown:
            raise UsageError(f"val_scenes: scene(s) {', '.join(unknown)} not in the dataset (scenes: "
                             f"{', '.join(sorted(set(scenes)))})")
        held = set(val_scenes)
    else:
        held, count = set(), 0
        order = sorted(set(scenes))
        for scene in reversed(order[1:]) if val_fraction > 0 else []:
            if count >= val_fraction * len(keys):
                break
            held.add(scene)
            count += scenes.count(scene)
    train = [i for i, s in enumerate(scenes) if s not in held]
    val = [i for i, s in enumerate(scenes) if s in held]
    if not train:
        raise UsageError("val_scenes: every scene is held out for validation; nothing is left to train on")
    return train, val


def check_crop_fits(sample: Any, crop: Sequence[int]) -> None:
    """A `UsageError` naming `crop` when it is wider or taller than `sample`'s frame: the crop was padded with black
    pixels without ground truth, and the network trained and was validated on that padding without a word."""
    h, w = np.shape(sample.rgb)[:2]
    if crop[0] > w or crop[1] > h:
        raise UsageError(f"crop [{crop[0]}, {crop[1]}]: larger than frame {sample.name} ({w}x{h}); the rest of "
                         "each crop would be black padding without ground truth; set a crop within the frames, at "
                         f"most [{w}, {h}]")


def edge_key(sample: Any) -> str:
    """12 hex digits of the frame's exact name, size and pixels: the edge cache's key.

    By name alone, a frame of another dataset sharing the cache (both have a `0001`), a frame whose files
    changed, or `kitchen` after `Kitchen` on a case-insensitive file system was served the other's edges.
    """
    from depthkit.training.priors import frame_checksum

    text = json.dumps([str(sample.name), list(np.shape(sample.gt)), frame_checksum(sample)])
    return hashlib.sha1(text.encode("utf-8", "surrogatepass")).hexdigest()[:12]


def edge_file_name(name: str, key: str) -> str:
    """`<name>.<key>.npy`, the name cut (`hidden_stem`) so that the file name fits 255 bytes, "/" as "_"."""
    from depthkit.io.outfolder import hidden_stem

    return f"{hidden_stem(str(name).replace('/', '_'))}.{key}.npy"


def read_packed_edges(path: Path, shape: tuple[int, int]) -> tuple[np.ndarray, tuple[int, int]] | None:
    """(packed bits, `shape`) of an edge-cache file, or None (and one warning: it is computed again and replaced)
    when the file is damaged or foreign: cut short, not a .npy, a pickle, or bits for another frame size. Such a
    file (the cache folder may be shared) was a ValueError from np.load or reshape that ended the training."""
    import logging

    need = (int(np.prod(shape)) + 7) // 8
    try:
        packed = np.load(path, allow_pickle=False)
        if isinstance(packed, np.ndarray) and packed.dtype == np.uint8 and packed.shape == (need,):
            return packed, shape
        if not isinstance(packed, np.ndarray):  # a .npz archive: an open zip file
            packed.close()
        why = "holds no packed edges of this frame's size"
    except (OSError, ValueError, EOFError) as err:
        why = f"is not a readable .npy ({err.__class__.__name__})"
    logging.getLogger("depthkit").warning("%s: edge-cache file %s; computing the edges again", path, why)
    return None


class EdgeCache:
    """Semantic edges per frame from the configured segment and edge plugins, computed once.

    Kept in memory and, with `folder`, as packed-bit `.npy` files keyed by the frame name and
    the plugin settings (so resumed and repeated runs reuse them).
    """

    def __init__(self, settings: dict[str, Any], folder: str | Path | None = None) -> None:
        from depthkit.registry import get

        self.segment = get("segment", settings.get("segment", "felzenszwalb"))(**(settings.get("segment_params") or {}))
        self.edge = get("edge", settings.get("edge", "canny"))(**(settings.get("edge_params") or {}))
        tag = hashlib.sha1(json.dumps(settings, sort_keys=True, default=str).encode()).hexdigest()[:10]
        self.folder = Path(folder) / tag if folder else None
        self.memory: dict[str, tuple[np.ndarray, tuple[int, int]]] = {}

    def edges(self, sample: Any) -> np.ndarray:
        """H×W bool semantic edges of `sample` (its RGB → segment → edge)."""
        key = edge_key(sample)
        hit = self.memory.get(key)
        path = self.folder / edge_file_name(sample.name, key) if self.folder is not None else None
        if hit is None and path is not None and path.is_file():
            hit = read_packed_edges(path, sample.gt.shape)
        if hit is not None:
            packed, shape = hit
            return np.unpackbits(packed)[: shape[0] * shape[1]].reshape(shape).astype(bool)
        edges = self.compute(sample)
        packed = np.packbits(edges.ravel())
        self.memory[key] = (packed, edges.shape)
        if path is not None:
            from depthkit.io.atomic import atomic_path

            path.parent.mkdir(parents=True, exist_ok=True)
            with atomic_path(path) as tmp:
                np.save(tmp, packed)
        return edges

    def compute(self, sample: Any) -> np.ndarray:
        from depthkit.frame import Frame

        gt = np.asarray(sample.gt, np.float32)
        frame = Frame(rgb=sample.rgb, sparse=gt if np.any(gt > 0) else np.ones_like(gt), intrinsics=sample.intrinsics,
                      name=sample.name)
        self.segment.run(frame)
        self.edge.run(frame)
        if frame.edges is None:
            raise DataError(f"{sample.name}: edge plugin {self.edge.qualified_name()} produced no edges")
        return np.asarray(frame.edges, dtype=bool)


class FrameBatches:
    """Indexable training (or validation) items for a torch DataLoader; call `set_epoch` each epoch.

    Prior-fed models read their prior (and the geometry and samples it was computed with)
    from `prior_cache` (`depthkit.training.priors.PriorCache`): a training item picks one of
    the frame's K cached draws per epoch and adds a fresh flip and colour jitter. Without a
    cache the prior stages run on every item (slow; `prior_draws: 0`).
    """

    def __init__(self, source: Sequence[Any], indices: Sequence[int], cfg: Any, train: bool,
                 edge_cache: EdgeCache | None, uses_prior: bool, prior_cache: Any = None,
                 prior_stages: list[dict[str, Any]] | None = None) -> None:
        from depthkit.training.augment import AugmentConfig

        self.source, self.indices, self.cfg, self.train = source, list(indices), cfg, train
        self.edge_cache, self.uses_prior, self.epoch = edge_cache, uses_prior, 0
        self.prior_cache = prior_cache if uses_prior else None
        self._prior_plugins = None
        if uses_prior and prior_cache is None:
            from depthkit.models.prior import LINEAR_PRIOR, build_prior

            self._prior_plugins = build_prior(prior_stages or LINEAR_PRIOR)
        self.augment = augment_config(cfg) if train else AugmentConfig(enabled=False)

    def set_epoch(self, epoch: int) -> None:
        self.epoch = epoch

    def __len__(self) -> int:
        return len(self.indices)

    def _sampled(self, sample: Any, rng: np.random.Generator) -> np.ndarray | None:
        """The frame's sparse input before augmentation: its own (KITTI velodyne_raw, …), or, with a
        `sampler` other than random, drawn on the full frame with its intrinsics (augmentation then
        moves the samples point by point, as it moves a dataset's own)."""
        from depthkit.datasets import sample_seed
        from depthkit.sampling import draw_samples
        from depthkit.training.priors import draw_count

        spec = dict(getattr(self.cfg, "sampler", None) or {"sampler": "random"})
        name = spec.pop("sampler", "random")
        given = getattr(sample, "sparse", None)
        if name == "random":
            return given
        count = spec.pop("samples", None)
        if name == "keypoints" and count is None:
            count = draw_count(self.cfg.samples, rng, self.cfg.samples_dist)
        seed = int(rng.integers(2**31)) if self.train else sample_seed(self.cfg.seed, sample.name)
        return draw_samples(name, np.asarray(sample.gt, np.float32), rgb=sample.rgb, intrinsics=sample.intrinsics,
                            given=given, samples=count, seed=seed, source=sample.name, **spec)

    def __getitem__(self, i: int) -> dict[str, Any]:
        import torch

        from depthkit.datasets import sample_seed
        from depthkit.training.augment import Draw, apply_augmentation, draw_augmentation
        from depthkit.training.priors import compute_prior_for, draw_count

        index = self.indices[i]
        sample = self.source[index]
        check_crop_fits(sample, self.cfg.crop)
        rng = np.random.default_rng([self.cfg.seed, self.epoch if self.train else 0, index])
        edges = self.edge_cache.edges(sample) if self.edge_cache is not None else None
        gt = np.asarray(sample.gt, np.float32)
        prior = None
        if self.prior_cache is not None:
            if self.train:
                cached = self.prior_cache.entry(sample, int(rng.integers(self.prior_cache.draws)))
                d = draw_augmentation(rng, self.augment)  # flip and colour jitter: fresh every epoch
                draw = Draw(cached.scale, cached.angle_deg, d.flip, d.jitter)
            else:
                cached, draw = self.prior_cache.entry(sample, None), Draw()
            aug = apply_augmentation(sample.rgb, gt, tuple(self.cfg.crop), draw, edges=edges)
            sparse, prior = cached.sparse, cached.prior
            if draw.flip:
                sparse, prior = sparse[:, ::-1], prior[:, ::-1]
        else:
            given = self._sampled(sample, rng)
            aug = apply_augmentation(sample.rgb, gt, tuple(self.cfg.crop), draw_augmentation(rng, self.augment),
                                     edges=edges, sparse=given)
            if aug.sparse is not None:
                sparse = aug.sparse
            else:
                n = draw_count(self.cfg.samples, rng, self.cfg.samples_dist) if self.train else self.cfg.val_samples
                n = min(n, int(np.count_nonzero(aug.gt > 0)))
                if n == 0:
                    raise DataError(f"{sample.name}: no valid ground truth inside the "
                                    f"{self.cfg.crop[0]}x{self.cfg.crop[1]} crop")
                seed = int(rng.integers(2**31)) if self.train else sample_seed(self.cfg.seed, sample.name)
                from depthkit.sampling import sample_sparse

                sparse = sample_sparse(aug.gt, n, seed=seed)
            if self.cfg.noise:
                from depthkit.noise import apply_noise

                seed = int(rng.integers(2**31)) if self.train else sample_seed(self.cfg.seed, sample.name)
                sparse = apply_noise(sparse, self.cfg.noise, seed=seed, gt=aug.gt)
            if self.uses_prior:
                assert self._prior_plugins is not None  # built in __init__ when the model uses a prior
                prior = compute_prior_for(self._prior_plugins, aug.rgb, sparse, sample)
        out = {
            "rgb": torch.from_numpy(np.ascontiguousarray(aug.rgb.transpose(2, 0, 1))).float() / 255.0,
            "sparse": torch.from_numpy(np.ascontiguousarray(sparse, np.float32))[None],
            "gt": torch.from_numpy(aug.gt)[None],
            "edges": (torch.from_numpy(aug.edges.astype(np.float32))[None] if aug.edges is not None
                      else torch.zeros(1, *aug.gt.shape)),
        }
        if prior is not None:
            out["prior"] = torch.from_numpy(np.ascontiguousarray(prior, np.float32))[None]
        names = list((getattr(self.cfg, "model", None) or {}).get("aux_inputs") or [])
        if names and self.uses_prior:
            from depthkit.models.prior import aux_inputs

            out["aux"] = torch.from_numpy(aux_inputs(np.ascontiguousarray(sparse, np.float32), names))
        if self.train and self.cfg.patch:
            pw, ph = self.cfg.patch
            h, w = aug.gt.shape
            y0, x0 = int(rng.integers(0, h - ph + 1)), int(rng.integers(0, w - pw + 1))
            out = {k: v[..., y0:y0 + ph, x0:x0 + pw].contiguous() for k, v in out.items()}
        return out


def batch_inputs(batch: dict[str, Any], device: str) -> tuple[Any, Any, Any, Any]:
    """(rgb, sparse, prior, aux) of a `FrameBatches` batch on `device`, the network's inputs
    (`prior`, `aux` None when the batch has none)."""
    return (batch["rgb"].to(device), batch["sparse"].to(device),
            batch["prior"].to(device) if "prior" in batch else None,
            batch["aux"].to(device) if "aux" in batch else None)


def augment_config(cfg: Any) -> Any:
    """The training augmentation of a config (`augment`: true, false or a mapping of ranges)."""
    from depthkit.training.augment import AugmentConfig

    if cfg.augment is False:
        return AugmentConfig(enabled=False)
    if isinstance(cfg.augment, dict):
        ranges: dict[str, Any] = {k: tuple(v) if isinstance(v, list) else v for k, v in cfg.augment.items()}
        return AugmentConfig(**ranges)
    return AugmentConfig()
