"""The training loop: `train(config)` — the Python API behind `depthkit train CONFIG.yaml`.

Writes into `out_dir`: `last.pt` (every epoch, with optimiser/scheduler/RNG state, for
`resume`), `best.pt` (lowest validation `val_metric`), `metrics.csv` and `metrics.json`
(one row per epoch; `finished` is false until the config's last epoch is written, so a run
stopped by Ctrl-C or max_minutes does not look complete), and `edge_cache/` (the semantic
edges, computed once per frame). A loss, weight or validation metric that turns NaN or
infinite stops the run with one `DataError` naming the epoch and step; nothing non-finite is saved.
Validation metrics are per-image means (depthkit.metrics) on the held-out scenes.
Under `torchrun` every rank trains on its shard of each epoch (DistributedDataParallel,
gloo on CPU) and rank 0 validates and writes.
"""
from __future__ import annotations

import csv
import math
import time
from pathlib import Path
from typing import Any

import numpy as np

from depthkit.errors import DataError, UsageError
from depthkit.progress import eprint
from depthkit.training.config import TrainConfig, config_from_dict, config_to_dict, load_config

METRIC_COLUMNS = ("epoch", "train_loss", "val_mae", "val_rmse", "val_rel", "val_delta1", "lr", "epoch_seconds",
                  "elapsed_seconds")


def resolve_device(name: str) -> str:
    """'auto' → 'cuda' when available else 'cpu'; a CUDA request without CUDA is a `UsageError`
    (see `depthkit.models.device`)."""
    from depthkit.models.device import resolve_device as resolve

    return resolve(name)


def _as_config(config: TrainConfig | dict | str | Path) -> TrainConfig:
    if isinstance(config, TrainConfig):
        return config
    if isinstance(config, dict):
        return config_from_dict(dict(config))
    return load_config(config)


def _open_source(cfg: TrainConfig, dataset: Any) -> Any:
    if dataset is not None:
        return dataset
    if not cfg.data:
        raise UsageError("config: 'data' (a dataset folder) is required")
    from depthkit.datasets import open_dataset

    return open_dataset(cfg.data, protocol=cfg.protocol, limit=cfg.limit)


def _evenly(indices: list[int], limit: int | None) -> list[int]:
    if limit is None or len(indices) <= limit:
        return indices
    pick = np.linspace(0, len(indices) - 1, limit).round().astype(int)
    return [indices[i] for i in pick]


def weights_checksum(model: Any) -> float:
    """Sum of all parameters (float64): equal on every DDP rank after a step."""
    net = getattr(model, "module", model)
    return float(sum(p.detach().double().sum().item() for p in net.parameters()))


def evaluate_batches(model: Any, loader: Any, device: str) -> dict[str, float]:
    """Per-image mean metrics (depthkit.metrics) of `model` over a loader of batches; mae and rmse NaN when the model
    gives a non-finite depth anywhere (`compute_metrics` scores such a pixel as a hole, and the trainer must see
    that the weights overflow float32)."""
    import torch

    from depthkit.metrics import compute_metrics, mean_metrics
    from depthkit.training.data import batch_inputs

    rows = []
    finite = True
    net = getattr(model, "module", model)
    net.eval()
    with torch.no_grad():
        for batch in loader:
            rgb, sparse, prior, aux = batch_inputs(batch, device)
            pred = net(rgb, sparse, prior, aux=aux).clamp(min=0).cpu().numpy()
            gt = batch["gt"].numpy()
            rows += [compute_metrics(p[0], g[0]) for p, g in zip(pred, gt, strict=True) if np.any(g[0] > 0)]
            finite = finite and bool(np.all(np.isfinite(pred)))
    out = mean_metrics(rows) if rows else {}
    return out if finite or not out else {**out, "mae": float("nan"), "rmse": float("nan")}


