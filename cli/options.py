"""Options shared by several commands (inputs, overrides, output folder)."""
from __future__ import annotations

from collections.abc import Callable
from typing import Any

import click

from depthkit.io.frames import DEFAULT_MAX_PIXELS
from depthkit.io.images import DEFAULT_MAX_DEPTH

_path = click.Path(dir_okay=False, path_type=str)


class Whole(click.IntRange):
    """A whole-number option in ASCII decimal digits (`depthkit.numbers`; click's int() also reads `1_000`, `５`
    and `٣`), optionally bounded as `click.IntRange`."""

    name = "integer"

    def convert(self, value: Any, param: click.Parameter | None, ctx: click.Context | None) -> Any:
        return super().convert(_decimal(self, value, True, param, ctx), param, ctx)

    def _describe_range(self) -> str:
        """click's range text for --help ('x>=1'); none when unbounded (click's own would print 'x<=None')."""
        return super()._describe_range() if self.min is not None or self.max is not None else ""

    def __repr__(self) -> str:
        return f"Whole({self._describe_range()})" if self.min is not None or self.max is not None else "Whole"


class Number(click.FloatRange):
    """A finite number option in ASCII decimal notation (`1.5`, `.5`, `1e-3`; not `nan`, `inf`, `1e309`, `1_0`,
    `0,5`, `５`), optionally bounded as `click.FloatRange`."""

    name = "float"

    def convert(self, value: Any, param: click.Parameter | None, ctx: click.Context | None) -> Any:
        return super().convert(_decimal(self, value, False, param, ctx), param, ctx)

    def _describe_range(self) -> str:
        """click's range text for --help ('x>=1'); none when unbounded (click's own would print 'x<=None')."""
        return super()._describe_range() if self.min is not None or self.max is not None else ""

    def __repr__(self) -> str:
        return f"Number({self._describe_range()})" if self.min is not None or self.max is not None else "Number"


def _decimal(kind: click.ParamType, value: Any, whole: bool, param: click.Parameter | None,
             ctx: click.Context | None) -> Any:
    """Text `value` as the int (`whole`) or finite float `depthkit.numbers` reads, else `kind`'s one-line failure;
    a value that is not text (a default) as it is."""
    if not isinstance(value, str):
        return value
    import math

    from depthkit.numbers import number_hint, parse_number

    number = parse_number(value, whole=whole)
    if number is None:
        kind.fail(f"{_shown(value)} is not a {'whole ' if whole else ''}number{number_hint(value, whole)}", param, ctx)
    if not whole and not math.isfinite(number):  # an int of any size is exact (isfinite overflowed above 1e308)
        kind.fail(f"{_shown(value)} is not a finite number (it is {number} as a float)", param, ctx)
    return number


def _shown(value: str) -> str:
    """`value` quoted for a message, cut to 40 characters."""
    return repr(value) if len(value) <= 40 else repr(value[:39] + "…")


#: An unbounded whole number / finite number option (for `type=`: click's own int / float read `1_000` and `５`).
WHOLE = Whole()
NUMBER = Number()
#: --seed: any whole number ≥ 0, as the Python API's `seed` (numpy's generators take any size; only a training
#: config's `seed` stops at 2**63 - 1, for torch.manual_seed).
SEED = Whole(min=0)


