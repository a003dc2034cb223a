"""`depthkit evaluate` (metrics over a dataset) and `depthkit batch` (outputs for every frame).

Both only parse options; `depthkit.runner` runs the frames (local pool or Ray), writes the
run folder, resumes and records failures.
"""
from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import click

from depthkit.cli.errors import CommandError, one_line, reports_errors
from depthkit.cli.options import (
    BATCH_SAMPLER_DEFAULT,
    NUMBER,
    SAMPLER_DEFAULT_MAP,
    SEED,
    WHOLE,
    Whole,
    check_mesh_options,
    check_seed_used,
    mesh_options,
    out_option,
    output_options,
    output_settings,
    pipeline_argument,
    sampler_options,
    sampling_settings,
    set_option,
    simplify_settings,
)
from depthkit.cli.sources import (
    check_source_sampling,
    map_sampler,
    open_source_dataset,
    sparse_source_options,
    warn_model_units,
)
from depthkit.io.frames import DEFAULT_MAX_PIXELS

_dataset = click.option("--dataset", required=True, type=click.Path(path_type=str),
                        help="Dataset folder (NYU-style, Open3D, TUM, Ma .h5, KITTI val_selection_cropped or the "
                             "official trees) or .h5 file.")
_protocol = click.option("--protocol", type=click.Choice(["auto", "ma", "kitti", "none"]), default="auto",
                         show_default=True,
                         help="ma: Ma et al. NYU crop to 304x228 (auto applies it to 640x480 and 320x240 NYU frames); "
                              "kitti: the KITTI benchmark's bottom-centre 1216x352 crop; none: as stored.")
_limit = click.option("--limit", type=Whole(min=1), default=None, help="Use only the first N frames.")
max_pixels_option = click.option(
    "--max-pixels", type=Whole(min=4), default=DEFAULT_MAX_PIXELS, show_default=True,
    help="Refuse a dataset whose frames are larger, before any work (memory and time grow with the pixels).")


def run_options(fn: Callable) -> Callable:
    """--jobs, --backend, --ray-address, --on-error, --resume, --overwrite."""
    opts = [
        click.option("--jobs", default="1", show_default=True, metavar="N|auto",
                     help="Frames in parallel: N local worker processes (one thread each), auto = the cores available; "
                          "with --backend ray and no --ray-address, the CPUs of the local Ray (there 1, the default, "
                          "means every usable core)."),
        click.option("--backend", type=click.Choice(["local", "ray"]), default="local", show_default=True,
                     help="local processes, or Ray tasks (pip install 'depthkit[ray]')."),
        click.option("--ray-address", default=None, metavar="HOST:PORT",
                     help="A running Ray cluster (HOST:PORT, ray://HOST:PORT or auto); default: RAY_ADDRESS when "
                          "set, else start a local Ray. Multi-node batch runs need --out on a filesystem every node "
                          "sees."),
        click.option("--on-error", type=click.Choice(["skip", "stop"]), default="skip", show_default=True,
                     help="A frame that fails: record it in failures.csv and go on (exit 1 at the end), or stop."),
        click.option("--resume", is_flag=True, help="Continue in --out: skip frames already complete with the same "
                                                    "inputs, pipeline and sampling."),
        click.option("--overwrite", is_flag=True, help="Replace a non-empty --out that depthkit did not write."),
    ]
    for opt in reversed(opts):
        fn = opt(fn)
    return fn


def _jobs(jobs: str) -> int:
    from depthkit.runner import parse_jobs

    return parse_jobs(jobs)


def _check_folder_flags(resume: bool, overwrite: bool) -> None:
    """`--resume` with `--overwrite`: refused before anything is read or written (`runner.run.check_folder_flags`)."""
    from depthkit.runner.run import check_folder_flags

    check_folder_flags(resume, overwrite)