class _MetricsLog:
    """metrics.csv + metrics.json in `out`, rewritten atomically after every epoch."""

    def __init__(self, out: Path, rows: list[dict[str, Any]]) -> None:
        self.out, self.rows = out, rows

    def add(self, row: dict[str, Any], summary: dict[str, Any]) -> None:
        import io

        from depthkit.io.atomic import write_text_atomic
        from depthkit.io.jsonio import dumps

        self.rows.append(row)
        buf = io.StringIO()
        writer = csv.DictWriter(buf, fieldnames=list(METRIC_COLUMNS), extrasaction="ignore")
        writer.writeheader()
        writer.writerows(self.rows)
        write_text_atomic(self.out / "metrics.csv", buf.getvalue())
        write_text_atomic(self.out / "metrics.json", dumps({**summary, "epochs": self.rows}, indent=2, default=str))


def _matching_checkpoint(path: Path, spec: dict[str, Any], use: str) -> dict[str, Any]:
    """Checkpoint `path` when its model spec is `spec` (`use`: resume or init, named in the one-line error)."""
    from depthkit.models.checkpoint import read_checkpoint
    from depthkit.models.net import normalise_spec

    data = read_checkpoint(path)  # names the file when it is missing or damaged
    saved = normalise_spec(data["spec"])  # normalised: keys added since the checkpoint take their defaults
    if saved != spec:
        keys = sorted((k for k in set(saved) | set(spec) if saved.get(k) != spec.get(k)),
                      key=lambda k: (k != "name", k))  # the architecture's name first
        shown = "; ".join(f"{k} {str(saved.get(k))[:60]} there, {str(spec.get(k))[:60]} in the config"
                          for k in keys[:3])
        raise DataError(f"checkpoint {path}: its model spec differs from the config's 'model' ({shown}); {use} needs "
                        "the same architecture")
    return data


def _resume_state(path: Path, spec: dict[str, Any]) -> dict[str, Any]:
    data = _matching_checkpoint(path, spec, "resume")
    if "training_state" not in data:
        raise DataError(f"checkpoint {path}: holds no training state (best.pt and exported models keep the weights "
                        "only); resume from the run's last.pt, or start from these weights with init:")
    ts = data["training_state"]
    problem = None
    if not isinstance(ts, dict):
        problem = f"is a {type(ts).__name__}, not a mapping"
    else:
        import torch

        kinds = {"optimizer": dict, "scheduler": dict, "torch_rng": torch.Tensor, "rows": list}
        problem = next((f"'{key}' is missing or not a {kind.__name__}" for key, kind in kinds.items()
                        if not isinstance(ts.get(key), kind)), None)
        best = ts.get("best")
        if problem is None and (isinstance(best, bool) or not isinstance(best, (int, float)) or math.isnan(best)):
            problem = f"'best' must be a number, got {str(best)[:40]!r}"
        if problem is None and not all(isinstance(r, dict) and isinstance(r.get("train_loss"), (int, float))
                                       for r in ts["rows"]):
            problem = "'rows' must be the metrics rows of the epochs trained"
        if problem is None and len(ts["rows"]) != int(data.get("epoch", 0)):
            problem = f"{len(ts['rows'])} metrics row(s) for {data.get('epoch', 0)} epoch(s)"
    if problem:
        raise DataError(f"checkpoint {path}: damaged training state ({problem}); cannot resume from it (start "
                        "again, or use it as init: to fine-tune)")
    return data


def _restore(path: Path, what: str, load: Any, state: Any) -> None:
    """`load(state)` (an optimiser's, scheduler's or RNG's state from checkpoint `path`), one `DataError` if it does
    not fit."""
    try:
        load(state)
    except (RuntimeError, ValueError, TypeError, KeyError, IndexError, AttributeError) as err:
        first = str(err).splitlines()[0][:160] if str(err) else err.__class__.__name__
        raise DataError(f"checkpoint {path}: its {what} state does not fit this run ({first}); cannot resume "
                        "from it") from None


def _non_finite_weight(model: Any) -> str | None:
    """The name of the first parameter or buffer of `model` holding NaN or ±inf, else None."""
    from depthkit.models.checkpoint import first_non_finite

    return first_non_finite(getattr(model, "module", model).state_dict())