def input_options(required: bool = False) -> Callable[[Callable], Callable]:
    """--rgb/--sparse/--intrinsics/--gt/--labels plus depth PNG scales."""

    def decorate(fn: Callable) -> Callable:
        opts = [
            click.option("--rgb", type=_path, help="RGB image (PNG/JPEG)."),
            click.option("--sparse", type=_path, help="Sparse depth: uint16 PNG (see --sparse-scale), .npy metres, or "
                                                      "CSV/JSON list of u,v,depth points."),
            click.option("--intrinsics", type=_path,
                         help="Intrinsics JSON: {fx, fy, cx, cy, width, height} or Open3D's format."),
            click.option("--gt", type=_path, default=None,
                         help="Optional ground-truth depth (PNG/.npy) for metrics and an error map."),
            click.option("--labels", type=_path, default=None,
                         help="Optional reference label PNG (frame.gt_labels; used by segment.labels)."),
            click.option("--sparse-scale", default=None,
                         help="Depth PNG scale of --sparse: number or nyu|tum|kitti (default 1000 = mm)."),
            click.option("--gt-scale", default=None, help="Depth PNG scale of --gt (default 1000 = mm)."),
            click.option("--max-depth", type=NUMBER, default=DEFAULT_MAX_DEPTH, show_default=True,
                         help="Refuse sparse / ground-truth depths above this many metres (a wrong scale, usually)."),
            click.option("--max-pixels", type=Whole(min=4), default=DEFAULT_MAX_PIXELS, show_default=True,
                         help="Refuse larger images before any work (memory and time grow with the pixels; "
                              "at least 4 = 2x2)."),
            click.option("--max-side", type=Whole(min=2), default=None,
                         help="Shrink every input so the longer image side is at most this many pixels."),
        ]
        for opt in reversed(opts):
            fn = opt(fn)
        return fn

    return decorate


#: The PIPELINE argument: a pipeline file or a shipped pipeline's name. A folder is allowed through (a folder called
#: like a shipped pipeline, e.g. a dataset folder `nyu/`, must not hide it; `Pipeline.from_file` refuses other folders).
pipeline_argument = click.argument("pipeline", type=click.Path(path_type=str))

set_option = click.option(
    "--set", "overrides", multiple=True, metavar="STAGE.PARAM=VALUE",
    help="Override a parameter (e.g. deform.iterations=20) or swap a plugin (e.g. predict=nearest). Repeatable. "
         "VALUE is read as YAML (20, 0.5, true, [1, 2]); numbers in decimal digits (0x10, 1_000 are text).",
)

out_option = click.option("--out", "out_dir", required=True, type=click.Path(file_okay=False, path_type=str),
                          help="Output folder.")

overwrite_option = click.option(
    "--overwrite", is_flag=True,
    help="Replace --out even when it holds files depthkit did not write (a depthkit output folder is always replaced "
         "as a whole).",
)


#: Most LiDAR beams `--beams` accepts (scanners have 16 to 128; more rows than any image has is a typo).
MAX_BEAMS = 4096

#: Input limits: command-line only (a pipeline file's `inputs` cannot set them).
LIMIT_KEYS = ("max_depth", "max_pixels", "max_side")


def check_scales_used(cli_values: dict[str, Any], has_gt: bool, drawn: str | None = None,
                      pipeline: bool = True) -> None:
    """A usage error for --gt-scale with no ground truth (`has_gt`: --gt or, with `pipeline`, the file's gt input),
    and for --sparse-scale when `drawn` (the option that draws the samples from --gt) replaces --sparse: the scale
    was ignored without a word, exit 0."""
    from depthkit.errors import UsageError

    if cli_values.get("gt_scale") is not None and not has_gt:
        nor = " (nor a 'gt' input in the pipeline file)" if pipeline else ""
        raise UsageError(f"--gt-scale {cli_values['gt_scale']}: sets the depth scale of the ground truth, and no --gt "
                         f"was given{nor}; give --gt, or drop --gt-scale")
    if cli_values.get("sparse_scale") is not None and drawn:
        raise UsageError(f"--sparse-scale {cli_values['sparse_scale']}: sets the depth scale of --sparse, and {drawn} "
                         "draws the samples from --gt instead; drop --sparse-scale (the scale of --gt is --gt-scale)")


def merged_inputs(cli_values: dict[str, Any], defaults: dict[str, Any]) -> dict[str, Any]:
    """Command-line inputs win over a pipeline file's `inputs` section."""
    keys = ("rgb", "sparse", "intrinsics", "gt", "labels", "sparse_scale", "gt_scale", "original_size")
    out = {k: cli_values.get(k) if cli_values.get(k) is not None else defaults.get(k) for k in keys}
    out.update({k: cli_values[k] for k in LIMIT_KEYS if k in cli_values})
    return out