def _check_backend(backend: str, ray_address: str | None) -> None:
    if ray_address and backend != "ray":
        raise CommandError("--ray-address needs --backend ray", 2)
    if backend == "ray":
        from depthkit.runner.ray_backend import import_ray

        import_ray()


def says_what_stays(fn: Callable) -> Callable:
    """`--on-error stop`, a full disk, a write that failed: the one line also says what stays in --out (the
    runner's `note`).

    SIGINT/SIGTERM need nothing here: `depthkit.cli.errors.run_guarded` prints the
    interruption with the same note (exit 130/143).
    """
    import functools

    @functools.wraps(fn)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        from depthkit.errors import DepthkitError, NoSpaceError

        try:
            return fn(*args, **kwargs)
        except DepthkitError as err:
            note = getattr(err, "note", "")
            # a write that failed (a file-size limit, EIO) says what stays too, as a full disk does
            if note and ("stopped" in str(err) or "cannot write" in str(err) or isinstance(err, NoSpaceError)):
                raise CommandError(f"{err}; {note}", err.exit_code) from None
            raise

    return wrapper


def _run(ctx: click.Context, fn: Callable[[], Any], out_dir: str) -> Any:
    """Call `fn` with the error note of `batch`/`evaluate` (what stays in --out); used by `fuse`."""
    return says_what_stays(fn)()


def _report_failures(failed: list[str], total: int, out_dir: str) -> None:
    """Exit 1 when a frame failed; the line says when none succeeded (and their one reason, when they share it:
    flat images under --sampler keypoints), where `--out` holds only failures.csv and the summary."""
    if not failed:
        return
    shown = ", ".join(failed[:5]) + (", ..." if len(failed) > 5 else "")
    report = Path(out_dir) / "failures.csv"
    if len(failed) < total:
        raise CommandError(f"{len(failed)} of {total} frames failed ({shown}); see {report}", 1)
    import csv

    reasons: set[tuple[str, str]] = set()
    try:
        with open(report, newline="", encoding="utf-8") as fh:
            reasons = {(row.get("stage") or "", row.get("reason") or "") for row in csv.DictReader(fh)}
    except (OSError, ValueError, csv.Error):
        pass
    every, at = (f"all {total} frames", "all at") if total > 1 else ("the only frame", "at")  # was "all 1 frames"
    same = f", {at} {next(iter(reasons))[0]}: {next(iter(reasons))[1]}" if len(reasons) == 1 else ""
    raise CommandError(f"no frame succeeded: {every} failed ({shown}){one_line(same)}; see {report}", 1)


@click.command("evaluate")
@pipeline_argument
@_dataset
@click.option("--samples", type=WHOLE, default=None,
              help="Sparse samples per frame: drawn from valid ground truth (random, keypoints: default 200) or the "
                   "most to keep (lidar, dataset: default all).")
@click.option("--seed", type=SEED, default=0, show_default=True,
              help="Sampling seed (a whole number ≥ 0, of any size).")
@sampler_options(default=SAMPLER_DEFAULT_MAP)
@_protocol
@_limit
@max_pixels_option
@set_option
@out_option
@run_options
@click.option("--save-images", is_flag=True,
              help="Also write each frame's depth, error and RGB+depth overlay PNGs to --out/frames/<frame>/.")
