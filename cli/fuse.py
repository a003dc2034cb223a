"""`depthkit fuse`: complete a sequence and fuse it into one scene with per-object meshes (see depthkit.fusion)."""
from __future__ import annotations

from pathlib import Path

import click

from depthkit.cli.errors import one_line, reports_errors
from depthkit.cli.evaluate import _check_backend, _jobs, _run, max_pixels_option
from depthkit.cli.options import (
    NUMBER,
    SAMPLER_DEFAULT_MAP,
    WHOLE,
    Whole,
    out_option,
    pipeline_argument,
    sampler_options,
    sampling_settings,
    set_option,
)
from depthkit.cli.sources import check_source_sampling, map_sampler, open_source_dataset, sparse_source_options


@click.command("fuse")
@pipeline_argument
@click.option("--dataset", required=True, type=click.Path(path_type=str),
              help="A sequence: TUM RGB-D folder (rgb.txt + depth.txt or associations.txt, groundtruth.txt) or an "
                   "ordered frame folder.")
@click.option("--every", type=WHOLE, default=1, show_default=True, help="Fuse every K-th frame.")
@click.option("--voxel", type=NUMBER, default=0.01, show_default=True,
              help="TSDF voxel size (metres, 0.001 to 1; model units for a sparse model without --scale).")
@click.option("--depth-max", type=NUMBER, default=3.0, show_default=True,
              help="Fuse depth up to this distance (metres; model units for a sparse model without --scale).")
@click.option("--poses", default="dataset", show_default=True, metavar="dataset|estimate|FILE",
              help="Camera poses: the dataset's own (TUM groundtruth.txt), estimated by RGB-D odometry on the "
                   "completed frames, or a trajectory file (TUM .txt, Open3D .log or PinholeCameraTrajectory .json).")
@click.option("--loop-closure/--no-loop-closure", default=True, show_default=True,
              help="With --poses estimate: key frames, loop closures and a pose graph (else frame to frame only).")
@sampler_options(with_count=True, default=SAMPLER_DEFAULT_MAP)
@click.option("--scene", default=None,
              help="Use only the frames of this scene (frames.csv 'scene', e.g. an NYU training scene).")
@click.option("--limit", type=Whole(min=1), default=None,
              help="Use only the first N frames (of --scene when given; before --every).")
@click.option("--intrinsics", type=click.Path(dir_okay=False, path_type=str), default=None,
              help="Intrinsics JSON overriding a TUM sequence's published camera.")
@max_pixels_option
@click.option("--max-blocks", type=WHOLE, default=200_000, show_default=True,
              help="Voxel-block budget of the TSDF (8^3 voxels, 6 KiB each): more is an error.")
@click.option("--max-angle", type=NUMBER, default=75.0, show_default=True,
              help="Fuse only pixels whose surface is seen within this angle of the viewing ray (degrees, above 0 "
                   "and at most 90; 90 = all).")
@click.option("--min-views", type=WHOLE, default=2, show_default=True,
              help="Keep surfaces seen in at least this many fused frames (capped by the frames fused, with a "
                   "warning above 2).")
@click.option("--no-objects", is_flag=True, help="Fuse the scene only, no per-object meshes.")
@click.option("--no-confidence-weight", is_flag=True,
              help="Integrate every fused pixel once, not by its confidence (expected error).")
@click.option("--jobs", default="1", show_default=True, metavar="N|auto",
              help="Frames completed in parallel: local processes, or with --backend ray the CPUs of the local Ray "
                   "(there 1, the default, means every usable core).")
@click.option("--backend", type=click.Choice(["local", "ray"]), default="local", show_default=True,
              help="Where frames are completed.")