def mesh_options(fn: Callable) -> Callable:
    """--no-meshes and the pymeshlab clean-up/decimation of exported meshes."""
    opts = [
        click.option("--no-meshes", is_flag=True,
                     help="Do not write the mesh PLYs (objects/, objects_original/, scene.ply); --point-clouds still "
                          "writes its points/."),
        click.option("--simplify", "simplify_ratio", type=Number(0, 1, min_open=True), default=None,
                     help="Decimate exported meshes to this fraction of their faces (quadric edge collapse)."),
        click.option("--target-faces", type=Whole(min=1, max=2**31 - 1), default=None,
                     help="Decimate each exported mesh to N faces."),
        click.option("--min-piece-faces", type=Whole(min=0, max=2**31 - 1), default=0,
                     help="Remove isolated mesh pieces with fewer faces than this before export."),
    ]
    for opt in reversed(opts):
        fn = opt(fn)
    return fn


def simplify_settings(simplify_ratio: float | None, target_faces: int | None,
                      min_piece_faces: int, no_meshes: bool = False) -> dict[str, Any] | None:
    """The `simplify` argument of `write_outputs`, or None when nothing was asked for."""
    if simplify_ratio is not None and target_faces is not None:
        raise click.UsageError("give --simplify or --target-faces, not both")
    given = [flag for flag, value in (("--simplify", simplify_ratio), ("--target-faces", target_faces),
                                      ("--min-piece-faces", min_piece_faces or None)) if value is not None]
    if no_meshes and given:  # they were ignored without a word
        raise click.UsageError(f"{given[0]}: shapes the exported meshes, and --no-meshes writes none; give one of "
                               "them")
    if simplify_ratio is not None and simplify_ratio != simplify_ratio:  # NaN passes click's range check
        raise click.UsageError(f"--simplify: expected a fraction of the faces in (0, 1], got {simplify_ratio}")
    if simplify_ratio is None and target_faces is None and not min_piece_faces:
        return None
    return {"ratio": simplify_ratio, "target_faces": target_faces, "min_component_faces": min_piece_faces}


def check_mesh_options(stages: list[tuple[str, tuple[str, ...]]], simplify: dict[str, Any] | None) -> None:
    """A usage error for --simplify, --target-faces or --min-piece-faces when no stage of the pipeline makes meshes
    (`stages`: each stage's qualified name and the fields it provides). They were ignored: exit 0 and "meshes 0 -> 0
    faces"."""
    from depthkit.errors import UsageError
    from depthkit.io.outputs import check_meshes_made

    if not simplify:
        return
    given = next(flag for flag, key in (("--simplify", "ratio"), ("--target-faces", "target_faces"),
                                        ("--min-piece-faces", "min_component_faces")) if simplify.get(key))
    try:
        check_meshes_made(stages, given)
    except UsageError as err:  # click's kind: its line points at the command's --help
        raise click.UsageError(str(err)) from None


#: What `--sampler` defaults to, per command (its --help says it: "random ... (default)" was wrong for batch, which
#: uses a dataset's own sparse input, for train, which keeps its config's, and with --sparse-map).
SAMPLER_DEFAULT = "random"
SAMPLER_DEFAULT_MAP = "random; dataset with --sparse-map (its points)"
BATCH_SAMPLER_DEFAULT = "dataset (its own sparse input, or a --sparse-map's points), random when it has none"


