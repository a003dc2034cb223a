"""`depthkit run` and `depthkit validate`."""
from __future__ import annotations

import sys
import time
from typing import Any

import click

from depthkit.cli.errors import CommandError, one_line, reports_errors
from depthkit.cli.options import (
    LIMIT_KEYS,
    RUN_OUTPUT_DEFAULTS,
    check_mesh_options,
    check_scales_used,
    check_seed_used,
    input_options,
    merged_inputs,
    mesh_options,
    out_option,
    output_options,
    output_settings,
    overwrite_option,
    pipeline_argument,
    sampler_options,
    sampling_settings,
    set_option,
    simplify_settings,
)


def load_pipeline(path: str, overrides: tuple[str, ...] = ()):
    from depthkit.pipeline import Pipeline

    pipe = Pipeline.from_file(path)
    pipe.apply_overrides(overrides)
    return pipe


def available_fields(inputs: dict) -> set[str]:
    have = {"rgb", "sparse", "intrinsics"}
    if inputs.get("gt"):
        have.add("gt")
    if inputs.get("labels"):
        have.add("gt_labels")
    return have


INPUT_ROLES = ("rgb", "sparse", "intrinsics", "gt", "labels")


def check_pipeline_inputs(pipeline: str, inputs: dict[str, Any], given: dict[str, Any] | None = None,
                          owner: str = "") -> None:
    """A one-line DataError for a file of the pipeline's `inputs` (a role not `given` on the command line) that
    cannot be read. A copy of a shipped pipeline (`depthkit pipelines show room > my.yaml`) names its inputs
    relative to its own folder, so the message says where they were looked for, and the option that overrides one
    (`owner`: whose option it is, for a command that has none: validate said "--rgb FILE overrides it")."""
    from depthkit.errors import DataError
    from depthkit.io.paths import file_problem, tilde_note

    for role in INPUT_ROLES:
        path = inputs.get(role)
        if not path or (given or {}).get(role) is not None:
            continue
        problem = file_problem(path)
        if problem:
            raise DataError(f"{pipeline}: input '{role}': {path} {problem}{tilde_note(path)} (a pipeline's inputs are "
                            f"relative to its own folder; {owner}--{role} FILE overrides it)")


def check_file_scales(pipe, sparse: Any, gt: Any, given: dict[str, Any] | None = None) -> None:
    """A pipeline file's `sparse_scale` / `gt_scale` (those the command line's `given` does not replace) with a
    `sparse` / `gt` file of metres (a point list, a float .npy): refused naming the file's input (was
    "--sparse-scale: ...", an option not given; `validate` passed it)."""
    from depthkit.api import check_api_scales

    given = given or {}
    from_file = {k: None if given.get(k) is not None else pipe.inputs.get(k) for k in ("sparse_scale", "gt_scale")}
    check_api_scales(sparse, from_file["sparse_scale"], gt, from_file["gt_scale"],
                     origin=f"given in {pipe.source}'s inputs")


def input_files(inputs: dict, resolved: list[dict], pipeline_file: str | None = None) -> dict[str, str]:
    """Every file the run reads, by role: the inputs, the pipeline file, and plugin parameters naming a file (a
    `{name}` template read with the frame's name: predict.file's `preds/{name}.npy`, whose folder `--out preds
    --overwrite` replaced)."""
    from depthkit.io.frames import frame_name
    from depthkit.pipeline import stage_files

    files = {role: inputs[role] for role in INPUT_ROLES if inputs.get(role)}
    if pipeline_file:
        files["pipeline"] = pipeline_file
    name = frame_name(inputs["rgb"]) if inputs.get("rgb") else ""
    for i, key, path in stage_files(resolved, name):
        stage = resolved[i - 1]
        files[f"stage {i} ({stage['stage']}.{stage['plugin']}).{key}"] = path
    return files


