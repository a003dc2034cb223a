"""Options of a sparse model as input (a COLMAP model, a SLAM point map) for the commands that take --dataset.

`sparse_source_options()` adds them; the command hands them (as `**source`) to
`open_source_dataset`, which opens the dataset (`depthkit.open_dataset`) and wraps it with a point
map when `--sparse-map` is given.
"""
from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import click
import numpy as np

from depthkit.cli.options import NUMBER, WHOLE
from depthkit.datasets.colmap import MIN_TRACK_LENGTH, MIN_TRI_ANGLE
from depthkit.pointmap import SPLAT_RADIUS

SOURCE_KEYS = ("gt", "gt_scale", "scale", "scale_from", "all_points", "sparse_map", "splat_radius", "map_poses",
               "min_track_length", "min_tri_angle", "max_reprojection_error")


class GreedyScaleFrom(click.Option):
    """`--scale-from gt` or `--scale-from poses FILE`: the word `poses` takes the next argument along."""

    def add_to_parser(self, parser: Any, ctx: click.Context) -> None:
        super().add_to_parser(parser, ctx)
        for name in self.opts:
            opt = parser._long_opt.get(name)  # noqa: SLF001 - click has no public hook for a two-token value
            if opt is None:
                continue
            original = opt.process

            def process(value: Any, state: Any, original: Callable = original) -> None:
                if value == "poses" and state.rargs and not str(state.rargs[0]).startswith("--"):
                    value = ("poses", state.rargs.pop(0))
                original(value, state)

            opt.process = process


def sparse_source_options(poses: bool = True) -> Callable[[Callable], Callable]:
    """--gt, --gt-scale, --scale, --scale-from, --all-points, --min-track-length, --min-tri-angle,
    --max-reprojection-error, --sparse-map, --splat-radius (and --poses for the map)."""

    def decorate(fn: Callable) -> Callable:
        opts = [
            click.option("--gt", "gt", type=click.Path(file_okay=False, path_type=str), default=None,
                         help="COLMAP model: folder of ground-truth depth images named as the images "
                              "(default ROOT/depth/)."),
            click.option("--gt-scale", default=None,
                         help="COLMAP model: depth PNG scale of the ground truth (a number, or mm = 1000, "
                              "tum = 5000)."),
            click.option("--scale", "scale", type=NUMBER, default=None,
                         help="Sparse model (COLMAP, point map): metres per model unit (default: model units)."),
            click.option("--scale-from", "scale_from", cls=GreedyScaleFrom, type=click.UNPROCESSED, default=None,
                         metavar="gt|poses FILE",
                         help="Sparse model: scale from the ground truth at the samples (evaluation), or from a Sim(3) "
                              "fit of the camera centres to a metric trajectory FILE."),
            click.option("--all-points", is_flag=True,
                         help="COLMAP model: samples from every model point that passes the visibility test, not only "
                              "the image's own observations."),
            click.option("--min-track-length", type=WHOLE, default=None, metavar="N",
                         help=f"COLMAP model: only points seen by at least N images become samples (default "
                              f"{MIN_TRACK_LENGTH}, at most half the registered images; 0: every point)."),
            click.option("--min-tri-angle", type=NUMBER, default=MIN_TRI_ANGLE, show_default=True, metavar="DEG",
                         help="COLMAP model: only points triangulated under at least DEG degrees become samples."),
            click.option("--max-reprojection-error", type=NUMBER, default=None, metavar="PX",
                         help="COLMAP model: only points with a mean reprojection error of at most PX pixels "
                              "(default: any)."),
            click.option("--sparse-map", type=click.Path(dir_okay=False, path_type=str), default=None,
                         help="A SLAM map: world point cloud (PLY) projected into every frame (with its trajectory); "
                              "its visible points are the samples (--sampler dataset, the default with a map)."),
            click.option("--splat-radius", type=WHOLE, default=None,
                         help=f"Point map / --all-points: z-buffer splat radius in pixels of the visibility test "
                              f"(default {SPLAT_RADIUS})."),
        ]
        if poses:
            opts.append(click.option("--poses", "map_poses", default=None, metavar="FILE|dataset",
                                     help="With --sparse-map: the map's trajectory (TUM .txt, Open3D .log/.json, a "
                                          "COLMAP model) or 'dataset' (the sequence's own poses)."))
        for opt in reversed(opts):
            fn = opt(fn)
        return fn

    return decorate


