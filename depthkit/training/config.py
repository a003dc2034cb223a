"""The training configuration: a YAML mapping whose keys are the fields of `TrainConfig`.

Unknown keys (at the top level, in `model`, `augment` or `edges`) are a one-line
`UsageError` naming the key and the file. Defaults follow the paper / Ma et al.:
SGD, lr 0.01 cut by 20 % every 5 epochs, batch 16, 15 epochs, 200 samples, 304×228 crops.
"""
from __future__ import annotations

import dataclasses
import difflib
import math
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from depthkit.errors import UsageError


@dataclass
class TrainConfig:
    """Everything one training run needs.

    Input paths (`data`, `init`) are relative to the config file's folder (the current folder
    when nothing is there); output paths (`out_dir`, `prior_cache`, `edge_cache`) are relative
    to the current folder, as every `--out` is, so a shipped config never writes into the package.
    """

    data: str | None = None              # dataset folder (read with depthkit.datasets.open_dataset)
    protocol: str = "none"               # open_dataset protocol; "none" keeps 320×240 frames for random crops
    limit: int | None = None             # use only the first N frames
    val_scenes: list[str] = field(default_factory=list)  # scenes held out for validation (scene-wise split)
    val_fraction: float = 0.2            # when val_scenes is empty: hold out whole scenes, last first, ≥ this share
    val_limit: int | None = None         # validate on at most N frames (evenly spaced)
    out_dir: str = "runs/train"
    model: dict[str, Any] = field(default_factory=lambda: {"name": "ednet"})
    loss: str = "edge_l1"                # l1 | l2 | edge_l1
    alpha: float = 100.0                 # edge weight of edge_l1
    loss_space: str = "depth"            # depth: loss on metres; relative: on depth / the frame's depth scale (the
                                         # correction in network units)
    confidence_weight: float = 0.0       # confidence models: weight of a BCE term teaching the confidence where the
                                         # correction helps
    edges: dict[str, Any] | None = field(default_factory=lambda: {"segment": "felzenszwalb", "edge": "canny"})
    samples: int | list[int] = 200       # sparse samples per frame, or [min, max] drawn per iteration
    sampler: str | dict[str, Any] = "random"  # random | keypoints | lidar | dataset,
                                              # or {sampler: lidar, beams: 32, ...}
    samples_dist: str = "uniform"        # how a count is drawn from [min, max]: uniform | log (log-uniform)
    samplers: dict[str, float] = field(default_factory=lambda: {"random": 1.0})  # sampler -> share of draws
    val_samples: int = 200               # samples per validation frame (drawn as Sample.to_frame does)
    noise: str | None = None             # depthkit.noise models applied to every frame's samples (train and val)
    prior_draws: int = 8                 # prior-fed models: K cached draws per training frame; 0 = recompute every
                                         # iteration
    prior_cache: str | None = None       # folder of the prior cache (default out_dir/prior_cache; share it between
                                         # runs)
    edge_cache: str | None = None        # folder of the semantic-edge cache (default out_dir/edge_cache; share it
                                         # between runs)
    crop: list[int] = field(default_factory=lambda: [304, 228])  # network input (width, height), pixels
    patch: list[int] | None = None       # train on a random [width, height] window of each crop (CPU budgets);
                                         # validation sees the whole crop
    init: str | None = None              # start from this checkpoint's weights (same model spec) with a fresh optimiser
                                         # and schedule: fine-tuning after pre-training (resume continues a run instead)
    bn_recalibrate: int = 0              # before each validation, BatchNorm statistics recomputed on N whole training
                                         # crops (depthkit.training.batchnorm; for patch-trained models); 0 = keep the
                                         # running ones
    augment: bool | dict[str, Any] = True
    optimizer: str = "sgd"               # sgd | adam
    lr: float = 0.01
    momentum: float = 0.9
    weight_decay: float = 1e-4
    lr_step: int = 5                     # epochs between learning-rate cuts
    lr_gamma: float = 0.8                # factor at each cut (0.8 = cut by 20 %)
    batch_size: int = 16
    epochs: int = 15
    max_batches: int | None = None       # cap on batches per epoch (smoke runs)
    max_minutes: float | None = None     # stop after the epoch that would overrun this wall-clock budget
    seed: int = 0
    device: str = "auto"                 # auto | cpu | cuda | cuda:N
    amp: bool = True                     # mixed precision (CUDA only)
    threads: int | None = None           # torch.set_num_threads
    workers: int = 0                     # DataLoader worker processes
    progress: bool = True                # progress bar on stderr
    val_metric: str = "mae"              # lower is better: picks best.pt

    @property
    def out_path(self) -> Path:
        return Path(self.out_dir)


