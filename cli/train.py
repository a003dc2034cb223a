"""`depthkit train CONFIG.yaml`: train EDNet or the Ma et al. baseline (see depthkit.training.config).

Multi-process: `torchrun --nproc_per_node N -m depthkit.training CONFIG.yaml` (gloo on CPU).
"""
from __future__ import annotations

import shlex
from pathlib import Path

import click

from depthkit.cli.errors import one_line, reports_errors
from depthkit.cli.options import sampler_options, sampling_settings


def _parse_override(text: str) -> tuple[str, object]:
    from depthkit.errors import UsageError
    from depthkit.pipeline import parse_value

    if "=" not in text:
        raise UsageError(f"--set: expected KEY=VALUE, got {text!r}")
    key, value = text.split("=", 1)
    if not key.strip():  # was "CONFIG: unknown key ''", blaming the file
        raise UsageError(f"--set {text!r}: expected KEY=VALUE (the KEY is empty)")
    return key.strip(), parse_value(value)


def _parse_overrides(overrides: tuple[str, ...]) -> tuple[dict[str, object], dict[str, str]]:
    """The --set texts as ({key: value}, {key: "--set TEXT"}); a key set twice to different values is a
    UsageError (the last one won)."""
    from depthkit.errors import UsageError

    values: dict[str, object] = {}
    texts: dict[str, str] = {}
    for text in overrides:
        key, value = _parse_override(text)
        if key in values and values[key] != value:
            raise UsageError(f"{texts[key]} and --set {text!r} set the same key to different values; give it once")
        values[key], texts[key] = value, f"--set {text!r}"
    return values, texts


def _set_by_option(values: dict[str, object], given: dict[str, str], key: str, value: object, flag: str) -> None:
    """`values[key] = value` for the option `flag` (`given[key] = flag`); a --set of that key to another value is a
    UsageError (the option won without a word: `--set out_dir=a --out b` trained into b)."""
    from depthkit.errors import UsageError

    if key in values and values[key] != value:
        raise UsageError(f"{flag} and --set {key}={values[key]!r} both set the config's {key}; give one of them")
    values[key], given[key] = value, flag


def _missing_folders(path: Path) -> list[Path]:
    """`path` and its ancestors that do not exist yet, deepest first."""
    out = []
    p = path.absolute()
    while not p.exists() and p != p.parent:
        out.append(p)
        p = p.parent
    return out


def _remove_if_empty(folders: list[Path]) -> None:
    """Remove folders this run created that hold no file (empty sub-folders, e.g. a cache, count as empty)."""
    import os

    for folder in folders:
        if not folder.is_dir():
            continue
        if any(files for _, _, files in os.walk(folder)):
            return  # the run wrote something (a checkpoint): keep it and everything above
        for dirpath, _, _ in sorted(os.walk(folder), key=lambda e: -len(e[0])):
            try:
                os.rmdir(dirpath)
            except OSError:
                return


@click.command("train", context_settings={"help_option_names": ["-h", "--help"]})
@click.argument("config", type=click.Path(dir_okay=False, path_type=str))
@click.option("--resume", is_flag=True, help="Continue from OUT_DIR/last.pt (optimiser, schedule and epoch included).")
@click.option("--resume-from", type=click.Path(dir_okay=False), default=None,
              help="Continue from this checkpoint instead.")
@click.option("--overwrite", is_flag=True,
              help="Replace the previous run in OUT_DIR (without it or --resume, such a folder is refused).")
@click.option("--out", "out_dir", default=None, help="Output folder (overrides out_dir in the config).")
@click.option("--device", default=None, help="auto, cpu, cuda or cuda:N (overrides the config).")
@click.option("--set", "overrides", multiple=True, metavar="KEY=VALUE",
              help="Override a config key (YAML value), repeatable.")
@sampler_options(default="the config's sampler")
@reports_errors
def train_command(config: str, resume: bool, resume_from: str | None, overwrite: bool, out_dir: str | None,
                  device: str | None, overrides: tuple[str, ...], sampler: str | None, beams: int | None,
                  elevation: str | None, detector: str | None, noise: str | None) -> None:
    """Train a depth-completion network from the YAML file CONFIG; writes checkpoints and metrics.

    --sampler (with --beams/--elevation/--detector) sets the config's `sampler`: the sparse
    input of training and validation frames (the config's `samples` is the keypoint count).
    --noise sets the config's `noise` (depthkit.noise models applied to every frame's samples).
    """
    from depthkit.training.config import load_config
    from depthkit.training.trainer import check_previous_run, train

    values, given = _parse_overrides(overrides)
    if any(v is not None for v in (sampler, beams, elevation, detector)):
        chosen = sampling_settings(sampler, beams, elevation, detector)
        flag = next(f for f, v in (("--sampler", sampler), ("--beams", beams), ("--elevation", elevation),
                                   ("--detector", detector)) if v is not None)
        spec = {k: v for k, v in chosen.items() if k not in ("samples", "seed")}
        _set_by_option(values, given, "sampler", spec, flag)
    if noise is not None:
        from depthkit.noise import parse_noise

        _set_by_option(values, given, "noise", parse_noise(noise).text or None, f"--noise {shlex.quote(noise)}")
    if out_dir is not None:
        _set_by_option(values, given, "out_dir", out_dir, f"--out {shlex.quote(one_line(out_dir))}")
    if device is not None:
        _set_by_option(values, given, "device", device, f"--device {shlex.quote(device)}")
    cfg = load_config(config, values, given)
    check_previous_run(cfg.out_path, resume_from or resume, overwrite)  # before torch is imported
    made = _missing_folders(cfg.out_path)
    try:
        result = train(cfg, resume=resume_from or resume, overwrite=overwrite)
    except BaseException:
        _remove_if_empty(made)  # a config/data error (or Ctrl-C) before any checkpoint leaves nothing behind
        raise
    if result.get("rank", 0) != 0:  # under torchrun only rank 0 reports
        return
    if result.get("finished_before"):
        # --resume-from CKPT --out NEW left NEW behind, empty, and named it as the run that had trained
        _remove_if_empty(made)
        done = result["last_epoch"]
        asked = f"all {done} epoch(s)" if cfg.epochs == done else f"{done} epoch(s), more than the {cfg.epochs}"
        run = f"checkpoint {one_line(resume_from)}" if resume_from else one_line(result["out_dir"])
        click.echo(f"depthkit: {run}: the run had already trained {asked} of the config; nothing to do, nothing "
                   f"written (raise epochs, e.g. --set epochs={done + 5}, to train on)", err=True)
        return
    best = result.get("best") or {}
    shown = ", ".join(f"{k} {best[k]:.4f}" for k in ("val_mae", "val_rmse") if k in best)
    stopped = (f" of {cfg.epochs} (stopped by {result['stopped']}: another epoch would pass it; raise it and "
               "--resume to train on)" if result.get("stopped") else "")
    click.echo(f"trained {result['last_epoch']} epoch(s){stopped}; best {shown or 'n/a'}; "
               f"checkpoints in {one_line(result['out_dir'])}")