def _too_small_for_batchnorm(err: ValueError, images: int, size: list[int], what: str) -> Exception:
    """BatchNorm's 'Expected more than 1 value per channel' as one `UsageError`; any other `err` unchanged."""
    if "Expected more than 1 value per channel" not in str(err):
        return err
    shown = "x".join(map(str, size))
    return UsageError(f"a {what} batch of {images} image(s) of {shown} pixels: the network's deepest feature map is "
                      "1x1, too small for BatchNorm statistics; use a larger crop (or patch), or batch_size ≥ 2 with "
                      "at least 2 frames (bn_recalibrate: at least 2 and a multiple of batch_size)")


def _diverged(out: Path, saved: int | None, epoch: int, step: int, steps: int, what: str) -> DataError:
    """The one-line error of a run whose loss or weights turned non-finite at `step` (1-based) of 0-based `epoch`."""
    kept = (f"{out / 'last.pt'} keeps epoch {saved}, the last finite one" if saved else
            "no checkpoint was written")
    return DataError(f"training diverged at epoch {epoch + 1}, step {step} of {steps}: {what}; {kept}; lower lr")


class _WorkerErrors:
    """Iterates a DataLoader; a depthkit error raised in a worker process comes out as its own one-line message
    (torch re-raises it with 'Caught DataError in DataLoader worker process 0.' and the worker's traceback)."""

    def __init__(self, loader: Any) -> None:
        self.loader = loader

    def __iter__(self) -> Any:
        from depthkit.errors import DepthkitError

        it = iter(self.loader)
        while True:
            try:
                batch = next(it)
            except StopIteration:
                return
            except DepthkitError as err:
                text = str(err)
                if not text.startswith("Caught "):
                    raise
                last = next((line for line in reversed(text.splitlines()) if line.strip()), text)
                raise type(err)(last.split(f"{type(err).__name__}: ", 1)[-1]) from None
            yield batch


#: Optimiser and schedule settings a resumed run takes from the config when they differ from the checkpoint's.
RESUME_SETTINGS = ("lr", "lr_step", "lr_gamma", "momentum", "weight_decay")


