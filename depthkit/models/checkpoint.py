"""Self-describing checkpoints: the architecture spec (with its normalisation) travels with the weights.

A checkpoint is a `torch.save`d dict, loadable with `weights_only=True` (no pickled code):
```
{"format": "depthkit-checkpoint", "format_version": 1, "depthkit_version": "0.1.0",
 "spec": {...normalised model spec...}, "state_dict": {...}, "epoch": int, "metrics": {...},
 "config": {...training config...}, "training_state": {...optimiser/scheduler/RNG, optional}}
```
Checkpoints load within the same depthkit minor version (0.1.x reads 0.1.y); anything else —
a missing or corrupt file, another format, another version, another architecture than the one
asked for, weights that do not fit the spec (the first missing, unexpected or differently shaped
tensor is named, and so is a floating-point weight stored as integers, booleans or complex numbers), NaN or
infinite weights (a diverged run), negative BatchNorm variances — is a one-line `DataError` naming the file.
"""
from __future__ import annotations

import re
from pathlib import Path
from typing import Any

from depthkit.errors import DataError

FORMAT = "depthkit-checkpoint"
FORMAT_VERSION = 1


def _minor(version: str) -> tuple[str, ...]:
    return tuple(str(version).split(".")[:2])


def save_checkpoint(path: str | Path, model: Any, *, epoch: int = 0, metrics: dict | None = None,
                    config: dict | None = None, training_state: dict | None = None) -> Path:
    """Write `model` (a `DepthCompletionNet`, or DDP around one) atomically to `path`."""
    import torch

    from depthkit import __version__
    from depthkit.io.atomic import atomic_path, size_limit_reached

    net = getattr(model, "module", model)
    payload = {
        "format": FORMAT, "format_version": FORMAT_VERSION, "depthkit_version": __version__,
        "spec": net.spec, "state_dict": {k: v.detach().cpu() for k, v in net.state_dict().items()},
        "epoch": int(epoch), "metrics": dict(metrics or {}), "config": dict(config or {}),
    }
    if training_state is not None:
        payload["training_state"] = training_state
    with atomic_path(path) as tmp:
        try:
            torch.save(payload, tmp)
        except RuntimeError as err:  # torch's zip writer on a short write: "[enforce fail …] unexpected pos"
            from depthkit.io.outfolder import out_of_space

            full = out_of_space(OSError(str(err)), Path(tmp).parent)  # a short write, no errno
            why = "no space left on the device" if full is not None else \
                size_limit_reached(tmp) or str(err).splitlines()[0][:160]
            raise DataError(f"{path}: cannot write the checkpoint ({why})") from err
    return Path(path)


def check_checkpoint_path(path: Path) -> None:
    """A `DataError` naming `path` unless it is a regular file: a folder, a missing file, a broken link, or a named
    pipe or device (torch.load would wait on a pipe for ever, or read /dev/zero until memory runs out)."""
    from depthkit.io.paths import file_problem

    problem = file_problem(path)
    if problem == "is a folder, not a file":
        problem = "is a folder, not a checkpoint file"
    elif problem == "not found":
        problem = "no such file"
    elif problem is None and not path.is_file():
        problem = "is not a regular file (a named pipe or a device); expected a checkpoint written by depthkit train"
    if problem is not None:
        raise DataError(f"checkpoint {path}: {problem}")


def read_checkpoint(path: str | Path) -> dict[str, Any]:
    """The checkpoint dict after checking format and version; raises `DataError` naming `path`."""
    import torch

    from depthkit import __version__

    path = Path(path)
    check_checkpoint_path(path)
    try:
        data = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as err:  # torch raises many kinds on a damaged file
        # torch's own messages run to paragraphs; the exception type is what helps here
        raise DataError(f"checkpoint {path}: unreadable or corrupt, not a depthkit checkpoint "
                        f"({err.__class__.__name__})") from None
    if not isinstance(data, dict) or data.get("format") != FORMAT:
        raise DataError(f"checkpoint {path}: not a depthkit checkpoint (no '{FORMAT}' header)")
    if isinstance(data.get("format_version"), bool) or data.get("format_version") != FORMAT_VERSION:
        raise DataError(f"checkpoint {path}: format version {data.get('format_version')!r}, this depthkit reads "
                        f"version {FORMAT_VERSION}")
    written = data.get("depthkit_version")
    if not isinstance(written, str) or not re.fullmatch(r"\d+\.\d+(\.\S*)?", written):
        # was "written by depthkit None, ...; retrain or use depthkit None"
        raise DataError(f"checkpoint {path}: 'depthkit_version' must be the version that wrote it (text such as "
                        f"{__version__}), got {str(written)[:40]!r}; the file was altered or damaged")
    if _minor(written) != _minor(__version__):
        raise DataError(f"checkpoint {path}: written by depthkit {written}, this is depthkit {__version__} "
                        "(checkpoints load within the same minor version); retrain or use depthkit "
                        f"{'.'.join(_minor(written))}")
    if not isinstance(data.get("spec"), dict) or not isinstance(data.get("state_dict"), dict):
        raise DataError(f"checkpoint {path}: missing 'spec' or 'state_dict'")
    epoch = data.get("epoch", 0)
    if isinstance(epoch, bool) or not isinstance(epoch, int) or epoch < 0:
        raise DataError(f"checkpoint {path}: 'epoch' must be a whole number ≥ 0, got {str(epoch)[:40]!r}")
    return data