def _colmap_only_flags(colmap: dict[str, Any], points: Any) -> str:
    """The COLMAP-only options given ("--gt, --all-points"), named as typed: the point-filter ones each by its own
    name (a refused --min-tri-angle was "--min-track-length/--min-tri-angle/--max-reprojection-error"), and not
    --splat-radius, which --all-points sets (its own line says what it is for)."""
    from depthkit.datasets.colmap import PointFilter

    flags = [f"--{k.replace('_', '-')}" for k in colmap if k not in ("points", "splat_radius", "scale")]
    default = PointFilter()
    flags += [f"--{name.replace('_', '-')}" for name in ("min_track_length", "min_tri_angle", "max_reprojection_error")
              if getattr(points, name) != getattr(default, name)]
    return ", ".join(flags)


def open_source_dataset(dataset: str, protocol: str = "auto", limit: int | None = None, intrinsics: str | None = None,
                        gt: str | None = None, gt_scale: str | None = None, scale: float | None = None,
                        scale_from: Any = None, all_points: bool = False, sparse_map: str | None = None,
                        splat_radius: int | None = None, map_poses: str | None = None,
                        min_track_length: int | None = None, min_tri_angle: float = MIN_TRI_ANGLE,
                        max_reprojection_error: float | None = None) -> Any:
    """`depthkit.open_dataset` with the sparse-model options (one-line UsageErrors for misplaced ones)."""
    from depthkit.datasets import open_dataset
    from depthkit.datasets.colmap import PointFilter
    from depthkit.errors import UsageError
    from depthkit.scale import ScaleSpec

    if not str(dataset).strip():  # an unset shell variable: '' was the current folder, read as the dataset
        raise UsageError("--dataset: empty path; give the dataset folder (or .h5 file)")
    path = Path(dataset).absolute()
    spec = ScaleSpec.parse(scale, scale_from)
    if splat_radius is not None and not (all_points or sparse_map is not None):
        raise UsageError("--splat-radius: sets the visibility test of --all-points (a COLMAP model) or --sparse-map; "
                         "neither was given")
    splat_radius = SPLAT_RADIUS if splat_radius is None else splat_radius
    if isinstance(splat_radius, bool) or not 0 <= splat_radius <= 64:
        raise UsageError(f"--splat-radius: expected an integer number of pixels in 0..64, got {splat_radius!r}")
    if map_poses is not None and sparse_map is None:
        raise UsageError("--poses: gives the trajectory of a --sparse-map; no --sparse-map was given")
    colmap: dict[str, Any] = {k: v for k, v in (("gt", gt), ("gt_scale", gt_scale)) if v is not None}
    if all_points:
        colmap["all_points"] = True
        colmap["splat_radius"] = splat_radius
    if sparse_map is None and spec.mode != "model":
        colmap["scale"] = spec
    points = PointFilter(min_track_length, min_tri_angle, max_reprojection_error)
    points.check()
    if points != PointFilter():
        colmap["points"] = points
    from depthkit.datasets.base import detect_layout

    is_colmap = detect_layout(path) == "colmap"
    if not is_colmap and sparse_map is None and (colmap or spec.mode != "model"):
        # a --sparse-map takes a scale, not the COLMAP-only options: "--gt: for a COLMAP model or a --sparse-map" led
        # to the refusal below
        only = _colmap_only_flags(colmap, points)
        if only:
            raise UsageError(f"{only}: for a COLMAP model only; {path} is not a COLMAP model")
        scale_flag = "--scale-from" if scale_from is not None else "--scale"  # the one given (a ScaleSpec of either)
        raise UsageError(f"{scale_flag}: for a COLMAP model or a --sparse-map only; {path} is not a COLMAP model")
    if not is_colmap and sparse_map is not None and colmap:
        raise UsageError(f"{_colmap_only_flags(colmap, points)}: for a COLMAP model only; with --sparse-map the "
                         f"samples are the map's visible points and the ground truth is {path}'s own")
    ds = open_dataset(path, protocol=protocol, limit=limit, intrinsics=intrinsics, **(colmap if is_colmap else {}))
    if sparse_map is not None:
        from depthkit.datasets.pointmap import with_point_map

        ds = with_point_map(ds, sparse_map, "dataset" if map_poses is None else map_poses, spec, splat_radius)
    return ds