def sampler_options(with_count: bool = False, default: str = SAMPLER_DEFAULT) -> Callable[[Callable], Callable]:
    """--sampler, --beams, --elevation, --detector (and --samples/--seed when `with_count`); `default`: what the
    command's --sampler help says it defaults to.

    The values reach the command as keyword arguments; `sampling_settings` turns
    them into the `sampling` dict that `Sample.to_frame(**sampling)` takes.
    """

    def decorate(fn: Callable) -> Callable:
        opts = [
            click.option("--sampler", type=click.Choice(["random", "dataset", "lidar", "keypoints"]), default=None,
                         help="Where the sparse input comes from: random ground-truth pixels, the dataset's "
                              "own (KITTI velodyne_raw, sparse/), a simulated spinning LiDAR, or image corners "
                              f"(FAST/ORB). Default: {default}."),
            click.option("--beams", type=WHOLE, default=None, help="lidar: number of beams (default 64)."),
            click.option("--elevation", default=None, metavar="LOW,HIGH",
                         help="lidar: elevation span of the beams in degrees (default -24.9,2 as KITTI's HDL-64E)."),
            click.option("--detector", type=click.Choice(["fast", "orb"]), default=None,
                         help="keypoints: corner detector (default fast)."),
            click.option("--noise", default=None, metavar="MODEL[:P],...",
                         help="Perturb the samples after the sampler, seeded: relative:S, stereo:C, outliers:P, "
                              "quantize:Q, parallax:H (or DX:DY:DZ), comma-separated and applied in order "
                              "(e.g. relative:0.05,outliers:0.05; see depthkit.noise)."),
        ]
        if with_count:
            opts += [
                click.option("--samples", type=WHOLE, default=None,
                             help="Samples to draw (random/keypoints, default 200) or the most to keep "
                                  "(lidar/dataset)."),
                click.option("--seed", type=SEED, default=0, show_default=True,
                             help="Sampling seed (a whole number ≥ 0, of any size)."),
            ]
        for opt in reversed(opts):
            fn = opt(fn)
        return fn

    return decorate


def sampling_settings(sampler: str | None, beams: int | None = None, elevation: str | None = None,
                      detector: str | None = None, samples: int | None = None, seed: int = 0,
                      noise: str | None = None) -> dict[str, Any]:
    """The `sampling` dict for `Sample.to_frame(**sampling)` / `draw_samples`; bad values are one-line UsageErrors.

    >>> sampling_settings("lidar", beams=32, samples=None)
    {'sampler': 'lidar', 'samples': None, 'seed': 0, 'beams': 32}
    """
    from depthkit.errors import UsageError

    name = sampler or "random"
    if beams is not None and not 0 < beams <= MAX_BEAMS:
        raise UsageError(f"--beams: expected a number of LiDAR beams in 1..{MAX_BEAMS}, got {beams}")
    if samples is not None and samples <= 0:
        raise UsageError(f"--samples: expected a positive number of samples, got {samples}")
    for flag, value, owner in (("--beams", beams, "lidar"), ("--elevation", elevation, "lidar"),
                               ("--detector", detector, "keypoints")):
        if value is not None and name != owner:
            raise UsageError(f"{flag}: only applies to --sampler {owner} (the sampler is {name})")
    out: dict[str, Any] = {"sampler": name, "samples": samples, "seed": seed}
    if name == "lidar":
        out["beams"] = 64 if beams is None else beams
        if elevation is not None:
            out["elevation"] = list(parse_elevation(elevation))
    if name == "keypoints" and detector is not None:
        out["detector"] = detector
    if noise is not None:
        from depthkit.noise import parse_noise

        spec = parse_noise(noise)
        if spec:
            out["noise"] = spec.text
    return out


def check_seed_used(ctx: click.Context, sampling: dict[str, Any] | None) -> None:
    """A UsageError for a --seed that seeds nothing: no sampling at all, or --sampler dataset (the samples as given)
    without --samples or --noise (`--sampler dataset --seed 7` and `--noise none --seed 7` ran, the seed recorded and
    changing nothing)."""
    from depthkit.errors import UsageError

    if ctx.get_parameter_source("seed") is click.core.ParameterSource.DEFAULT:
        return
    seed = ctx.params.get("seed")
    if sampling is None:
        raise UsageError(f"--seed {seed}: seeds --sampler, --samples or --noise, and none was given (the sparse input "
                         "is used as given)")
    if sampling.get("sampler") == "dataset" and sampling.get("samples") is None and not sampling.get("noise"):
        raise UsageError(f"--seed {seed}: seeds --samples or --noise, and without them the samples given (--sparse, "
                         "or the dataset's own: --sampler dataset) are used as they are; drop --seed, or add --samples "
                         "N (a seeded subset) or --noise")


