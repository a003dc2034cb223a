"""`depthkit evaluate` (metrics over a dataset) and `depthkit batch` (outputs for every frame)."""
from __future__ import annotations

from pathlib import Path

import click

from depthkit.cli.errors import reports_errors
from depthkit.cli.options import mesh_options, out_option, set_option, simplify_settings

_dataset = click.option("--dataset", required=True, type=click.Path(path_type=str), help="Dataset folder (NYU-style, Ma .h5, KITTI) or .h5 file.")
_protocol = click.option("--protocol", type=click.Choice(["auto", "ma", "none"]), default="auto", show_default=True,
                         help="Ma et al. NYU crop to 304x228: auto applies it to 640x480 and 320x240 NYU frames.")
_limit = click.option("--limit", type=click.IntRange(min=1), default=None, help="Use only the first N frames.")


@click.command("evaluate")
@click.argument("pipeline", type=click.Path(dir_okay=False, path_type=str))
@_dataset
@click.option("--samples", type=click.IntRange(min=1), default=200, show_default=True, help="Sparse samples drawn per frame from valid ground truth.")
@click.option("--seed", type=int, default=0, show_default=True, help="Sampling seed.")
@_protocol
@_limit
@set_option
@out_option
@click.pass_context
@reports_errors
def evaluate_command(ctx, pipeline, dataset, samples, seed, protocol, limit, overrides, out_dir) -> None:
    """Run PIPELINE over --dataset; write per_frame.csv, summary.md, cdf.png and summary.json to --out."""
    from depthkit.cli.run import load_pipeline
    from depthkit.datasets import open_dataset
    from depthkit.evaluation import evaluate, markdown_table

    quiet = bool(ctx.obj and ctx.obj.get("quiet"))
    pipe = load_pipeline(pipeline, overrides)
    ds = open_dataset(dataset, protocol=protocol, limit=limit)
    summary = evaluate(pipe, ds, samples=samples, seed=seed, out_dir=out_dir, progress=not quiet)
    click.echo(markdown_table(summary))
    if not quiet:
        click.echo(f"depthkit: wrote {Path(out_dir) / 'summary.json'}", err=True)


@click.command("batch")
@click.argument("pipeline", type=click.Path(dir_okay=False, path_type=str))
@_dataset
@click.option("--samples", type=click.IntRange(min=1), default=None, help="Draw N samples from ground truth (default: the dataset's own sparse input).")
@click.option("--seed", type=int, default=0, show_default=True)
@_protocol
@_limit
@set_option
@out_option
@mesh_options
@click.pass_context
@reports_errors
def batch_command(ctx, pipeline, dataset, samples, seed, protocol, limit, overrides, out_dir, no_meshes,
                  simplify_ratio, target_faces, min_piece_faces) -> None:
    """Run PIPELINE on every frame of --dataset; each frame's outputs go to --out/<frame>/."""
    from depthkit.cli.run import load_pipeline
    from depthkit.datasets import open_dataset
    from depthkit.io.outputs import write_outputs
    from depthkit.progress import Progress

    quiet = bool(ctx.obj and ctx.obj.get("quiet"))
    simplify = simplify_settings(simplify_ratio, target_faces, min_piece_faces)
    pipe = load_pipeline(pipeline, overrides)
    ds = open_dataset(dataset, protocol=protocol, limit=limit)
    bar = Progress(len(ds), "batch", enabled=not quiet)
    plugins = None
    for item in ds:
        frame = item.to_frame(samples=samples, seed=seed)
        if plugins is None:
            plugins = pipe.build(frame.available())
        pipe.run(frame, plugins)
        write_outputs(frame, Path(out_dir) / frame.name, meshes=not no_meshes, simplify=simplify)
        bar.step(frame.name)
    click.echo(str(out_dir))