#: Largest training crop side (pixels): above the largest frames of any supported dataset, below what one batch can
#: allocate (a crop of 99999×99999 was an OpenCV out-of-memory error).
MAX_CROP = 4096

#: Largest seed (numpy's generators refuse a negative one, torch.manual_seed one beyond 64 bits).
MAX_SEED = 2**63 - 1
#: Most pixels in one training batch (batch_size × patch, or × crop): 16 crops of 4096×4096 (268 M) need ~40 GB of
#: activations even for the smallest EDNet (about 150 bytes a pixel at base_width 4), an out-of-memory kill.
MAX_BATCH_PIXELS = 32_000_000
#: Most epochs a config may ask for (the paper trains 15; 10**12 ran for ever, one checkpoint per epoch).
MAX_EPOCHS = 10_000
#: Fields read as numbers when written 1e-3 (see `_exponent_number`).
_FLOAT_FIELDS = ("lr", "momentum", "weight_decay", "lr_gamma", "alpha", "val_fraction", "max_minutes",
                 "confidence_weight")
_EXPONENT = re.compile(r"[-+]?([0-9]+\.?[0-9]*|\.[0-9]+)[eE][-+]?[0-9]+")  # ASCII: \d also takes "１"


def _exponent_number(value: Any) -> Any:
    """`value` as a float when it is text in exponent notation (`1e-3`, `5E4`), which PyYAML's YAML 1.1 reads as text;
    anything else unchanged.

    >>> _exponent_number("1e-3"), _exponent_number("abc"), _exponent_number(2)
    (0.001, 'abc', 2)
    """
    return float(value) if isinstance(value, str) and _EXPONENT.fullmatch(value.strip()) else value


_EDGE_KEYS = ("segment", "segment_params", "edge", "edge_params")
_CHOICES = {"loss": ("l1", "l2", "edge_l1"), "optimizer": ("sgd", "adam"), "val_metric": ("mae", "rmse", "rel"),
            "samples_dist": ("uniform", "log"), "loss_space": ("depth", "relative")}


def _check_keys(given: dict, accepted: list[str], where: str) -> None:
    for key in given:
        if key not in accepted:
            close = difflib.get_close_matches(str(key), accepted, n=1)
            hint = f"; did you mean '{close[0]}'?" if close else ""
            raise UsageError(f"{where}: unknown key '{key}'{hint}")


