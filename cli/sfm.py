"""`depthkit sfm`: a folder of photos or video frames -> a COLMAP sparse model (see depthkit.sfm)."""
from __future__ import annotations

import click

from depthkit.cli.errors import one_line, reports_errors
from depthkit.cli.options import WHOLE, Whole


@click.command("sfm")
@click.argument("images", type=click.Path(path_type=str))
@click.option("--out", "out_dir", required=True, type=click.Path(file_okay=False, path_type=str),
              help="Model folder: images/ (links), sparse/0/, database.db, depthkit-sfm.json (COLMAP's layout).")
@click.option("--matcher", type=click.Choice(["sequential", "exhaustive"]), default=None,
              help="Feature matching: exhaustive = every pair (the default up to 60 images), sequential = each "
                   "frame against its neighbours (the default beyond: long videos).")
@click.option("--camera", default=None, metavar="MODEL[:PARAMS]",
              help="Known intrinsics, e.g. PINHOLE:fx,fy,cx,cy (principal point as in intrinsics.json: pixel centres "
                   "at integers); default: the sequence's own camera, else estimated (SIMPLE_RADIAL).")
@click.option("--every", type=WHOLE, default=1, show_default=True, help="Use every K-th image.")
@click.option("--limit", type=Whole(min=1), default=None, help="Use only the first N images (before --every).")
@click.option("--scene", default=None, help="A frame folder's scene (frames.csv 'scene').")
@click.option("--resume", is_flag=True, help="Continue a half-written run in --out after its last finished phase.")
@click.option("--overwrite", is_flag=True, help="Start again in an --out that holds an sfm run (finished or not).")
@click.pass_context
@reports_errors
def sfm_command(ctx, images, out_dir, matcher, camera, every, limit, scene, resume, overwrite) -> None:
    """Structure from motion on IMAGES (a photo folder, a TUM sequence, a frame folder) with pycolmap on the CPU."""
    from depthkit.colmap_model import require_pycolmap
    from depthkit.errors import UsageError
    from depthkit.sfm import CameraSpec, list_source, run_sfm

    require_pycolmap("depthkit sfm")
    if resume and overwrite:
        raise UsageError("--resume and --overwrite: give one of them, not both")
    if camera is not None:
        CameraSpec.parse(camera)
    source = list_source(images, every=every, limit=limit, scene=scene)
    quiet = bool(ctx.obj and ctx.obj.get("quiet"))
    verbose = int(ctx.obj.get("verbose", 0)) if ctx.obj else 0
    report = run_sfm(source, out_dir, matcher=matcher, camera=camera, resume=resume, overwrite=overwrite,
                     progress=not quiet, colmap_log=verbose > 1)
    click.echo(f"registered {report.registered}/{report.images} images, {report.points} points "
               f"({report.observations_per_image:.0f} per image): {one_line(out_dir)}")