def run_frame(pipe, inputs: dict, out_dir: str, quiet: bool, meshes: bool = True, simplify: dict | None = None,
              overwrite: bool = False, pipeline_file: str | None = None, sampling: dict | None = None,
              outputs: dict | None = None, give_inputs: str = "on the command line or in the pipeline's 'inputs'"):
    """Validate, load, run and write one frame; `out_dir` changes only when every step succeeded.

    Returns (paths written, frame). The output folder is checked before any input is
    read (see `depthkit.io.outfolder.prepare_output`). `sampling` draws the sparse
    input from --gt (see `load_frame`); `outputs` are the extra `write_frame_files`
    settings (depth PNG scale, colour range, point clouds, preview); `give_inputs` says where a missing input goes.
    """
    from depthkit.io.exports import check_scale_before_run
    from depthkit.io.frames import load_frame
    from depthkit.io.manifest import input_key
    from depthkit.io.native import native_stderr
    from depthkit.io.outfolder import prepare_output
    from depthkit.io.outputs import check_object_count, write_frame_files

    drawn = sampling is not None and bool(sampling) and sampling.get("sampler") not in (None, "dataset")
    needed = ("rgb", "intrinsics") if drawn else ("rgb", "sparse", "intrinsics")
    missing = [k for k in needed if not inputs.get(k)]
    if missing:
        raise CommandError(f"missing input(s): {', '.join('--' + m for m in missing)} (give them {give_inputs})", 2)
    plugins = pipe.validate(available_fields(inputs))
    check_mesh_options([(p.qualified_name(), tuple(p.provides)) for p in plugins], simplify if meshes else None)
    resolved = pipe.resolved_data()
    files = input_files(inputs, resolved, pipeline_file)
    config = {
        "pipeline": resolved,
        "files": {role: input_key(path) for role, path in files.items()},
        "scales": {k: inputs.get(k) for k in ("sparse_scale", "gt_scale")},
        "max_side": inputs.get("max_side"),
        "meshes": meshes,
        "simplify": simplify,
        "sampling": sampling,
        "outputs": outputs or {},
    }
    with prepare_output(out_dir, kind="run", inputs=list(files.values()), overwrite=overwrite, config=config) as staged:
        limits = {k: inputs[k] for k in LIMIT_KEYS if k in inputs}
        frame = load_frame(inputs["rgb"], None if drawn else inputs["sparse"], inputs["intrinsics"],
                           gt=inputs.get("gt"),
                           labels=inputs.get("labels"), sparse_scale=inputs.get("sparse_scale"),
                           gt_scale=inputs.get("gt_scale"), sampling=sampling,
                           original_size=inputs.get("original_size"), **limits)
        check_scale_before_run(frame, (outputs or {}).get("depth_png_scale"))  # not after the whole pipeline
        t0 = time.perf_counter()
        with native_stderr(fds=(1,)) as chatter:  # Open3D warns on stdout: shown on success, dropped on an error
            pipe.run(frame, plugins, progress=not quiet,
                     after_stage=lambda f: check_object_count(f, meshes, simplify))  # not after every stage ran
        chatter.replay()
        frame.log["seconds_total"] = round(time.perf_counter() - t0, 4)
        written = write_frame_files(frame, staged.path, meshes=meshes, simplify=simplify, **(outputs or {}))
    return [staged.target / p.relative_to(staged.path) for p in written], frame