def config_from_dict(values: dict[str, Any], where: str = "config", base: Path | None = None) -> TrainConfig:
    """A validated `TrainConfig`; `where` names the source in errors, `base` resolves relative paths."""
    from depthkit.models.net import normalise_spec
    from depthkit.training.augment import AugmentConfig

    if not isinstance(values, dict):
        raise UsageError(f"{where}: expected a mapping of training settings, got {type(values).__name__}")
    names = [f.name for f in dataclasses.fields(TrainConfig)]
    _check_keys(values, names, where)
    cfg = TrainConfig(**values)
    for key in _FLOAT_FIELDS:  # YAML 1.1 (PyYAML) reads 1e-3 as text; YAML 1.2, JSON and plugin parameters as a number
        setattr(cfg, key, _exponent_number(getattr(cfg, key)))
    for key, choices in _CHOICES.items():
        if getattr(cfg, key) not in choices:
            raise UsageError(f"{where}: {key} must be one of {', '.join(choices)}, got {getattr(cfg, key)!r}")
    cfg.model = normalise_spec(cfg.model, f"{where}: model")
    if isinstance(cfg.augment, dict):
        _check_keys(cfg.augment, [f.name for f in dataclasses.fields(AugmentConfig)], f"{where}: augment")
        _check_augment(cfg.augment, f"{where}: augment")
    elif not isinstance(cfg.augment, bool):
        raise UsageError(f"{where}: augment must be true, false or a mapping of ranges")
    if cfg.edges is not None:
        if not isinstance(cfg.edges, dict):
            raise UsageError(f"{where}: edges must be a mapping (segment, edge, *_params) or null")
        _check_keys(cfg.edges, list(_EDGE_KEYS), f"{where}: edges")
        for key in ("segment_params", "edge_params"):
            if cfg.edges.get(key) is not None and not isinstance(cfg.edges[key], dict):
                raise UsageError(f"{where}: edges: {key} must be a mapping of parameters, got {cfg.edges[key]!r}")
        for key in ("segment", "edge"):
            if cfg.edges.get(key) is not None and not isinstance(cfg.edges[key], str):
                raise UsageError(f"{where}: edges: {key} must be a plugin name, got {cfg.edges[key]!r}")
    if cfg.loss == "edge_l1" and cfg.edges is None:
        raise UsageError(f"{where}: loss edge_l1 needs 'edges' (segment and edge plugins)")
    s = cfg.samples
    if isinstance(s, bool) or not (isinstance(s, int) and s > 0 or isinstance(s, list) and len(s) == 2
                                   and all(isinstance(x, int) and x > 0 for x in s) and s[0] <= s[1]):
        raise UsageError(f"{where}: samples must be a positive integer or [min, max], got {s!r}")
    cfg.sampler = sampler_spec(cfg.sampler, where)
    if isinstance(cfg.val_samples, bool) or not isinstance(cfg.val_samples, int) or cfg.val_samples < 1:
        raise UsageError(f"{where}: val_samples must be a positive integer, got {cfg.val_samples!r}")
    if cfg.noise is not None:
        from depthkit.noise import parse_noise

        try:
            parsed = parse_noise(cfg.noise)
        except UsageError as err:
            raise UsageError(f"{where}: noise: {err}") from None
        if parsed.needs_scene:
            raise UsageError(f"{where}: noise: parallax is not available in training (augmented crops are scaled "
                             "and rotated: no camera to place the sensor with); use relative, stereo, outliers or "
                             "quantize")
        cfg.noise = parsed.text or None
    if not _whole(cfg.prior_draws, 0):
        raise UsageError(f"{where}: prior_draws must be an integer ≥ 0 (0 = no cache), got {cfg.prior_draws!r}")
    if not isinstance(cfg.samplers, dict) or not cfg.samplers or any(
            isinstance(v, bool) or not isinstance(v, (int, float)) or v < 0 for v in cfg.samplers.values()) \
            or sum(cfg.samplers.values()) <= 0:
        raise UsageError(f"{where}: samplers must map sampler names to non-negative shares, got {cfg.samplers!r}")
    for name in cfg.samplers:
        if name != "random":
            raise UsageError(f"{where}: samplers: unknown sampler '{name}' (available: random)")
    if cfg.sampler["sampler"] != "random" and cfg.model.get("in_channels") == 5 and cfg.prior_draws > 0:
        raise UsageError(f"{where}: sampler '{cfg.sampler['sampler']}' is not drawn by the prior cache yet; "
                         "use prior_draws: 0 (prior computed per item) or the random sampler")
    if (isinstance(cfg.confidence_weight, bool) or not isinstance(cfg.confidence_weight, (int, float))
            or cfg.confidence_weight < 0):
        raise UsageError(f"{where}: confidence_weight must be a number ≥ 0, got {cfg.confidence_weight!r}")
    if cfg.confidence_weight > 0 and not cfg.model.get("confidence"):
        raise UsageError(f"{where}: confidence_weight needs a model with confidence: true")
    if not (isinstance(cfg.crop, list) and len(cfg.crop) == 2
            and all(isinstance(x, int) and not isinstance(x, bool) and 8 <= x <= MAX_CROP for x in cfg.crop)):
        raise UsageError(f"{where}: crop must be [width, height] in pixels (each 8..{MAX_CROP}), got {cfg.crop!r}")
    if not _whole(cfg.seed, 0, MAX_SEED):
        raise UsageError(f"{where}: seed must be an integer from 0 to 2**63 - 1, got {cfg.seed!r}")
    if cfg.patch is not None and not (isinstance(cfg.patch, list) and len(cfg.patch) == 2
                                      and all(isinstance(x, int) and x >= 8 for x in cfg.patch)
                                      and cfg.patch[0] <= cfg.crop[0] and cfg.patch[1] <= cfg.crop[1]):
        raise UsageError(f"{where}: patch must be null or [width, height] within the crop {cfg.crop!r}, got "
                         f"{cfg.patch!r}")
    if isinstance(cfg.bn_recalibrate, bool) or not isinstance(cfg.bn_recalibrate, int) or cfg.bn_recalibrate < 0:
        raise UsageError(f"{where}: bn_recalibrate must be an integer ≥ 0 (training frames; 0 = off), got "
                         f"{cfg.bn_recalibrate!r}")
    for key, low, high, closed in (("lr", 0.0, math.inf, False), ("momentum", 0.0, 1.0, True),
                                   ("weight_decay", 0.0, math.inf, True), ("lr_gamma", 0.0, 1.0, False),
                                   ("alpha", 0.0, math.inf, True)):
        value = getattr(cfg, key)
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) \
                or not (low <= value if closed else low < value) or value > high:
            bound = f"{'≥' if closed else '>'} {low:g}" + (f" and ≤ {high:g}" if math.isfinite(high) else "")
            raise UsageError(f"{where}: {key} must be a finite number {bound}, got {value!r}")
    minutes = cfg.max_minutes
    if minutes is not None and (isinstance(minutes, bool) or not isinstance(minutes, (int, float))
                                or not math.isfinite(minutes) or minutes <= 0):
        raise UsageError(f"{where}: max_minutes must be a positive number of minutes or null, got {cfg.max_minutes!r}")
    for key in ("batch_size", "epochs", "lr_step"):
        if not _whole(getattr(cfg, key), 1):
            raise UsageError(f"{where}: {key} must be a positive integer, got {getattr(cfg, key)!r}")
    pixels = cfg.batch_size * math.prod(cfg.patch or cfg.crop)
    if pixels > MAX_BATCH_PIXELS:
        side, sides = ("patch", "patches") if cfg.patch else ("crop", "crops")
        size = "x".join(map(str, cfg.patch or cfg.crop))
        raise UsageError(f"{where}: batch_size {cfg.batch_size} of {size} {sides} is {pixels / 1e6:,.0f} M pixels a "
                         f"step, above {MAX_BATCH_PIXELS / 1e6:.0f} M (the activations would need tens of GB; the "
                         f"paper's 16 x 304x228 is 1.1 M); lower batch_size or the {side}")
    if cfg.epochs > MAX_EPOCHS:
        raise UsageError(f"{where}: epochs must be at most {MAX_EPOCHS} (each epoch validates and writes a "
                         f"checkpoint), got {cfg.epochs}; to train for a time budget, set max_minutes")
    _check_plain_fields(cfg, where)
    if cfg.init is not None and not isinstance(cfg.init, str):
        raise UsageError(f"{where}: init must be the path of a checkpoint or null, got {cfg.init!r}")
    if base is not None:
        if cfg.init and not Path(cfg.init).is_absolute() and (base / cfg.init).exists():
            cfg.init = str((base / cfg.init).resolve())
        if cfg.data and not Path(cfg.data).is_absolute():
            cfg.data = str((base / cfg.data).resolve()) if (base / cfg.data).exists() else cfg.data
    if cfg.data:
        data, out = Path(cfg.data).resolve(), Path(cfg.out_dir).resolve()
        if out == data or out in data.parents:
            raise UsageError(f"{where}: out_dir {cfg.out_dir} {'is' if out == data else 'holds'} the dataset folder "
                             f"{cfg.data}: checkpoints and caches would be written among the data; write the run "
                             "to another folder")
    return cfg


