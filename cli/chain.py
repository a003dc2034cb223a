"""Chained subcommands: `depthkit load --rgb … segment --plugin felzenszwalb predict … export --out DIR`.

Each stage subcommand takes `--plugin NAME` and `-p/--param KEY=VALUE` (repeatable);
`export --out DIR` ends the chain. The chain is validated as a whole before the
frame is read.
"""
from __future__ import annotations

from typing import Any

import click

from depthkit.cli.errors import CommandError, one_line, reports_errors
from depthkit.cli.options import (
    FRAME_OUTPUT_DEFAULTS,
    check_scales_used,
    input_options,
    mesh_options,
    output_options,
    output_settings,
    overwrite_option,
    simplify_settings,
)
from depthkit.registry import STAGES


@click.group("load", chain=True, invoke_without_command=True)
@input_options()
@click.pass_context
def load_group(ctx: click.Context, **inputs) -> None:
    """Load a frame, then chain stage subcommands and end with `export --out DIR`."""
    ctx.ensure_object(dict)
    ctx.obj["inputs"] = inputs


def _stage_command(stage: str) -> click.Command:
    article = "an" if stage[0] in "aeiou" else "a"  # "Add a edge stage" was the help of `load edge`
    @click.command(stage, help=f"Add {article} {stage} stage: --plugin NAME, -p KEY=VALUE.")
    @click.option("--plugin", "plugins", required=True, multiple=True,
                  help=f"{stage} plugin name (see 'depthkit plugins list {stage}.*').")
    @click.option("-p", "--param", "params", multiple=True, metavar="KEY=VALUE",
                  help="Plugin parameter (YAML value; text parameters keep the text as typed). Repeatable.")
    def command(plugins: tuple[str, ...], params: tuple[str, ...]):
        if len(set(plugins)) > 1:  # click would keep the last one silently
            raise click.UsageError(f"{stage}: --plugin given {len(plugins)} times ({', '.join(plugins)}); one stage "
                                   f"runs one plugin: add another '{stage} --plugin NAME' for a second one")
        return ("stage", stage, plugins[0], params)

    return command


for _stage in STAGES:
    load_group.add_command(_stage_command(_stage))


@load_group.command("export")
@click.option("--out", "out_dir", required=True, type=click.Path(file_okay=False, path_type=str), help="Output folder.")
@overwrite_option
@mesh_options
@output_options(preview=True, defaults=FRAME_OUTPUT_DEFAULTS)
def export_command(out_dir: str, overwrite: bool, no_meshes: bool, simplify_ratio, target_faces, min_piece_faces,
                   depth_png_scale, color_max, point_clouds, no_preview):
    """End the chain: write depth maps, per-object PLYs and metrics.json to --out."""
    simplify = simplify_settings(simplify_ratio, target_faces, min_piece_faces, no_meshes)
    return ("export", out_dir, no_meshes, simplify, overwrite,
            output_settings(depth_png_scale, color_max, point_clouds, no_preview))


@load_group.result_callback()
@click.pass_context
@reports_errors
def _run_chain(ctx: click.Context, steps: list, **_inputs) -> None:
    from depthkit.cli.run import run_frame
    from depthkit.pipeline import Pipeline, StageSpec, parse_param

    if not steps:
        raise CommandError("empty chain: add stages, e.g. 'predict --plugin linear export --out out/'", 2)
    exports = [s for s in steps if s[0] == "export"]
    if len(exports) != 1 or steps[-1][0] != "export":
        raise CommandError("the chain must end with exactly one 'export --out DIR'", 2)
    specs = []
    for _kind, stage, plugin, params in (s for s in steps if s[0] == "stage"):
        values: dict[str, Any] = {}
        for text in params:
            if "=" not in text:
                raise CommandError(f"{stage} -p {text!r}: expected KEY=VALUE", 2)
            key, raw = text.split("=", 1)
            key = key.strip()
            value = parse_param(stage, plugin, key, raw)
            if not key:  # `-p=robust=false`: click gives a short option's value as all that follows the -p
                how = f"; -p{text} is read as -p {text!r}: write -p {raw.strip()}" if "=" in raw else ""
                raise CommandError(f"{stage} -p {text!r}: expected KEY=VALUE (the KEY is empty){how}", 2)
            if key in values and values[key] != value:
                raise CommandError(f"{stage} --plugin {plugin}: -p {key} is given twice ({values[key]!r} and "
                                   f"{value!r}); give it once", 2)
            values[key] = value
        specs.append(StageSpec(stage, plugin, values))
    if not specs:
        raise CommandError("the chain has no stages before 'export'", 2)
    _, out_dir, no_meshes, simplify, overwrite, outputs = exports[0]
    root = ctx.find_root()
    quiet = bool(root.obj and root.obj.get("quiet"))
    inputs = ctx.obj["inputs"]
    check_scales_used(inputs, bool(inputs.get("gt")), pipeline=False)
    try:
        written, frame = run_frame(Pipeline(specs, source="command line"), inputs, out_dir, quiet,
                                   meshes=not no_meshes, simplify=simplify, overwrite=overwrite, outputs=outputs,
                                   give_inputs="to 'depthkit load', before the first step")
    except click.UsageError as err:
        _point_to_export_help(err, ctx)
        raise
    if not quiet:
        click.echo(f"depthkit: wrote {len(written)} files to {one_line(out_dir)}", err=True)
    if root.obj and root.obj.get("verbose"):
        for path in written:
            click.echo(str(path))


def _point_to_export_help(err: click.UsageError, ctx: click.Context) -> None:
    """An error about one of export's options (`--simplify` on a pipeline without meshes), raised once the chain
    runs, said "(see 'depthkit load --help')", whose help has no such option: point it at export's help."""
    flags = [opt for param in export_command.params if isinstance(param, click.Option) for opt in param.opts]
    if err.ctx in (None, ctx) and any(err.message.startswith(flag + ":") for flag in flags):
        err.ctx = click.Context(export_command, info_name="export", parent=ctx)