@click.command("run")
@pipeline_argument
@input_options()
@sampler_options(with_count=True, default="--sparse (or the pipeline file's sparse input); random for --samples alone")
@set_option
@out_option
@overwrite_option
@mesh_options
@output_options(preview=True, defaults=RUN_OUTPUT_DEFAULTS)
@click.pass_context
@reports_errors
def run_command(ctx: click.Context, pipeline: str, overrides: tuple[str, ...], out_dir: str, overwrite: bool,
                no_meshes: bool,
                simplify_ratio: float | None, target_faces: int | None, min_piece_faces: int,
                sampler: str | None, beams: int | None, elevation: str | None, detector: str | None,
                noise: str | None, samples: int | None, seed: int, depth_png_scale: float | None,
                color_max: float | None, point_clouds: bool, no_preview: bool, **inputs) -> None:
    """Run PIPELINE (YAML/JSON) on one frame and write the results to --out.

    With --sampler random|lidar|keypoints (or --samples alone: random) the sparse input is drawn
    from --gt, in place of the pipeline file's sparse input; with an explicit --sparse that is a
    usage error. --sampler dataset --samples N keeps at most N of the --sparse samples. --noise
    perturbs the samples after that (seeded by --seed; parallax needs --gt).
    """
    quiet = bool(ctx.obj and ctx.obj.get("quiet"))
    simplify = simplify_settings(simplify_ratio, target_faces, min_piece_faces, no_meshes)
    chosen = any(v is not None for v in (sampler, beams, elevation, detector, samples))
    sampling = sampling_settings(sampler, beams, elevation, detector, samples, seed, noise) if chosen else None
    if noise is not None and not chosen:  # noise on the given --sparse (or the pipeline's sparse input)
        sampling = sampling_settings("dataset", seed=seed, noise=noise)
        if "noise" not in sampling:  # --noise none: the sparse input as given, as without --noise
            sampling = None
    check_seed_used(ctx, sampling)
    if sampling and sampling["sampler"] != "dataset" and inputs.get("sparse"):
        from depthkit.errors import UsageError

        given = f"--sampler {sampler}" if sampler else "--samples"
        raise UsageError(f"--sparse {inputs['sparse']} and {given} both set the sparse input ({given} draws it from "
                         f"--gt); drop one, or use --sampler dataset --samples N to keep at most N of --sparse")
    pipe = load_pipeline(pipeline, overrides)
    drawn_by = (f"--sampler {sampler}" if sampler else "--samples") if sampling and sampling["sampler"] != "dataset" \
        else None
    check_scales_used(inputs, bool(inputs.get("gt") or pipe.inputs.get("gt")), drawn_by)
    if depth_png_scale is None and pipe.inputs.get("depth_png_scale") is not None:  # a run folder's pipeline.yaml
        from depthkit.io.images import parse_scale

        depth_png_scale = parse_scale(pipe.inputs["depth_png_scale"], option=f"{pipeline}: inputs: depth_png_scale")
    outputs = output_settings(depth_png_scale, color_max, point_clouds, no_preview)
    drawn = {"sparse": "drawn"} if sampling and sampling["sampler"] != "dataset" else {}  # replaces the file's
    check_pipeline_inputs(pipeline, dict(pipe.inputs), {**inputs, **drawn})
    merged = merged_inputs(inputs, pipe.inputs)
    check_file_scales(pipe, None if drawn_by else merged["sparse"], merged["gt"], inputs)
    written, frame = run_frame(pipe, merged, out_dir, quiet, meshes=not no_meshes, simplify=simplify,
                               overwrite=overwrite, pipeline_file=pipe.source, sampling=sampling, outputs=outputs)
    if not quiet:
        from depthkit.io.outputs import frame_metrics

        m = frame_metrics(frame).get("final")
        extra = f"; MAE {m['mae']:.4f} m, RMSE {m['rmse']:.4f} m" if m else ""
        click.echo(f"depthkit: wrote {len(written)} files to {one_line(out_dir)} in {frame.log['seconds_total']:.2f} "
                   f"s{extra}", err=True)
        simp = frame.log.get("mesh_simplification")
        if simp:
            click.echo(f"depthkit: meshes {simp['faces_before']} -> {simp['faces_after']} faces, "
                       f"Hausdorff max {simp['hausdorff_max'] * 1000:.1f} mm", err=True)
    if ctx.obj and ctx.obj.get("verbose"):
        for path in written:
            click.echo(str(path))


@click.command("validate")
@pipeline_argument
@set_option
@click.option("--with", "extra", multiple=True, type=click.Choice(["gt", "labels"]),
              help="Validate as if this input were given too.")
@click.pass_context
@reports_errors
def validate_command(ctx: click.Context, pipeline: str, overrides: tuple[str, ...], extra: tuple[str, ...]) -> None:
    """Check PIPELINE without running it: plugins exist, parameters are known and typed, every stage's needs are met,
    the plugins' own files (checkpoint, label image, prediction file) are readable."""
    pipe = load_pipeline(pipeline, overrides)
    inputs = dict(pipe.inputs)
    check_pipeline_inputs(pipeline, inputs, owner="depthkit run's ")
    check_file_scales(pipe, inputs.get("sparse"), inputs.get("gt"))
    for name in extra:
        inputs[name] = True
    plugins = pipe.validate(available_fields(inputs))
    from depthkit.plugin import plugin_code

    for plugin in plugins:  # the plugins' own files (a checkpoint, a label image), as batch and evaluate read them
        with plugin_code(type(plugin), "check_files"):
            plugin.check_files()
    for i, plugin in enumerate(plugins, start=1):
        params = ", ".join(f"{k}={v!r}" for k, v in plugin.params_values.items())
        click.echo(f"{i}. {plugin.qualified_name()}({params})")
    if not (ctx.obj and ctx.obj.get("quiet")):
        click.echo(f"{pipeline}: valid ({len(plugins)} stage{'' if len(plugins) == 1 else 's'})", err=True)
    sys.stdout.flush()