def _resume_settings(opt: Any, sched: Any, cfg: TrainConfig, saved: dict[str, Any]) -> str:
    """Apply the config's `RESUME_SETTINGS` to the restored optimiser and StepLR schedule (the learning rate where
    the schedule stands now: lr · lr_gamma^(epochs // lr_step)); 'lr 0.001 (was 0.01), …' for those that changed."""
    changed = [f"{k} {getattr(cfg, k):g} (was {saved[k]:g})" for k in RESUME_SETTINGS
               if isinstance(saved.get(k), (int, float)) and saved[k] != getattr(cfg, k)]
    if not changed:
        return ""
    sched.step_size, sched.gamma = cfg.lr_step, cfg.lr_gamma
    sched.base_lrs = [cfg.lr for _ in opt.param_groups]
    lr = cfg.lr * cfg.lr_gamma ** (sched.last_epoch // cfg.lr_step)
    for group in opt.param_groups:
        group.update(initial_lr=cfg.lr, lr=lr, weight_decay=cfg.weight_decay)
        if "momentum" in group:
            group["momentum"] = cfg.momentum
    sched._last_lr = [lr for _ in opt.param_groups]
    return ", ".join(changed)


#: Sparse-input settings a resumed run must share with its checkpoint: the validation samples (and so best.pt's
#: comparison of epochs) depend on them.
SAME_ON_RESUME = ("noise", "sampler")


def _check_same_samples(path: Path, cfg: TrainConfig, saved: dict[str, Any]) -> None:
    """A UsageError when the config's `SAME_ON_RESUME` settings differ from those the checkpoint was trained with
    (`--resume --noise outliers:0.5` on a relative:0.05 run went on without a word, validating the new epochs on
    other samples than the old and recording the new noise for all of them)."""
    for key in SAME_ON_RESUME:
        if key not in saved or saved[key] == getattr(cfg, key):  # a checkpoint older than the key: nothing to compare
            continue
        was, now = (_setting_text(v) for v in (saved[key], getattr(cfg, key)))
        raise UsageError(f"{key}: the run in {path} was trained with {key} {was}; --resume would go on with {now} "
                         f"and compare its validation with epochs validated on other samples: give {key} {was}, or "
                         f"fine-tune its weights with init: {path} without --resume")


def _setting_text(value: Any) -> str:
    """A `SAME_ON_RESUME` value in words: none, a noise text, or a sampler's settings (sampler random, beams 32)."""
    if value is None:
        return "none"
    if isinstance(value, dict):
        return ", ".join(f"{k} {v}" for k, v in value.items()) or "none"
    return str(value)


#: The files of a training run in its `out_dir` (what `check_previous_run` looks for).
RUN_FILES = ("last.pt", "best.pt", "metrics.csv", "metrics.json")


def check_previous_run(out: Path, resume: bool | str | Path, overwrite: bool) -> None:
    """A `UsageError` when `out` holds a previous run and neither `resume` nor `overwrite` says what to do with it."""
    if resume and overwrite:
        raise UsageError("--resume and --overwrite: choose one (continue the run in the folder, or replace it)")
    from depthkit.io.outfolder import check_name_lengths, check_writable_parent

    check_name_lengths(out, "out_dir")  # first: a name no file system takes makes every stat of it an OSError
    if out.exists() and not out.is_dir():
        raise UsageError(f"out_dir {out}: exists and is not a folder")
    check_writable_parent(out, "out_dir", inside=True)  # the checkpoints go into it
    found = [name for name in RUN_FILES if (out / name).is_file()]
    if found and not resume and not overwrite:
        raise UsageError(f"{out}: holds a previous training run ({', '.join(found)}); continue it with --resume, "
                         f"replace it with --overwrite, or write to another --out")


def _check_cache_folders(cfg: TrainConfig) -> None:
    """A `UsageError` naming `edge_cache` / `prior_cache` when the folder set there is a file or cannot be written
    (it was the bare OSError of a sub-folder, 'X/073247a244: Not a directory', after the run had started)."""
    from depthkit.io.outfolder import check_writable_parent

    for key in ("edge_cache", "prior_cache"):
        value = getattr(cfg, key)
        if not value:
            continue
        folder = Path(value)
        if folder.exists() and not folder.is_dir():
            raise UsageError(f"{key} {folder}: exists and is not a folder")
        check_writable_parent(folder, key, inside=True)


def _warn_no_validation(cfg: TrainConfig, frames: int) -> None:
    """One warning that `val_fraction` held out nothing: every frame is of one scene, and a scene is never split
    (a TUM sequence, a one-frame dataset); the run went on without validation and without a word, best.pt picked
    by the training loss."""
    import logging

    logging.getLogger("depthkit").warning(
        "val_fraction %g holds out no frame: the %d frame(s) of %s are one scene, and a scene is never split between "
        "training and validation; training without validation (best.pt follows the training loss); set val_fraction: "
        "0 to say so, or train on a dataset of several scenes", cfg.val_fraction, frames, cfg.data or "the dataset")


def _make_folder(out: Path) -> None:
    """Create `out` (and its parents); an `OSError` (a pseudo file system such as /proc, a full or vanished disk)
    is one `UsageError` naming it."""
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        why = err.strerror or err.__class__.__name__
        raise UsageError(f"out_dir {out}: cannot create the folder ({why})") from None


def train(config: TrainConfig | dict | str | Path, dataset: Any = None, resume: bool | str | Path = False,
          overwrite: bool = False) -> dict[str, Any]:
    """Train; returns {"best": metrics, "last_epoch", "out_dir", "best_path", "last_path", "weights_checksum", ...}.

    `dataset` (a sequence of Sample-like items) replaces `config.data`; `resume=True`
    continues from `out_dir/last.pt`, a path continues from that checkpoint. An `out_dir`
    holding a previous run (`RUN_FILES`) is refused unless `resume` or `overwrite` (its files
    are then replaced epoch by epoch; caches are kept). A resumed run that had already trained
    every epoch trains nothing and returns `"finished_before": True`.
    """
    import os

    from depthkit.io.outfolder import folder_lock
    from depthkit.models.net import check_trainable_size

    cfg = _as_config(config)
    out = cfg.out_path
    check_previous_run(out, resume, overwrite)
    check_trainable_size(cfg.model, "config: model")  # before any folder is made or memory taken
    _check_cache_folders(cfg)
    if int(os.environ.get("RANK", "0")) != 0:  # under torchrun rank 0 holds the folder for all ranks
        return _train(cfg, dataset, resume, overwrite)
    _make_folder(out)
    with folder_lock(out, "depthkit train"):  # two runs in one folder would interleave their checkpoints
        return _train(cfg, dataset, resume, overwrite)


def _train(cfg: TrainConfig, dataset: Any, resume: bool | str | Path, overwrite: bool) -> dict[str, Any]:
    import torch

    from depthkit.models.checkpoint import load_weights, save_checkpoint
    from depthkit.models.net import DepthCompletionNet, count_parameters
    from depthkit.progress import Progress
    from depthkit.training.data import EdgeCache, FrameBatches, batch_inputs, check_crop_fits, item_keys, split_by_scene
    from depthkit.training.ddp import barrier, broadcast_flag, init_from_env, shutdown
    from depthkit.training.losses import make_loss, training_loss

    if cfg.threads:
        torch.set_num_threads(int(cfg.threads))
    device = resolve_device(cfg.device)
    dist = init_from_env(device.startswith("cuda"))
    if dist.active and device.startswith("cuda"):
        device = f"cuda:{dist.local_rank}"
    torch.manual_seed(cfg.seed)
    out = cfg.out_path
    check_previous_run(out, resume, overwrite)
    _make_folder(out)
    source = _open_source(cfg, dataset)
    if len(source) == 0:
        raise DataError(f"{cfg.data}: the dataset has no frames")
    train_idx, val_idx = split_by_scene(item_keys(source), cfg.val_scenes, cfg.val_fraction)
    if not val_idx and cfg.val_fraction > 0 and dist.main:
        _warn_no_validation(cfg, len(train_idx))
    val_idx = _evenly(val_idx, cfg.val_limit)
    check_crop_fits(source[train_idx[0]], cfg.crop)  # before any cache is built: the others as each item loads
    needs_edges = cfg.loss == "edge_l1" and float(cfg.alpha) != 1.0  # α = 1 is plain L1: no edges needed
    edge_cache = (EdgeCache(cfg.edges, Path(cfg.edge_cache) if cfg.edge_cache else out / "edge_cache")
                  if needs_edges and cfg.edges is not None else None)  # edge_l1 configs have edges (config_from_dict)

    model: Any = DepthCompletionNet(cfg.model).to(device)  # the net, or DistributedDataParallel around it
    uses_prior = model.uses_prior
    prior_cache = None
    if uses_prior and cfg.prior_draws > 0:
        from depthkit.training.priors import cache_for_config

        prior_cache = cache_for_config(cfg, model.prior)
        if dist.main:  # rank 0 fills the cache; the others wait, then read it
            prior_cache.build(source, train_idx, val_idx, progress=cfg.progress)
        barrier(dist)
    train_set = FrameBatches(source, train_idx, cfg, True, edge_cache, uses_prior, prior_cache, model.prior)
    val_set = FrameBatches(source, val_idx, cfg, False, None, uses_prior, prior_cache, model.prior)
    calib_set = None
    if cfg.bn_recalibrate:  # whole crops of training frames, augmented as in training (no patch)
        import dataclasses

        calib_set = FrameBatches(source, _evenly(train_idx, cfg.bn_recalibrate), dataclasses.replace(cfg, patch=None),
                                 True, None, uses_prior, prior_cache, model.prior)
    opt: torch.optim.Optimizer
    if cfg.optimizer == "sgd":
        opt = torch.optim.SGD(model.parameters(), lr=cfg.lr, momentum=cfg.momentum, weight_decay=cfg.weight_decay)
    else:
        opt = torch.optim.Adam(model.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    sched = torch.optim.lr_scheduler.StepLR(opt, step_size=cfg.lr_step, gamma=cfg.lr_gamma)
    loss_fn = make_loss(cfg.loss, cfg.alpha)
    def net_of(m: Any) -> Any:
        return getattr(m, "module", m)
    use_amp = bool(cfg.amp) and device.startswith("cuda")
    scaler = torch.amp.GradScaler("cuda", enabled=use_amp)

    start_epoch, best, rows, elapsed0 = 0, math.inf, [], 0.0
    if cfg.init and not resume:
        load_weights(model, _matching_checkpoint(Path(cfg.init), model.spec, "init")["state_dict"], cfg.init)
    if resume:
        path = out / "last.pt" if resume is True else Path(resume)
        state = _resume_state(path, model.spec)
        load_weights(model, state["state_dict"], path)
        ts = state["training_state"]
        was = (state.get("config") or {}).get("optimizer")
        if was is not None and was != cfg.optimizer:
            raise UsageError(f"optimizer: the run in {path} was trained with {was}; --resume continues it with {was} "
                             f"(to fine-tune its weights with {cfg.optimizer}, set init: {path} without --resume)")
        _check_same_samples(path, cfg, state.get("config") or {})
        _restore(path, "optimiser", opt.load_state_dict, ts["optimizer"])
        _restore(path, "learning-rate schedule", sched.load_state_dict, ts["scheduler"])
        _restore(path, "random-generator", torch.set_rng_state, ts["torch_rng"])
        changed = _resume_settings(opt, sched, cfg, state.get("config") or {})
        if changed and cfg.progress and dist.main:
            eprint(f"depthkit train: resuming with the config's {changed}")
        start_epoch, best, rows = int(state["epoch"]), float(ts["best"]), list(ts["rows"])
        elapsed0 = float(ts.get("elapsed_seconds", 0.0))
    if dist.active:
        from torch.nn.parallel import DistributedDataParallel

        model = DistributedDataParallel(model, device_ids=[dist.local_rank] if device.startswith("cuda") else None)

    def loader(ds: Any, batches: list[list[int]]) -> Any:
        return _WorkerErrors(torch.utils.data.DataLoader(ds, batch_sampler=batches, num_workers=cfg.workers))

    summary = {"config": config_to_dict(cfg), "model_parameters": count_parameters(model),
               "world_size": dist.world_size,
               "device": device, "train_frames": len(train_idx), "val_frames": len(val_idx),
               "prior": net_of(model).prior, "prior_cache": prior_cache.describe() if prior_cache is not None else None}
    log = _MetricsLog(out, rows)
    verbose = cfg.progress and dist.main
    if verbose:
        eprint(f"depthkit train: {summary['model_parameters']:,} parameters, {len(train_idx)} training / "
               f"{len(val_idx)} validation frames, {dist.world_size} process(es) on {device}")
    started = time.perf_counter() - elapsed0
    last_epoch_seconds = 0.0
    result: dict[str, Any] = {"out_dir": str(out), "best_path": str(out / "best.pt"), "last_path": str(out / "last.pt")}
    epoch = start_epoch
    saved = start_epoch if resume is True else None  # the epoch out/last.pt holds (None: not written by this run)
    for epoch in range(start_epoch, cfg.epochs):
        if cfg.max_minutes is not None and epoch > start_epoch:
            over = (time.perf_counter() - started + last_epoch_seconds) / 60.0 > cfg.max_minutes
            if broadcast_flag(dist, over):
                if verbose:
                    eprint(f"depthkit train: stopping before epoch {epoch + 1}: another epoch would pass max_minutes "
                           f"{cfg.max_minutes}")
                epoch -= 1
                result["stopped"] = f"max_minutes {cfg.max_minutes:g}"
                break
        t0 = time.perf_counter()
        train_set.set_epoch(epoch)
        perm = np.random.default_rng([cfg.seed, epoch]).permutation(len(train_idx))
        per_rank = len(perm) // dist.world_size
        mine = perm[dist.rank * per_rank:(dist.rank + 1) * per_rank].tolist()
        batches = [mine[i:i + cfg.batch_size] for i in range(0, len(mine), cfg.batch_size)]
        # a last batch of one image is dropped (BatchNorm statistics of one image), unless every batch is one image
        batches = [b for b in batches if len(b) > 1 or len(batches) == 1 or cfg.batch_size == 1]
        if cfg.max_batches:
            batches = batches[: cfg.max_batches]
        model.train()
        total, count = 0.0, 0
        with Progress(len(batches), f"epoch {epoch + 1}/{cfg.epochs}", verbose, unit="it", log_quarters=True) as bar:
            for step, batch in enumerate(loader(train_set, batches), 1):
                rgb, sparse, prior, aux = batch_inputs(batch, device)
                gt = batch["gt"].to(device)
                opt.zero_grad(set_to_none=True)
                with torch.autocast("cuda", enabled=use_amp):
                    try:
                        parts = model(rgb, sparse, prior, parts=True, aux=aux)  # through DDP's forward if distributed
                    except ValueError as err:
                        raise _too_small_for_batchnorm(err, len(rgb), cfg.patch or cfg.crop, "training") from None
                loss = training_loss(parts, gt, batch["edges"].to(device), loss_fn, prior, cfg.loss_space,
                                     cfg.confidence_weight)
                if not torch.isfinite(loss):
                    raise _diverged(out, saved, epoch, step, len(batches), f"the loss is {loss.item()}")
                scaler.scale(loss).backward()
                scaler.step(opt)
                scaler.update()
                total += float(loss.item())
                count += 1
                bar.step(loss=total / count)
        sched.step()
        if calib_set is not None:  # every rank: the weights (and so the statistics) stay equal across ranks
            from depthkit.training.batchnorm import recalibrate_batchnorm

            calib_set.set_epoch(epoch)
            n = len(calib_set)
            try:
                recalibrate_batchnorm(model, loader(calib_set, [list(range(i, min(i + cfg.batch_size, n)))
                                                                for i in range(0, n, cfg.batch_size)]), device)
            except ValueError as err:
                raise _too_small_for_batchnorm(err, n % cfg.batch_size or cfg.batch_size, cfg.crop,
                                               "bn_recalibrate") from None
        broken = _non_finite_weight(model)
        if broken is not None:  # the last step's update overflowed: nothing non-finite is saved
            raise _diverged(out, saved, epoch, len(batches), len(batches), f"weight {broken} is NaN or infinite")
        if dist.main:
            val = evaluate_batches(model, loader(val_set, [[i] for i in range(len(val_set))]),
                                   device) if val_idx else {}
            if any(not math.isfinite(val[k]) for k in ("mae", "rmse") if k in val):
                raise _diverged(out, saved, epoch, len(batches), len(batches),
                                f"validation gives mae {val.get('mae')}, rmse {val.get('rmse')} (weights too large "
                                "for float32)")
            row = {"epoch": epoch + 1, "train_loss": total / max(count, 1), "lr": opt.param_groups[0]["lr"],
                   **{f"val_{k}": v for k, v in val.items()},
                   "epoch_seconds": round(time.perf_counter() - t0, 2),
                   "elapsed_seconds": round(time.perf_counter() - started, 2)}
            score = val.get(cfg.val_metric, row["train_loss"])
            state = {"optimizer": opt.state_dict(), "scheduler": sched.state_dict(), "torch_rng": torch.get_rng_state(),
                     "best": min(best, score), "rows": rows + [row], "elapsed_seconds": row["elapsed_seconds"]}
            save_checkpoint(out / "last.pt", model, epoch=epoch + 1, metrics=row, config=config_to_dict(cfg),
                            training_state=state)
            saved = epoch + 1
            if score < best:
                best = score
                save_checkpoint(out / "best.pt", model, epoch=epoch + 1, metrics=row, config=config_to_dict(cfg))
                result["best"] = row
            log.add(row, {**summary, "epochs_done": epoch + 1, "finished": epoch + 1 >= cfg.epochs})
            if verbose:
                shown = " ".join(f"{k} {row[k]:.4f}" for k in ("train_loss", "val_mae", "val_rmse") if k in row)
                eprint(f"depthkit train: epoch {epoch + 1}/{cfg.epochs} {shown} ({row['epoch_seconds']:.0f} s)")
        barrier(dist)
        last_epoch_seconds = time.perf_counter() - t0  # training + validation + writing
    result["finished_before"] = bool(resume) and start_epoch >= cfg.epochs
    result.update({"last_epoch": epoch + 1 if cfg.epochs > start_epoch else start_epoch, "rows": log.rows,
                   "weights_checksum": weights_checksum(model), "world_size": dist.world_size, "rank": dist.rank})
    result.setdefault("best", next((r for r in log.rows if r.get(f"val_{cfg.val_metric}", r["train_loss"]) == best),
                                   None) if log.rows else None)
    shutdown(dist)
    return result
