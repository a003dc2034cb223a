"""`RunSpec`: what one run is (a dataset + a resolved pipeline + sampling settings + what to do per frame).

A spec is small and picklable: it travels to every worker (a local process or a Ray
worker), which opens nothing but the dataset records it holds and builds the
pipeline's plugins once.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from depthkit.errors import UsageError

#: What a worker does with each finished frame.
#: "evaluate": metrics against ground truth; "batch": write the frame's output folder;
#: "collect": hand the frame's arrays back to the driver (see `depthkit.runner.iter_frames`).
TASKS: tuple[str, ...] = ("evaluate", "batch", "collect")

#: Frame fields "collect" can hand back.
COLLECT_FIELDS: tuple[str, ...] = ("depth", "depth_pred", "rgb", "sparse", "confidence", "gt", "labels", "label_names",
                                   "intrinsics", "aux", "meshes")
DEFAULT_COLLECT: tuple[str, ...] = ("depth", "rgb", "labels", "label_names", "intrinsics", "aux")


def normalise_sampling(sampling: dict[str, Any] | None) -> dict[str, Any]:
    """The keyword arguments of `Sample.to_frame`: `samples` (int or None), `seed`, sampler options.

    >>> normalise_sampling({"seed": 3})
    {'samples': 200, 'seed': 3}
    """
    out = {"samples": 200, "seed": 0}
    out.update(dict(sampling or {}))
    samples = out["samples"]
    if samples is not None and (isinstance(samples, bool) or not isinstance(samples, int) or samples <= 0):
        raise UsageError(f"samples: expected a positive integer or None, got {samples!r}")
    from depthkit.sampling import check_seed

    out["seed"] = check_seed(out["seed"])  # -1 was taken here, then every frame failed at load one by one
    return out


@dataclass
class RunSpec:
    """One run over a dataset.

    `dataset`: a `depthkit.datasets.Dataset` (picklable records + loader); `pipeline`: the
    resolved pipeline (`Pipeline.resolved_data()`); `sampling`: keyword arguments of
    `Sample.to_frame`; `available`: the frame fields the inputs provide (validated by the
    driver); `task`: one of `TASKS`; `meshes`/`simplify`: batch output options; `outputs`: the
    extra `write_outputs` keywords (depth_png_scale, color_max, point_clouds); `save_images`:
    evaluate writes each frame's depth, error and overlay PNGs into frames/NAME/;
    `collect`: the fields "collect" returns; `keep_errors`: evaluate keeps a per-frame
    error distribution for the CDF plot.
    """

    dataset: Any
    pipeline: list[dict[str, Any]]
    sampling: dict[str, Any] = field(default_factory=dict)
    available: tuple[str, ...] = ("rgb", "sparse", "intrinsics")
    task: str = "evaluate"
    meshes: bool = True
    simplify: dict[str, Any] | None = None
    collect: tuple[str, ...] = DEFAULT_COLLECT
    keep_errors: bool = True
    outputs: dict[str, Any] = field(default_factory=dict)
    save_images: bool = False

    def __post_init__(self) -> None:
        if self.task not in TASKS:
            raise UsageError(f"task: expected one of {', '.join(TASKS)}, got {self.task!r}")
        self.sampling = normalise_sampling(self.sampling)
        bad = set(self.collect) - set(COLLECT_FIELDS)
        if bad:
            raise UsageError(f"collect: unknown field(s) {', '.join(sorted(bad))} (expected "
                             f"{', '.join(COLLECT_FIELDS)})")

    @property
    def names(self) -> list[str]:
        return list(self.dataset.names)

    def frame_inputs(self, index: int) -> list[Any]:
        """The files frame `index` is made from (recorded in its manifest; compared by `--resume`): the dataset's
        (`Dataset.files`) and every file a stage's parameter names, `{name}` being the frame's name (a prediction
        file, a checkpoint, a label image), so a frame is run again when one of them changed."""
        from depthkit.pipeline import stage_files

        files = list(self.dataset.files(index))
        return files + [path for _, _, path in stage_files(self.pipeline, self.dataset.names[index])]

    def stage_inputs(self) -> list[str]:
        """Every file a stage's parameter names for any frame (`depthkit.pipeline.stage_inputs`)."""
        from depthkit.pipeline import stage_inputs

        return stage_inputs(self.pipeline, self.names)

    def frame_config(self) -> dict[str, Any]:
        """What decides a frame's results (recorded in each frame's manifest; compared by `--resume`).

        The backend and the number of jobs are not part of it: results do not depend on them.
        """
        from depthkit import __version__

        cfg: dict[str, Any] = {
            "depthkit": __version__,
            "task": self.task,
            "pipeline": self.pipeline,
            "sampling": self.sampling,
            "protocol": getattr(self.dataset, "protocol", None),
        }
        if getattr(self.dataset, "meta", None):  # e.g. a COLMAP model's scale: other depths, other results
            cfg["dataset"] = self.dataset.meta
        if self.task == "batch":
            cfg["meshes"] = self.meshes
            cfg["simplify"] = self.simplify
        if self.task == "batch" or self.save_images:
            cfg["outputs"] = dict(self.outputs)
        if self.save_images:
            cfg["save_images"] = True
        return cfg