@output_options(point_clouds=False)
@sparse_source_options()
@click.pass_context
@reports_errors
@says_what_stays
def evaluate_command(ctx, pipeline, dataset, samples, seed, sampler, beams, elevation, detector, noise, protocol, limit,
                     max_pixels, overrides, out_dir, jobs, backend, ray_address, on_error, resume, overwrite,
                     save_images, depth_png_scale, color_max, **source) -> None:
    """Run PIPELINE over --dataset; write per_frame.csv, summary.md, cdf.png and summary.json to --out."""
    from depthkit.cli.run import load_pipeline
    from depthkit.datasets.base import check_frame_size, check_ground_truth, check_sampler_input, first_sample
    from depthkit.errors import UsageError
    from depthkit.evaluation import markdown_table, run_evaluation
    from depthkit.io.exports import check_scale_for_dataset

    quiet = bool(ctx.obj and ctx.obj.get("quiet"))
    n_jobs = _jobs(jobs)
    _check_folder_flags(resume, overwrite)
    sampler = map_sampler(sampler, source)  # --sparse-map: its points are the samples
    _check_backend(backend, ray_address)
    output_settings(depth_png_scale, color_max)  # a bad value is named first
    given = [flag for flag, value in (("--depth-png-scale", depth_png_scale), ("--color-max", color_max))
             if value is not None]
    if given and not save_images:  # was ignored, exit 0: evaluate writes no depth PNG or colour map without it
        raise UsageError(f"{', '.join(given)}: set{'s' if len(given) == 1 else ''} the per-frame images of "
                         "--save-images, and evaluate writes none without it; add --save-images or drop "
                         f"{'it' if len(given) == 1 else 'them'}")
    pipe = load_pipeline(pipeline, overrides)
    ds = open_source_dataset(dataset, protocol=protocol, limit=limit, **source)
    check_frame_size(ds, max_pixels)
    if samples is None and (sampler or "random") in ("random", "keypoints"):
        samples = 200
    sampling = sampling_settings(sampler, beams, elevation, detector, samples, seed, noise)
    check_seed_used(ctx, sampling)
    check_source_sampling(ds, sampling)
    check_sampler_input(ds, sampling)
    check_ground_truth(ds)
    outputs = output_settings(depth_png_scale, color_max)
    if save_images and len(ds):
        check_scale_for_dataset(first_sample(ds), depth_png_scale)
    outputs.pop("point_clouds")
    summary, report = run_evaluation(
        pipe, ds, sampling, out_dir=out_dir, progress=not quiet, backend=backend,
        jobs=n_jobs, ray_address=ray_address, on_error=on_error, resume=resume, overwrite=overwrite,
        protected=[pipe.source], save_images=save_images, outputs=outputs)
    click.echo(markdown_table(summary, report.execution.get("seconds_per_frame")))
    warn_model_units(ds, sampling)  # after the run: a refusal before it stays the command's only line
    if not quiet:
        click.echo(f"depthkit: wrote {one_line(str(Path(out_dir) / 'summary.json'))}", err=True)
    _report_failures(summary["failed"], len(ds), out_dir)


@click.command("batch")
@pipeline_argument
@_dataset
@click.option("--samples", type=WHOLE, default=None,
              help="Draw N samples from ground truth (default: the dataset's own sparse input, or 200 random "
                   "samples when it has none; with --sampler, random/keypoints default 200, lidar/dataset keep all "
                   "unless given).")
@click.option("--seed", type=SEED, default=0, show_default=True,
              help="Sampling seed (a whole number ≥ 0, of any size).")
@sampler_options(default=BATCH_SAMPLER_DEFAULT)
@_protocol
@_limit
@max_pixels_option
@set_option
@out_option
@mesh_options
@output_options()
@run_options
@click.option("--write-from", type=click.Choice(["workers", "driver"]), default="workers", show_default=True,
              help="Who writes the frame folders: the workers (--out on a shared filesystem) or the driver (workers "
                   "send the files back).")
@click.option("--frame-timeout", type=NUMBER, default=None, metavar="SECONDS",
              help="Stop a frame still running after SECONDS (--backend local; frames then run in worker "
                   "processes, even with --jobs 1): its worker is replaced, the frame recorded in failures.csv "
                   "(stage timeout), the batch goes on. At most 604800 (a week). Default: no limit.")