@click.option("--ray-address", default=None, metavar="HOST:PORT", help="A running Ray cluster (with --backend ray).")
@click.option("--overwrite", is_flag=True, help="Replace a non-empty --out that depthkit did not write.")
@set_option
@out_option
@sparse_source_options(poses=False)
@click.pass_context
@reports_errors
def fuse_command(ctx, pipeline, dataset, every, voxel, depth_max, poses, loop_closure, sampler, beams, elevation,
                 detector, noise, samples, seed, scene, limit, intrinsics, max_pixels, max_blocks, max_angle, min_views,
                 no_objects, no_confidence_weight,
                 jobs, backend, ray_address, overwrite, overrides, out_dir, **source) -> None:
    """Complete every K-th frame of --dataset with PIPELINE and fuse them: scene.ply, objects/, trajectory.txt,
    metrics.json."""
    from depthkit.cli.run import load_pipeline
    from depthkit.datasets.base import check_frame_size, check_lidar_cameras, check_sample_count
    from depthkit.errors import UsageError
    from depthkit.fusion import FusionSettings, fuse
    from depthkit.fusion.confidence import check_max_angle
    from depthkit.fusion.odometry import OdometrySettings
    from depthkit.fusion.sequence import check_every

    quiet = bool(ctx.obj and ctx.obj.get("quiet"))
    check_every(every)
    sampler = map_sampler(sampler, source)  # --sparse-map: its points are the samples
    if poses != "estimate" and ctx.get_parameter_source("loop_closure") is click.core.ParameterSource.COMMANDLINE:
        flag = "--loop-closure" if loop_closure else "--no-loop-closure"
        raise UsageError(f"{flag}: for --poses estimate only (the odometry's pose graph); with --poses {poses} the "
                         f"poses are given, not estimated")
    check_max_angle(max_angle)  # before the mapping of 90 to None: a NaN or 200 is refused, not read as "all"
    settings = FusionSettings(voxel=voxel, depth_max=depth_max, max_blocks=max_blocks,
                              max_angle_deg=None if max_angle >= 90 else max_angle, min_views=min_views,
                              objects=not no_objects, confidence_weight=not no_confidence_weight).check()
    sampling = sampling_settings(sampler, beams, elevation, detector, samples, seed, noise)
    if sampling["samples"] is None and sampling["sampler"] in ("random", "keypoints"):
        sampling["samples"] = 200
    n_jobs = _jobs(jobs)
    _check_backend(backend, ray_address)
    pipe = load_pipeline(pipeline, overrides)
    if source.get("sparse_map") and poses not in ("dataset", "estimate"):
        source["map_poses"], poses = poses, "dataset"  # the map's trajectory, scaled with the map
    # opened whole, then cut: a trajectory matched in order takes the kept frames' own poses (Dataset.positions);
    # a point map's scale is fitted on the frames it is opened with, so it keeps --limit
    first = limit if source.get("sparse_map") and scene is None else None
    ds = open_source_dataset(dataset, limit=first, intrinsics=intrinsics, **source)
    check_source_sampling(ds, sampling)
    if scene is not None:
        known = sorted({s for s in ds.scenes if s is not None})
        ds = ds.by_scene([scene])
        if len(ds) == 0 and not known:
            raise UsageError(f"--scene: {dataset} gives its frames no scene (expected a frames.csv with 'frame' and "
                             f"'scene' columns, or a layout with scenes: TUM, KITTI, NYU .h5)")
        if len(ds) == 0:
            shown = ", ".join(known[:5]) + (", ..." if len(known) > 5 else "")
            raise UsageError(f"--scene: {dataset} has no frames of scene {scene!r} (its scenes: {shown})")
    ds = ds[:limit] if limit else ds
    check_frame_size(ds, max_pixels)
    check_sample_count(ds, sampling)  # more random samples than a frame has pixels: every frame would fail
    check_lidar_cameras(ds, sampling)  # beams that miss a camera's image: its frames would fail
    odometry = OdometrySettings(loop_closure=loop_closure)
    result = _run(ctx, lambda: fuse(pipe, ds, out_dir, every=every, poses=poses, sampling=sampling,
                                    settings=settings, odometry=odometry, backend=backend, jobs=n_jobs,
                                    ray_address=ray_address, progress=not quiet, overwrite=overwrite,
                                    protected=[pipeline] + ([intrinsics] if intrinsics else [])), out_dir)
    m = result.metrics
    line = (f"fused {m['frames']['fused']} frames ({len(m['frames']['skipped'])} skipped): "
            f"{m['scene']['triangles']} triangles, {len(result.objects)} objects, "
            f"{result.timings['frames_per_s']:.2f} frames/s")
    if "pose_error" in m:
        line += f"; ATE {m['pose_error']['ate_m']['rmse'] * 100:.1f} cm"
    click.echo(line)
    if not quiet:
        click.echo(f"depthkit: wrote {one_line(str(Path(out_dir) / 'scene.ply'))}", err=True)
