"""`depthkit view OUT`: an Open3D window with the per-object meshes (toggled by object), or preview.png without a
display."""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import click

from depthkit.cli.errors import one_line, reports_errors


def check_save_target(save: str) -> None:
    """A one-line UsageError before any drawing when --save names a folder, or a place that cannot be written."""

    from depthkit.errors import UsageError
    from depthkit.io.atomic import replaceable
    from depthkit.io.outfolder import check_name_lengths

    check_name_lengths(save, "--save")  # first: a name that long makes every stat below an OSError
    if not save.strip():  # was "--save : is a folder" (Path('') is the current folder)
        raise UsageError(f"--save {save!r}: an empty file name; give the PNG file to write, e.g. --save preview.png")
    target = Path(save)
    if target.is_dir():
        raise UsageError(f"--save {save}: is a folder; give the PNG file to write")
    if target.suffix.lower() != ".png":
        raise UsageError(f"--save {save}: expected a file name ending in .png (the preview is a PNG)")
    if not replaceable(target):  # checked before drawing; the write itself checks again
        raise UsageError(f"--save {save}: exists and is not a regular file (a device, FIFO or socket); "
                         f"give a PNG file to write")
    if target.is_file() and target.name != "preview.png":
        from depthkit.io.manifest import read_manifest

        manifest = read_manifest(target.parent)
        if manifest is not None and target.name in manifest["files"]:
            raise UsageError(f"--save {save}: is an output of the depthkit run in {target.parent}; writing the "
                             f"preview over it would break that run; give another file")
    from depthkit.io.outfolder import check_writable_parent

    check_writable_parent(save, "--save")


def keeps_preview(out: str, target: Path, size: tuple[int, int] | None) -> bool:
    """Whether an existing OUT/preview.png is the preview to show (True), or is to be drawn anew (False): it is
    not a PNG, or not of the --size asked for (`size`, None when --size was not given). A preview.png the
    folder's manifest does not list is never drawn over: a UsageError says why it is not shown."""
    from depthkit.errors import UsageError
    from depthkit.io.image_header import header_size
    from depthkit.io.manifest import read_manifest

    with open(target, "rb") as fh:
        found = header_size(fh.read(64))
    if found is not None and (size is None or found == size):
        return True
    ours = "preview.png" in ((read_manifest(out) or {}).get("files") or {})
    if ours:
        return False
    why = "is not a PNG image" if found is None else f"is {found[0]}x{found[1]}, not the --size asked for"
    raise UsageError(f"{target}: {why}, and depthkit did not write it (the folder's manifest does not list it), so "
                     f"it is not drawn over; give --save PATH to draw the preview elsewhere")


@click.command("view")
@click.argument("out", type=click.Path(path_type=str))
@click.option("--save", "save", type=click.Path(dir_okay=False, path_type=str), default=None,
              help="Write the software-rendered preview here (default: OUT/preview.png when the folder has none).")
@click.option("--no-window", is_flag=True, help="Do not open a window even when a display exists; draw the preview.")
@click.option("--size", default="400x300", show_default=True, metavar="WxH", help="Size of the preview in pixels.")
@click.pass_context
@reports_errors
def view_command(ctx: click.Context, out: str, save: str | None, no_window: bool, size: str) -> None:
    """Look at the output folder OUT (written by depthkit run, load ... export or fuse, or one frame folder of a
    batch run), or at one PLY mesh or point cloud (without a display, --save PNG draws it)."""
    from depthkit.errors import UsageError
    from depthkit.viewer import (
        folder_geometries,
        folder_summary,
        frame_folders,
        has_display,
        images_only,
        write_preview,
    )

    quiet = bool(ctx.obj and ctx.obj.get("quiet"))
    from depthkit.numbers import parse_number

    sides = [parse_number(v, whole=True) for v in size.lower().split("x")]
    if len(sides) != 2 or None in sides:
        raise UsageError(f"--size: expected WxH in whole pixels (e.g. 400x300), got {size!r}")
    width, height = (int(v) for v in sides if v is not None)
    if not (16 <= width <= 4096 and 16 <= height <= 4096):
        raise UsageError(f"--size: each side must be 16..4096 pixels, got {size!r}")
    if save is not None:
        check_save_target(save)
    names = [name for name, _ in folder_geometries(out)]  # checks the folder first, in one line
    if not names:
        frames = frame_folders(out)
        if frames:
            import shlex

            raise UsageError(f"{out}: is a run folder with one folder per frame, not a frame's output; view a frame: "
                             f"depthkit view {shlex.quote(str(frames[0]))}")  # quoted: a frame 'a b' is one word
        if images_only(out):
            raise UsageError(f"{out}: is an evaluate folder: metrics and (with --save-images) PNG images per frame, "
                             "no mesh or depth map with its camera to draw; open the PNGs directly, or run depthkit "
                             "batch to get frame folders to view")
        click.echo(one_line(f"depthkit: {folder_summary(out)}: no mesh, point cloud or depth map to show"), err=True)
        return
    if Path(out).is_file() and save is None and (no_window or not has_display()):
        why = "--no-window was given" if no_window else "there is no display (DISPLAY is not set)"
        raise UsageError(f"{out}: {why}, and a single PLY file has no output folder to draw preview.png into; "
                         f"give --save FILE.png to draw it offscreen")
    if has_display() and not no_window and save is None:
        # the window runs in a child process: a display that cannot take an OpenGL window fails there, not here
        code = "import sys; from depthkit.viewer import show_window; show_window(sys.argv[1])"
        shown = subprocess.run([sys.executable, "-c", code, out], capture_output=True, text=True)
        if shown.returncode == 0:
            return
        if Path(out).is_file():
            raise UsageError(f"{out}: no Open3D window on this display, and a single PLY file has no output folder "
                             f"to draw preview.png into; give --save FILE.png to draw it offscreen")
        if not quiet:
            click.echo("depthkit: no Open3D window on this display; drawing preview.png instead", err=True)
    target = Path(save) if save is not None else Path(out) / "preview.png"
    if save is None and target.exists() and not target.is_file():
        raise UsageError(f"{target}: is not a file (a folder?), so it is no preview to show and cannot be drawn "
                         f"over; give --save PATH to draw the preview elsewhere")
    sized = ctx.get_parameter_source("size") is not click.core.ParameterSource.DEFAULT
    if save is None and target.exists() and keeps_preview(out, target, (width, height) if sized else None):
        click.echo(str(target))
        if not quiet:
            click.echo(one_line(f"depthkit: {folder_summary(out)}; {len(names)} geometries; preview already in "
                                f"{target} (--save PATH draws another)"), err=True)
        return
    write_preview(out, target, width, height)
    if save is None or target.resolve() == (Path(out) / "preview.png").resolve():
        # the folder stays "written by depthkit": its manifest lists the new file
        from depthkit.io.manifest import add_files

        add_files(out, ["preview.png"])
    click.echo(str(target))
    if not quiet:
        drew = f"{len(names)} geometr{'y' if len(names) == 1 else 'ies'}"
        click.echo(one_line(f"depthkit: {folder_summary(out)}; drew {drew} into {target}"), err=True)