def map_sampler(sampler: str | None, source: dict[str, Any]) -> str | None:
    """The sampler of a command given `source` (its sparse-source options): with --sparse-map, "dataset" (the map's
    visible points are the frames' samples), also when no --sampler is given; else `sampler` as given.

    Before, evaluate's and fuse's default (200 random ground-truth samples) and `--samples N` alone left the map's
    points unused without a word; an explicit --sampler that draws from the ground truth would too, so it is
    a UsageError.
    """
    from depthkit.errors import UsageError

    if not source.get("sparse_map") or sampler in (None, "dataset"):
        return "dataset" if source.get("sparse_map") else sampler
    raise UsageError(f"--sampler {sampler}: draws the samples from the ground truth, so the points of --sparse-map "
                     f"would go unused; drop --sampler (with --sparse-map the samples are the map's visible points: "
                     f"--sampler dataset) or drop --sparse-map")


#: Beyond this factor (either way) between a sparse model's samples and the ground truth at their pixels, the model's
#: units are not metres (`warn_model_units`).
UNITS_OFF = 2.0


def warn_model_units(ds: Any, sampling: dict[str, Any]) -> None:
    """One warning when a sparse model in model units (no --scale, --scale-from) gives the samples and those of its
    first frame are a median more than `UNITS_OFF` times off the ground truth at their pixels.

    Before, evaluate scored SfM depths (e.g. 130 model units) against metric ground truth without a word: MAE
    129 m, delta1 0. Drawn samples (--sampler random, ...) come from the ground truth: nothing to say then.
    """
    from depthkit.datasets.base import first_sample

    scale = ds.meta.get("scale")
    if not isinstance(scale, dict) or scale.get("mode") != "model" or sampling.get("sampler") != "dataset" \
            or not len(ds):
        return
    from depthkit.errors import DataError

    try:
        sample = first_sample(ds)
    except DataError:  # no frame loads: the run's own report says so
        return
    if sample.sparse is None:
        return
    if sample.gt is None or not np.any(sample.gt > 0):  # batch of a photo model: nothing says the unit otherwise
        import logging

        logging.getLogger("depthkit").warning(
            "%s is in model units (no --scale) and has no ground truth: the depths, depth.png and meshes written are "
            "in model units, not metres; pass --scale S (metres per model unit) or --scale-from poses FILE",
            ds.meta.get("model") or ds.root)
        return
    from depthkit.arrays import median_ratio

    ratio = median_ratio(sample.sparse, sample.gt)
    if ratio is None or 1.0 / UNITS_OFF <= ratio <= UNITS_OFF:
        return
    import logging

    logging.getLogger("depthkit").warning(
        "%s is in model units (no --scale): the samples of frame %s are a median %.3g times its ground truth at "
        "their pixels, so the depths and their scores are not in metres; pass --scale-from gt, --scale S or "
        "--scale-from poses FILE", ds.meta.get("model") or ds.root, sample.name, ratio)


def check_source_sampling(ds: Any, sampling: dict[str, Any]) -> None:
    """A sparse model without ground truth gives only its own samples: a hint instead of 'no valid pixels'."""
    from depthkit.datasets.base import first_sample
    from depthkit.errors import UsageError

    if ds.kind != "colmap" and "sparse_source" not in ds.meta:
        return
    drawn = sampling.get("sampler") in (None, "random", "keypoints", "lidar") and sampling.get("samples") is not None
    gt = first_sample(ds).gt
    if drawn and (gt is None or not np.any(gt > 0)):
        raise UsageError(f"--sampler {sampling.get('sampler') or 'random'}: {ds.root} has no ground-truth depth to "
                         f"draw samples from; use --sampler dataset (the model's or map's points)")