#: Most DataLoader worker processes (each imports torch: hundreds would exhaust memory and the process table).
MAX_WORKERS = 64
#: Most torch threads a config may ask for.
MAX_THREADS = 1024
#: Most cached prior draws per training frame (each is a full-size depth map on disk).
MAX_PRIOR_DRAWS = 1000
#: Most sparse samples per frame (above any image size training uses: 4096×4096 crops are 16.8 M pixels).
MAX_SAMPLES = MAX_CROP * MAX_CROP


def _check_augment(ranges: dict[str, Any], where: str) -> None:
    """The values of an `augment` mapping: enabled true/false, scale [low, high] with 0 < low ≤ high ≤ 4,
    rotation_deg in [0, 180], brightness/contrast/saturation in [0, 1], flip_p in [0, 1]."""
    def number(x: Any) -> bool:
        return not isinstance(x, bool) and isinstance(x, (int, float)) and math.isfinite(x)

    for key, value in ranges.items():
        if key == "enabled":
            ok = isinstance(value, bool)
            expected = "true or false"
        elif key == "scale":
            ok = (isinstance(value, (list, tuple)) and len(value) == 2 and all(number(x) for x in value)
                  and 0 < value[0] <= value[1] <= 4)
            expected = "[low, high] with 0 < low ≤ high ≤ 4"
        elif key == "rotation_deg":
            ok, expected = number(value) and 0 <= value <= 180, "degrees in [0, 180]"
        else:
            ok, expected = number(value) and 0 <= value <= 1, "a number in [0, 1]"
        if not ok:
            raise UsageError(f"{where}: {key} must be {expected}, got {value!r}")