def parse_elevation(text: str) -> tuple[float, float]:
    """`LOW,HIGH` degrees → (low, high); a one-line UsageError naming --elevation otherwise."""
    from depthkit.errors import UsageError
    from depthkit.numbers import parse_number

    parts = [parse_number(p, whole=False) for p in str(text).replace(":", ",").split(",")]
    if len(parts) != 2 or None in parts:
        raise UsageError(f"--elevation: expected LOW,HIGH in degrees (e.g. -24.9,2), got {text!r}")
    lo, hi = (float(p) for p in parts if p is not None)
    if not -90 < lo < hi < 90:
        raise UsageError(f"--elevation: expected -90 < LOW < HIGH < 90 degrees, got {text!r}")
    return lo, hi


#: The defaults of --depth-png-scale and --color-max: a dataset's convention (batch, evaluate), or, for one frame
#: (run, load ... export: no dataset kind), the inputs' PNG scale and the depth's 99th percentile ("NYU 10, KITTI 80"
#: never applied there).
DATASET_OUTPUT_DEFAULTS = ("the dataset's convention, KITTI 256, TUM 5000, else 1000 = mm",
                           "NYU 10, KITTI 80, else the 99th percentile")
FRAME_OUTPUT_DEFAULTS = ("--gt-scale (with --gt), else --sparse-scale, else 1000 = mm",
                         "the 99th percentile of the depth")
RUN_OUTPUT_DEFAULTS = ("the pipeline's inputs: depth_png_scale (a run folder's pipeline.yaml), else "
                       + FRAME_OUTPUT_DEFAULTS[0], FRAME_OUTPUT_DEFAULTS[1])


def output_options(preview: bool = False, point_clouds: bool = True,
                   defaults: tuple[str, str] = DATASET_OUTPUT_DEFAULTS) -> Callable[[Callable], Callable]:
    """--depth-png-scale, --color-max, --point-clouds (and --no-preview when the command writes a preview);
    `defaults`: what the command's help says the first two default to."""

    def decorate(fn: Callable) -> Callable:
        opts = [
            click.option("--depth-png-scale", type=NUMBER, default=None,
                         help=f"depth.png = metres x SCALE (default: {defaults[0]})."),
            click.option("--color-max", type=NUMBER, default=None,
                         help=f"Depth colour maps span 0..M metres (default: {defaults[1]})."),
        ]
        if point_clouds:
            opts.append(click.option("--point-clouds", is_flag=True,
                                     help="Also write points/object_<id>[_<name>].ply: per-object coloured point "
                                          "clouds."))
        if preview:
            opts.append(click.option("--no-preview", is_flag=True,
                                     help="Do not draw preview.png (a software render of the meshes)."))
        for opt in reversed(opts):
            fn = opt(fn)
        return fn

    return decorate


def output_settings(depth_png_scale: float | None = None, color_max: float | None = None, point_clouds: bool = False,
                    no_preview: bool | None = None) -> dict[str, Any]:
    """The extra `write_outputs` keywords; a bad value is a one-line UsageError naming its option.

    >>> output_settings(256.0, None, True, False)
    {'depth_png_scale': 256.0, 'color_max': None, 'point_clouds': True, 'preview': True}
    """
    import math

    from depthkit.errors import UsageError

    if depth_png_scale is not None and not (math.isfinite(depth_png_scale) and depth_png_scale > 0):
        raise UsageError(f"--depth-png-scale: expected a positive number (depth.png = metres x scale; 1000 = mm, "
                         f"256 = KITTI, 5000 = TUM), got {depth_png_scale:g}")
    if color_max is not None and not (math.isfinite(color_max) and color_max > 0):
        raise UsageError(f"--color-max: expected a positive number of metres, got {color_max:g}")
    if color_max is not None:
        from depthkit.io.exports import check_color_max

        check_color_max(color_max)
    out: dict[str, Any] = {"depth_png_scale": depth_png_scale, "color_max": color_max, "point_clouds": point_clouds}
    if no_preview is not None:
        out["preview"] = not no_preview
    return out