def _shape(t: Any) -> str:
    return "x".join(map(str, getattr(t, "shape", ()))) or "scalar"


def _dtype(t: Any) -> str:
    """'float32' for a torch.float32 tensor."""
    return str(t.dtype).removeprefix("torch.")


def load_weights(model: Any, state_dict: dict[str, Any], path: str | Path) -> None:
    """Load `state_dict` into `model` (strict); a one-line `DataError` naming `path` and the first tensor that
    is missing, unexpected, not a tensor, of another shape, or NaN / infinite."""
    check_weights(model, state_dict, path)
    _load_checked(model, state_dict, path)


def _load_checked(model: Any, state_dict: dict[str, Any], path: str | Path) -> None:
    """`model.load_state_dict(state_dict)` after `check_weights` passed (torch's own refusal still one line)."""
    name = getattr(model, "spec", {}).get("name", "model")
    try:
        model.load_state_dict(state_dict, strict=True)
    except (RuntimeError, TypeError, ValueError) as err:
        first = str(err).splitlines()[0][:160]
        raise DataError(f"checkpoint {path}: weights do not fit its '{name}' architecture ({first})") from None


def first_non_finite(state_dict: dict[str, Any]) -> str | None:
    """The name of the first floating-point tensor of `state_dict` holding NaN or ±inf, else None."""
    import torch

    return next((str(k) for k, v in state_dict.items()
                 if isinstance(v, torch.Tensor) and v.is_floating_point() and not bool(torch.isfinite(v).all())), None)


def check_weights(model: Any, state_dict: dict[str, Any], path: str | Path) -> None:
    """The checks of `load_weights` without loading; `model` may live on the meta device (shapes only)."""
    import torch

    name = getattr(model, "spec", {}).get("name", "model")
    own = model.state_dict()
    problem = None
    missing = [k for k in own if k not in state_dict]
    unexpected = [k for k in state_dict if k not in own]
    if missing:
        problem = f"no weights for {missing[0]}" + (f" and {len(missing) - 1} more" if len(missing) > 1 else "")
    elif unexpected:
        problem = f"unexpected weights {unexpected[0]}" + (f" and {len(unexpected) - 1} more"
                                                           if len(unexpected) > 1 else "")
    else:
        for key, mine in own.items():
            theirs = state_dict[key]
            if not isinstance(theirs, torch.Tensor):
                problem = f"{key} is a {type(theirs).__name__}, not a tensor"
            elif tuple(theirs.shape) != tuple(mine.shape):
                problem = f"{key} is {_shape(theirs)} in the file, {_shape(mine)} in this architecture"
            if problem:
                break
    if problem:
        raise DataError(f"checkpoint {path}: weights do not fit its '{name}' architecture ({problem}; was it "
                        "written for another model or width?)")
    # load_state_dict casts silently: integer or boolean weights would be truncated, complex ones lose a part
    cast = next((k for k, mine in own.items() if mine.is_floating_point() and isinstance(state_dict[k], torch.Tensor)
                 and not state_dict[k].is_floating_point()), None)
    if cast is not None:
        raise DataError(f"checkpoint {path}: {cast} is stored as {_dtype(state_dict[cast])}, not as floating-point "
                        f"numbers ({_dtype(own[cast])} in the '{name}' architecture); the file was altered or damaged")
    bad = first_non_finite(state_dict)
    if bad is not None:
        raise DataError(f"checkpoint {path}: holds NaN or infinite weights ({bad}); it comes from a diverged "
                        "training run")
    negative = next((str(k) for k, v in state_dict.items() if str(k).endswith("running_var")
                     and isinstance(v, torch.Tensor) and bool((v < 0).any())), None)
    if negative is not None:  # BatchNorm takes its square root: every prediction would be NaN
        raise DataError(f"checkpoint {path}: {negative} holds negative variances, which no training run writes; "
                        "the file is damaged")


def load_model(path: str | Path, expect: str | None = None, device: str = "cpu") -> tuple[Any, dict[str, Any]]:
    """(model in eval mode on `device`, checkpoint dict without weights); `expect` = "ednet" / "ma" / None."""
    from depthkit.errors import UsageError
    from depthkit.models.net import DepthCompletionNet, meta_model

    data = read_checkpoint(path)
    name = data["spec"].get("name")
    if expect is not None and name != expect:
        from depthkit.models.net import ARCH_DEFAULTS

        use = f"use predict.{name} for it" if name in ARCH_DEFAULTS else \
            f"depthkit knows {', '.join(ARCH_DEFAULTS)} only"
        raise DataError(f"checkpoint {path}: holds a {str(name)[:40]!r} model, not '{expect}' ({use})")
    try:
        shell = meta_model(data["spec"])
    except UsageError as err:
        raise DataError(f"checkpoint {path}: invalid model spec ({err})") from None
    # the spec is checked against the stored weights before any memory is taken: a small file whose spec claims a
    # 30 GB network was an out-of-memory kill
    check_weights(shell, data["state_dict"], path)
    model = DepthCompletionNet(data["spec"])
    _load_checked(model, data["state_dict"], path)  # checked on the shell above: the same names and shapes
    info = {k: v for k, v in data.items() if k not in ("state_dict", "training_state")}
    return model.to(device).eval(), info