def _whole(value: Any, low: int, high: int | None = None) -> bool:
    """True for an int (not a bool) in [low, high]."""
    return (isinstance(value, int) and not isinstance(value, bool) and value >= low
            and (high is None or value <= high))


def _check_plain_fields(cfg: TrainConfig, where: str) -> None:
    """Types and ranges of the fields `config_from_dict` does not check on its own: one `UsageError` each."""
    frac = cfg.val_fraction
    if isinstance(frac, bool) or not isinstance(frac, (int, float)) or not 0.0 <= frac < 1.0:
        raise UsageError(f"{where}: val_fraction must be a number in [0, 1), got {frac!r}")
    for key in ("limit", "val_limit", "max_batches"):
        value = getattr(cfg, key)
        if value is not None and not _whole(value, 1):
            raise UsageError(f"{where}: {key} must be a positive integer or null, got {value!r}")
    if cfg.threads is not None and not _whole(cfg.threads, 1, MAX_THREADS):
        raise UsageError(f"{where}: threads must be an integer from 1 to {MAX_THREADS} or null, got {cfg.threads!r}")
    if not _whole(cfg.workers, 0, MAX_WORKERS):
        raise UsageError(f"{where}: workers must be an integer from 0 to {MAX_WORKERS} (DataLoader processes; 0 = "
                         f"load in the training process), got {cfg.workers!r}")
    if not _whole(cfg.prior_draws, 0, MAX_PRIOR_DRAWS):
        raise UsageError(f"{where}: prior_draws must be an integer from 0 to {MAX_PRIOR_DRAWS}, got "
                         f"{cfg.prior_draws!r}")
    for key in ("amp", "progress"):
        if not isinstance(getattr(cfg, key), bool):
            raise UsageError(f"{where}: {key} must be true or false, got {getattr(cfg, key)!r}")
    if not isinstance(cfg.val_scenes, list) or not all(isinstance(x, (str, int)) and not isinstance(x, bool)
                                                        for x in cfg.val_scenes):
        raise UsageError(f"{where}: val_scenes must be a list of scene names, got {cfg.val_scenes!r}")
    cfg.val_scenes = [str(x) for x in cfg.val_scenes]
    for key, optional in (("data", True), ("out_dir", False), ("prior_cache", True), ("edge_cache", True),
                          ("protocol", False), ("device", False)):
        value = getattr(cfg, key)
        if (value is None and not optional) or (value is not None and (not isinstance(value, str) or not value)):
            kind = "a folder path" if key not in ("protocol", "device") else "a name"
            raise UsageError(f"{where}: {key} must be {kind} (text){' or null' if optional else ''}, got {value!r}")
    from depthkit.models.device import resolve_device

    resolve_device(cfg.device, f"{where}: device")  # the name, and CUDA there when asked for (the line names the file)
    for key in ("samples", "val_samples"):
        counts = getattr(cfg, key)
        if any(c > MAX_SAMPLES for c in (counts if isinstance(counts, list) else [counts])):
            raise UsageError(f"{where}: {key} must be at most {MAX_SAMPLES} (a sample per pixel of the largest "
                             f"crop), got {counts!r}")