@sparse_source_options()
@click.pass_context
@reports_errors
@says_what_stays
def batch_command(ctx, pipeline, dataset, samples, seed, sampler, beams, elevation, detector, noise, protocol, limit,
                  max_pixels, overrides, out_dir, no_meshes, simplify_ratio, target_faces, min_piece_faces,
                  depth_png_scale, color_max, point_clouds, jobs, backend, ray_address, on_error, resume, overwrite,
                  write_from, frame_timeout, **source) -> None:
    """Run PIPELINE on every frame of --dataset; each frame's outputs go to --out/<frame>/."""
    from depthkit.cli.run import load_pipeline
    from depthkit.datasets.base import check_frame_size, check_sampler_input, first_sample
    from depthkit.io.exports import check_scale_for_dataset
    from depthkit.runner.batch import run_batch
    from depthkit.runner.run import check_frame_timeout

    quiet = bool(ctx.obj and ctx.obj.get("quiet"))
    n_jobs = _jobs(jobs)
    _check_folder_flags(resume, overwrite)
    sampler = map_sampler(sampler, source)  # --sparse-map: its points are the samples
    check_frame_timeout(frame_timeout, backend)
    _check_backend(backend, ray_address)
    simplify = simplify_settings(simplify_ratio, target_faces, min_piece_faces, no_meshes)
    pipe = load_pipeline(pipeline, overrides)
    if simplify and not no_meshes:
        from depthkit.registry import get

        check_mesh_options([(s.key, tuple(get(s.stage, s.plugin).provides)) for s in pipe.stages], simplify)
    ds = open_source_dataset(dataset, protocol=protocol, limit=limit, **source)
    check_frame_size(ds, max_pixels)
    if samples is None and sampler in ("random", "keypoints"):
        samples = 200
    from depthkit.io.outfolder import check_name_lengths, check_output_folder
    from depthkit.runner.worker import WORK_DIR

    check_name_lengths(out_dir, "--out")  # first: a name no file system takes makes the stat below an OSError
    # a part of run_batch's check, before the notice below: a refused --out is the command's only line. A folder
    # holding a run's work folder is left to run_batch, which first clears a killed run's leftovers from it
    if not (Path(out_dir) / WORK_DIR).exists():
        if resume:
            from depthkit.runner.folder import check_resumable

            check_resumable(Path(out_dir), out_dir)
        check_output_folder(out_dir, [pipe.source], overwrite=overwrite)
    # the first frame that loads stands for the dataset: a broken frame 0 is recorded in failures.csv, as any other
    if samples is None and sampler is None and len(ds) and first_sample(ds).sparse is None \
            and first_sample(ds).sparse_error is None:  # a frame whose own file is unreadable fails alone
        import logging

        samples = 200  # as evaluate: a dataset without its own sparse input gets 200 random ground-truth samples
        logging.getLogger("depthkit").warning("%s has no sparse input of its own: drawing 200 random samples per frame "
                                              "from its ground truth (--samples N to choose, --sampler for another "
                                              "pattern)", dataset)
    elif samples is None and sampler is None and len(ds):
        sampler = "dataset"  # the frames take the dataset's own samples: summary.json said sampler random
    sampling = sampling_settings(sampler, beams, elevation, detector, samples, seed, noise)
    check_seed_used(ctx, sampling)
    check_source_sampling(ds, sampling)
    check_sampler_input(ds, sampling)
    outputs = output_settings(depth_png_scale, color_max, point_clouds)
    if len(ds):
        check_scale_for_dataset(first_sample(ds), depth_png_scale)
    summary, _ = run_batch(
        pipe, ds, sampling, out_dir, meshes=not no_meshes, simplify=simplify, outputs=outputs,
        progress=not quiet, backend=backend, jobs=n_jobs, ray_address=ray_address, on_error=on_error, resume=resume,
        overwrite=overwrite, protected=[pipe.source], write_from=write_from, frame_timeout=frame_timeout)
    click.echo(str(out_dir))
    warn_model_units(ds, sampling)  # after the run, as evaluate
    _report_failures(summary["failed"], len(ds), out_dir)