def sampler_spec(value: Any, where: str = "config") -> dict[str, Any]:
    """`sampler` as a dict {sampler, options...} (see `depthkit.sampling.draw_samples`); a UsageError names a bad one.

    >>> sampler_spec("lidar")
    {'sampler': 'lidar'}
    """
    from depthkit.sampling import SAMPLERS

    spec = {"sampler": value} if isinstance(value, str) else dict(value) if isinstance(value, dict) else None
    if spec is None or spec.get("sampler", "random") not in SAMPLERS:
        raise UsageError(f"{where}: sampler must be one of {', '.join(SAMPLERS)} or a mapping with 'sampler', got "
                         f"{value!r}")
    spec.setdefault("sampler", "random")
    _check_keys(spec, ["sampler", "beams", "elevation", "azimuth_step", "detector", "samples"], f"{where}: sampler")
    if "beams" in spec or "elevation" in spec:  # data-free: refused here, not after the first epoch started
        from depthkit.sampling import HDL64_ELEVATION_DEG, lidar_beam_angles

        try:
            elevation = spec.get("elevation", HDL64_ELEVATION_DEG)
            if isinstance(elevation, str) or len(elevation) != 2:
                raise TypeError
            beams: Any = spec.get("beams", 64)
            lidar_beam_angles(beams, tuple(elevation))
        except UsageError as err:
            raise UsageError(f"{where}: sampler: {err}") from None
        except (TypeError, ValueError):
            raise UsageError(f"{where}: sampler: elevation must be [low, high] degrees, got "
                             f"{spec.get('elevation')!r}") from None
    return spec


def shipped_config(name: str) -> Path | None:
    """The shipped training config called `name` (with or without .yaml; see `depthkit pipelines list --all`)."""
    if "/" in name or "\\" in name:
        return None
    from depthkit.shipped import catalogue

    stem = name[:-5] if name.endswith(".yaml") else name
    return next((e["path"] for e in catalogue() if e["kind"] == "training" and e["name"] == stem), None)


def shipped_hint(name: str) -> str:
    """' (shipped training configs: …)' for a missing config, naming a shipped pipeline that was meant for run."""
    from depthkit.shipped import catalogue

    entries = catalogue()
    stem = name[:-5] if name.endswith(".yaml") else name
    pipelines = {e["name"] for e in entries if e["kind"] == "pipeline"}
    configs = ", ".join(e["name"] for e in entries if e["kind"] == "training")
    if stem in pipelines:
        return f" ({stem} is a shipped pipeline: depthkit run {stem}; shipped training configs: {configs})"
    return f" (nor a shipped training config: {configs})" if configs else ""


def load_config(path: str | Path, overrides: dict[str, Any] | None = None,
                given: dict[str, str] | None = None) -> TrainConfig:
    """Read a YAML training config; `overrides` (e.g. from the command line) win over the file. `given` names how
    an override was given (`{"device": "--device CUDA"}`): a refused value names that, not the file."""
    from depthkit.io.configfile import load_yaml, read_config_text
    from depthkit.io.paths import file_problem

    path = Path(path)
    problem = file_problem(path)
    if problem == "not found" and (shipped := shipped_config(str(path))) is not None:
        path, problem = shipped, None  # `depthkit train nyu-ednet-train`, as `depthkit pipelines list --all` says
    if problem is not None:
        raise UsageError(f"{path}: no such training config file{shipped_hint(str(path))}" if problem == "not found"
                         else f"{path}: training config file {problem}")
    values = load_yaml(read_config_text(path, "training config"), str(path)) or {}
    stages = values if isinstance(values, list) else values.get("stages") if isinstance(values, dict) else None
    if isinstance(stages, list) and all(isinstance(s, dict) and ("stage" in s or "type" in s) for s in stages):
        # was "unknown key 'inputs'; did you mean 'init'?" or "expected a mapping of training settings"
        raise UsageError(f"{path}: is a pipeline file (a list of stages), not a training config: depthkit run "
                         f"{path} (or depthkit validate {path})")
    if not isinstance(values, dict):
        raise UsageError(f"{path}: expected a mapping of training settings")
    values.update(overrides or {})
    try:
        return config_from_dict(values, str(path), base=path.parent)
    except UsageError as err:
        raise _named_as_given(err, str(path), given or {}) from None


def _named_as_given(err: UsageError, where: str, given: dict[str, str]) -> UsageError:
    """`err` ("CONFIG: KEY …") as "OPTION: KEY …" when KEY came from the command line (`given`): `train --device
    CUDA` said "CONFIG: device: expected auto, cpu, …", blaming a file that does not say CUDA."""
    text = str(err)
    found = re.match(r"(?:unknown key ')?([\w.]+)", text[len(where) + 2:]) if text.startswith(f"{where}: ") else None
    label = given.get(found.group(1)) if found else None
    return UsageError(f"{label}: {text[len(where) + 2:]}") if label else err


def config_to_dict(cfg: TrainConfig) -> dict[str, Any]:
    """Plain dict of the config (stored in checkpoints and metrics.json)."""
    return dataclasses.asdict(cfg)
