"""`fuse`: complete every K-th frame of a sequence and fuse the results into one scene with per-object meshes.

    import depthkit
    result = depthkit.fuse("nyu", "../shared/data/rgbd_dataset_freiburg1_rpy", every=4, poses="dataset")
    result.scene                  # o3d.geometry.TriangleMesh, world frame, coloured
    result.objects                # {id: (name, mesh)}
    result.report                 # {"metrics": what metrics.json holds, "timings": what timings.json holds}
    result.save("out/fused")      # scene.ply, objects/, trajectory.txt, metrics.json, timings.json, ...

Poses (`poses=`):
- "dataset": the sequence's own (a TUM groundtruth.txt); a frame without one is skipped;
- "estimate": RGB-D odometry on the completed frames (`depthkit.fusion.odometry`);
- a path: a trajectory file (`depthkit.poses`: TUM .txt, Open3D .log / .json). With time stamps on
  both sides poses are matched by time (≤ 20 ms; a frame without one is skipped, with one warning),
  otherwise in order (one pose per frame of the dataset, or per fused frame).

The frames are completed by `depthkit.runner.iter_frames` (in-process, a local pool or Ray) and come
back in dataset order, and are integrated in that order (so the fused objects and their ids are the same
whatever `jobs` or `backend`). A frame whose completion or odometry fails is skipped; its reason is logged
and recorded in metrics.json, never hidden. A fusion that leaves no surface (every pixel beyond
`depth_max`, or seen in fewer than `min_views` frames) is a DataError, never an empty success.

Output folder (`save`, kind "fuse" in manifest.json):

| file | content |
|---|---|
| `scene.ply` | the fused surface, world frame (metres), vertex colours |
| `objects/object_<id>_<name>.ply` | each fused object, cut from the scene surface |
| `labels.json` | `{id: name}` of the fused objects |
| `trajectory.txt` | the poses used, TUM format (time stamps, or the frame index where the dataset has none) |
| `metrics.json` | frames fused and skipped (with reasons), pose error against ground truth, volume and object figures |
| `timings.json` | seconds per frame (completion, odometry, integration), totals, frames/s |
| `pipeline.yaml` | the resolved pipeline |
| `preview.png` | the scene and its objects, rendered in software from beside the first camera (`depthkit view`) |
"""
from __future__ import annotations

import logging
import os
import time
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from depthkit.arrays import with_numpy_defaults
from depthkit.errors import DataError, UsageError
from depthkit.fusion.odometry import OdometrySettings
from depthkit.fusion.scene import FusionSettings, SceneFusion

log = logging.getLogger("depthkit")

POSE_MODES = ("dataset", "estimate")


@dataclass
class FrameInput:
    """One completed frame as fusion sees it (depth H×W metres, rgb H×W×3 uint8, labels H×W or None)."""

    name: str
    depth: np.ndarray
    rgb: np.ndarray
    intrinsics: Any
    labels: np.ndarray | None = None
    label_names: dict[int, str] = field(default_factory=dict)
    timestamp: float | None = None
    index: int = 0
    seconds: float = 0.0
    sparse: np.ndarray | None = None
    confidence: np.ndarray | None = None  # H×W expected absolute error (metres) of `depth`, or None


@dataclass
class FuseResult:
    """The fused scene, its objects, the trajectory used and the report (see the module docstring)."""

    scene: Any
    objects: dict[int, tuple[str, Any]]
    names: list[str]
    timestamps: list[float]
    poses: np.ndarray
    skipped: list[dict[str, str]]
    metrics: dict[str, Any]
    timings: dict[str, Any]
    pipeline: list[dict[str, Any]] | None = None

    @property
    def report(self) -> dict[str, Any]:
        """What the fusion did, as `metrics.json` and `timings.json` hold it: `{"metrics": …, "timings": …}`
        (frames fused and skipped with their reasons, pose error, volume, objects; seconds)."""
        return {"metrics": self.metrics, "timings": self.timings}

    @with_numpy_defaults
    def save(self, out_dir: str | Path, overwrite: bool = False) -> Path:
        """Write the output folder (staged and swapped in whole; see `depthkit.io.outfolder`). The dataset `fuse`
        read and its trajectory file are refused as `out_dir` (or inside it), even with `overwrite`, as `fuse`'s own
        `out_dir` is: `overwrite=True` replaced the dataset folder with the fused scene."""
        import os

        from depthkit.io.outfolder import prepare_output
        from depthkit.io.paths import check_resolvable

        check_resolvable(out_dir, "out_dir")  # the current folder removed: not an OSError from os.path.abspath
        config = self.metrics.get("config", {})
        trees = [config["dataset"]] if config.get("dataset") else []
        inputs = [config["poses"]] if config.get("poses") and os.path.isfile(str(config["poses"])) else []
        with prepare_output(out_dir, kind="fuse", inputs=inputs, trees=trees, overwrite=overwrite, config=config,
                            option="out_dir") as staged:
            write_fused(self, staged.path)
        return staged.target


# -- poses -----------------------------------------------------------------------------------------
def check_every(every: Any) -> int:
    if isinstance(every, bool) or not isinstance(every, (int, np.integer)) or every < 1:
        raise UsageError(f"--every: expected a positive integer (fuse every K-th frame), got {every!r}")
    return int(every)


def given_poses(poses: str | Path, dataset: Any, every: int = 1) -> list[np.ndarray | None] | None:
    """Per fused frame (every `every`-th of `dataset`): the pose to use (None = none known), or None for "estimate".

    A trajectory file is matched by time stamp when it and the frames have them (not a `.log`),
    else in order (`in_order`: one pose per frame of the dataset as opened, or one per fused frame). A folder (a
    COLMAP model: model units) is refused.
    """
    from depthkit.poses import check_rigid, read_trajectory

    every = check_every(every)
    positions = list(range(0, len(dataset), every))
    sel = dataset.subset(positions) if every > 1 else dataset
    if isinstance(poses, str) and poses == "estimate":
        return None
    if isinstance(poses, str) and poses == "dataset":
        found = list(sel.poses)
        if not any(p is not None for p in found):
            raise UsageError(f"--poses dataset: {dataset.root} holds no camera poses (e.g. a TUM groundtruth.txt); "
                             f"use --poses estimate or --poses FILE")
        return [None if p is None else check_rigid(p, f"{dataset.root}: pose of frame {n}")
                for p, n in zip(found, sel.names, strict=True)]
    if not str(poses).strip():
        raise UsageError("--poses: empty path; give dataset, estimate or a trajectory file")
    if not Path(poses).suffix and not os.path.lexists(poses):  # `--poses Estimate` was "unknown trajectory format"
        import difflib

        near = difflib.get_close_matches(str(poses).lower(), ["dataset", "estimate"], 1, 0.6)
        raise UsageError(f"--poses {poses}: expected dataset, estimate or a trajectory file (TUM .txt, Open3D .log or "
                         f"Open3D .json), and no file is there" + (f"; did you mean '{near[0]}'?" if near else ""))
    from depthkit.colmap_model import MODEL_FILES, model_folder

    parent = Path(poses).parent  # its images.txt was "expected 8 numbers 'timestamp tx ...', got 10"
    model_file = Path(poses).stem in MODEL_FILES and Path(poses).is_file() and model_folder(parent) == parent
    if Path(poses).is_dir() or model_file:
        what = "is a COLMAP model, in model units" if model_folder(Path(poses)) is not None else "is a folder"
        what = f"is a file of the COLMAP model {parent}, in model units" if model_file else what
        raise UsageError(f"--poses {poses}: {what}; give a trajectory file (TUM .txt, Open3D .log or .json), or fuse "
                         f"the model itself (--dataset MODEL --poses dataset --scale S | --scale-from gt), or use "
                         f"the model as a --sparse-map's trajectory")
    traj = read_trajectory(poses)
    stamps = list(sel.timestamps)
    by_time = (traj.timestamps is not None and all(t is not None for t in stamps)
               and Path(poses).suffix.lower() != ".log")
    if by_time:
        return by_stamp(traj, sel.names, stamps)
    return in_order(traj, sel, every)


def by_stamp(traj: Any, names: Sequence[str], stamps: Sequence[float]) -> list[np.ndarray | None]:
    """The pose of `traj` within 20 ms of each frame's time stamp, or None (the frame is skipped, with one warning,
    as `--poses dataset` skips a frame its ground truth misses): a trajectory of some frames only (ORB-SLAM's
    KeyFrameTrajectory.txt, a tracker that lost the camera for a while) was refused whole. None matched is a
    DataError (`poses_for_frames`'s)."""
    from depthkit.poses import MAX_TIME_DIFFERENCE, match_stamps, poses_for_frames

    idx, _ = match_stamps(stamps, traj)
    if not (idx >= 0).any():
        return list(poses_for_frames(traj, names, stamps))
    missing = np.flatnonzero(idx < 0)
    if missing.size:
        log.warning("%s: %d of %d frames have no pose within %.0f ms (the first: %s) and are skipped", traj.source,
                    missing.size, len(idx), MAX_TIME_DIFFERENCE * 1000, names[int(missing[0])])
    return [None if j < 0 else traj.poses[j] for j in idx]


def in_order(traj: Any, sel: Any, every: int) -> list[np.ndarray | None]:
    """The poses of `traj` (no time stamps to match) for the fused frames `sel`, in order: one pose per frame of the
    dataset as opened (`Dataset.positions`: frame i takes pose i, whichever frames a scene, a slice or `every` keep),
    or exactly one per fused frame; a count between the two is ambiguous and refused. A `--scene`'s frames (or
    `ds[2:]`) took the first poses of the sequence's trajectory, without a word."""
    from depthkit.poses import poses_for_frames

    opened = int(getattr(sel, "opened", len(sel)))
    positions = list(getattr(sel, "positions", range(len(sel))))
    prefix = positions == list(range(len(sel)))  # the first frames (--limit): both readings agree
    if len(traj) > opened:
        log.warning("%s: %d poses for the %d frames of the sequence, matched in order (frame i takes pose i; the "
                    "last %d are not used): are they of this sequence?", traj.source, len(traj), opened,
                    len(traj) - opened)
    if len(sel) < len(traj) and (prefix or opened <= len(traj)):  # one pose per frame of the sequence
        return list(traj.poses[positions])
    if len(sel) < len(traj) < opened:
        kept = f"with --every {every}" if every > 1 else "selected"
        raise DataError(f"{traj.source}: {len(traj)} pose(s), matched in order: expected one per frame of the "
                        f"sequence ({opened}) or one per fused frame ({len(sel)} {kept})")
    return list(poses_for_frames(traj, sel.names, None))


class FrameCache:
    """Completed frames parked on disk until the pose graph is optimised (memory stays bounded on long sequences).

    Depth is kept as uint16 at 1/5000 m (0.2 mm steps; depths beyond 13.1 m, which fusion would not use
    at the usual --depth-max, are stored as float32), colour as uint8, labels as uint16 or int32.
    """

    def __init__(self) -> None:
        import tempfile

        self._dir = tempfile.TemporaryDirectory(prefix="depthkit-fuse-")
        self.items: list[tuple[FrameInput, Path]] = []

    def add(self, item: FrameInput) -> None:
        path = Path(self._dir.name) / f"{len(self.items):06d}.npz"
        depth = np.asarray(item.depth, dtype=np.float32)
        d = np.round(depth * 5000.0).astype(np.uint16) if float(depth.max(initial=0.0)) < 13.0 else depth
        labels = item.labels
        if labels is not None:
            labels = np.asarray(labels)
            labels = labels.astype(np.uint16) if labels.max(initial=0) < 65536 else labels.astype(np.int32)
        extra = {} if labels is None else {"labels": labels}
        if item.confidence is not None:
            extra["confidence"] = np.asarray(item.confidence, dtype=np.float16)  # millimetre steps near 0, plenty
        failed = None
        try:
            # numpy's stub lets the **arrays fill allow_pickle (a bool), so mypy rejects any ndarray given that way
            np.savez(path, depth=d, rgb=item.rgb, **extra)  # type: ignore[arg-type]
        except OSError as err:
            failed = err.strerror or str(err)
        if failed is not None:  # raised outside the except: a full temporary folder is not a full --out
            raise DataError(f"{self._dir.name}: cannot keep frame {item.name} in the temporary folder ({failed}); "
                            f"fuse --poses estimate keeps every frame there until the pose graph is optimised: "
                            f"set TMPDIR to a folder with more space")
        # samples not needed after tracking
        self.items.append((FrameInput(item.name, np.zeros(0), np.zeros(0), item.intrinsics, None, item.label_names,
                                      item.timestamp, item.index, item.seconds), path))

    def __iter__(self) -> Iterator[FrameInput]:
        for meta, path in self.items:
            with np.load(path, allow_pickle=False) as data:
                d = data["depth"]
                depth = d.astype(np.float32) / 5000.0 if d.dtype == np.uint16 else d
                labels = data["labels"].astype(np.int32) if "labels" in data.files else None
                conf = data["confidence"].astype(np.float32) if "confidence" in data.files else None
                yield FrameInput(meta.name, depth, data["rgb"], meta.intrinsics, labels, meta.label_names,
                                 meta.timestamp, meta.index, meta.seconds, confidence=conf)

    def close(self) -> None:
        self._dir.cleanup()


# -- the fusion loop -----------------------------------------------------------------------------------
def warn_min_views(min_views: int, fused: int) -> None:
    """One warning line when `min_views` is more than the frames fused: it is capped by them (a surface seen in
    every fused frame is kept), so the asked-for count can never be met. The default (2) is capped quietly: one
    frame still gives its surface."""
    if min_views > max(fused, FusionSettings.min_views):
        log.warning("--min-views %d is more than the %d fused frame%s, so it can never be met: surfaces seen in every "
                    "fused frame are kept (give --min-views %d or less, or fuse more frames)", min_views, fused,
                    "" if fused == 1 else "s", fused)


def fuse_stream(frames: Iterable[FrameInput | dict[str, str]], poses: list[np.ndarray | None] | None,
                settings: FusionSettings | None = None, odometry: OdometrySettings | None = None,
                progress: bool = False, total: int | None = None, unit: str = "m") -> FuseResult:
    """Fuse completed frames in order. `poses`: one per frame (None = skip), or None to estimate them.
    `unit`: how the messages name the depths' unit ("model units" for a sparse model fused without a scale).

    An item may be a dict {"name", "reason"} for a frame that could not be completed: it is
    recorded as skipped.
    """
    from depthkit.fusion.odometry import RGBDOdometry
    from depthkit.progress import Progress

    settings = settings or FusionSettings()
    fusion = SceneFusion(settings)
    tracker: RGBDOdometry | None = None
    skipped: list[dict[str, str]] = []
    used_names: list[str] = []
    used_stamps: list[float] = []
    used_poses: list[np.ndarray] = []
    medians: list[float] = []  # each fused frame's median depth, for the empty scene's line
    frame_times: dict[str, dict[str, float]] = {}
    if poses is None and odometry is None:
        odometry = OdometrySettings()
    loop = poses is None and odometry is not None and odometry.loop_closure
    cached = FrameCache() if loop else None
    bar = Progress(total or 0, "fuse", enabled=progress and bool(total))
    t_start = time.perf_counter()

    def skip(name: str, reason: str) -> None:
        skipped.append({"frame": name, "reason": reason})
        log.warning("fuse: frame %s skipped: %s", name, reason)

    try:
        for n, item in enumerate(frames):
            if isinstance(item, dict):
                skip(item["name"], item["reason"])
                bar.step(item["name"], "skipped")
                continue
            times = {"complete_s": round(float(item.seconds), 4)}
            if poses is None:
                if tracker is None:
                    tracker = RGBDOdometry(item.intrinsics, odometry)
                t0 = time.perf_counter()
                pose, info = tracker.track(item.name, item.rgb, item.depth, item.sparse)
                times["odometry_s"] = round(time.perf_counter() - t0, 4)
                if pose is None:
                    skip(item.name, f"odometry failed against frame {info.get('against')}: {info.get('reason')}")
                    frame_times[item.name] = times
                    bar.step(item.name, "skipped")
                    continue
            else:
                pose = poses[n]
                if pose is None:
                    skip(item.name, "no pose for this frame in the given poses")
                    bar.step(item.name, "skipped")
                    continue
            used_names.append(item.name)
            used_stamps.append(item.timestamp if item.timestamp is not None else float(item.index))
            used_poses.append(np.asarray(pose, dtype=np.float64))
            depth = np.asarray(item.depth)[::4, ::4]  # a hint's median: every 16th pixel is enough
            valid = depth[depth > 0]
            if valid.size:
                medians.append(float(np.median(valid)))
            if cached is not None:
                cached.add(item)  # integrated after the pose graph is optimised
            else:
                t0 = time.perf_counter()
                fusion.add(item.depth, item.rgb, item.intrinsics, pose, item.labels, item.label_names, item.name,
                           confidence=item.confidence)
                times["integrate_s"] = round(time.perf_counter() - t0, 4)
            frame_times[item.name] = times
            bar.step(item.name)
    except BaseException:  # a failure or a signal: the frames parked so far go (os._exit skips their clean-up)
        if cached is not None:
            cached.close()
        raise
    if not used_names:
        if cached is not None:
            cached.close()
        first = f": {skipped[0]['frame']}: {skipped[0]['reason']}" if skipped else ""
        raise DataError(f"fuse: no frame could be fused ({len(skipped)} skipped{first})")
    warn_min_views(settings.min_views, len(used_names))
    poses_arr = np.asarray(used_poses)
    optimise_s = 0.0
    if cached is not None:
        try:
            t0 = time.perf_counter()
            poses_arr = tracker.optimise() if tracker is not None else poses_arr
            optimise_s = time.perf_counter() - t0
            for item, pose in zip(cached, poses_arr, strict=True):
                t0 = time.perf_counter()
                fusion.add(item.depth, item.rgb, item.intrinsics, pose, item.labels, item.label_names, item.name,
                       confidence=item.confidence)
                frame_times[item.name]["integrate_s"] = round(time.perf_counter() - t0, 4)
        finally:
            cached.close()
    t0 = time.perf_counter()
    scene = fusion.scene_mesh()
    if len(scene.triangles) == 0:
        s = settings
        angle = f" and within {s.max_angle_deg:g}° of the viewing ray" if s.max_angle_deg is not None else ""
        views = min(s.min_views, len(used_names))
        raise DataError(f"fuse: the fused scene is empty: no surface was seen in {views} of "
                        f"the {len(used_names)} fused frames within --depth-max {s.depth_max:g} {unit}{angle} "
                        f"(at --voxel {s.voxel:g} {unit}){_far_hint(medians, s.depth_max)}"
                        f"{_apart_hint(poses_arr, s.depth_max, views, unit)}")
    objects = fusion.object_meshes(scene)
    extract_s = time.perf_counter() - t0
    wall = time.perf_counter() - t_start
    metrics: dict[str, Any] = {
        "frames": {"given": len(frame_times) + sum(1 for s in skipped if s["frame"] not in frame_times),
                   "fused": len(used_names), "skipped": skipped},
        "scene": {"vertices": len(scene.vertices), "triangles": len(scene.triangles)},
        "volume": fusion.stats(),
        "objects": len(objects),
        "object_list": [{"id": gid, "name": name, "vertices": len(m.vertices), "triangles": len(m.triangles),
                         "frames": fusion.tracker.frames_seen.get(gid, 0) if fusion.tracker else 0}
                        for gid, (name, m) in objects.items()],
    }
    if tracker is not None:
        metrics["odometry"] = {**tracker.summary(), "frames": tracker.log}
    timings = {"frames": frame_times, "wall_s": round(wall, 3), "extract_s": round(extract_s, 3),
               "pose_graph_s": round(optimise_s, 3),
               "frames_per_s": round(len(used_names) / wall, 4) if wall > 0 else None,
               "seconds_per_frame": round(wall / max(1, len(frame_times)), 4)}
    return FuseResult(scene, objects, used_names, used_stamps, poses_arr, skipped, metrics, timings)


def _far_hint(medians: list[float], depth_max: float) -> str:
    """"; the fused frames' depths have a median of D ..." when it lies beyond `depth_max` (a sparse model fused
    without --scale: its depths, and --depth-max with them, are in model units), else ""."""
    if not medians or not float(np.median(medians)) > depth_max:
        return ""
    return (f"; the fused frames' depths have a median of {float(np.median(medians)):.3g}, beyond --depth-max "
            f"{depth_max:g} (raise --depth-max; a sparse model without --scale or --scale-from is in model units)")


def _apart_hint(poses: np.ndarray, depth_max: float, views: int, unit: str = "m") -> str:
    """"; the cameras are at least D m apart ..." when no two camera centres lie within 2 × `depth_max` of each
    other: then no point is within `depth_max` of two cameras, and `views` >= 2 can never be met (a trajectory in
    millimetres, or in a SLAM system's own units, read as metres). Else ""."""
    if views < 2 or len(poses) < 2:
        return ""
    from scipy.spatial import cKDTree

    centres = np.asarray(poses, dtype=np.float64)[:, :3, 3]
    nearest = float(cKDTree(centres).query(centres, k=2)[0][:, 1].min())
    if not nearest > 2 * depth_max:
        return ""
    return (f"; the cameras are at least {nearest:.3g} {unit} apart, more than twice --depth-max, so no surface can be "
            f"seen from {views} of them: are the poses' positions in metres (not millimetres or a SLAM map's "
            f"own units)?")


# -- completion through the runner ------------------------------------------------------------------------
def completed_frames(pipeline: Any, dataset: Any, sampling: dict[str, Any] | None = None, backend: str = "local",
                     jobs: int | str = 1, ray_address: str | None = None,
                     progress: bool = False) -> Iterator[FrameInput | dict[str, str]]:
    """Each frame of `dataset` completed by `pipeline` (via `depthkit.runner.iter_frames`), in order."""
    from depthkit.runner import RunSpec, iter_frames
    from depthkit.runner.batch import available_fields

    spec = RunSpec(dataset, pipeline.resolved_data(), sampling or {}, available=available_fields(pipeline, dataset),
                   task="collect", collect=("depth", "rgb", "sparse", "confidence", "labels", "label_names",
                                            "intrinsics", "aux"))
    positions = list(getattr(dataset, "positions", range(len(dataset))))  # each frame's index in the dataset
    for i, res in enumerate(iter_frames(spec, backend=backend, jobs=jobs, ray_address=ray_address, progress=progress,
                                        label="complete")):
        if not res.ok:
            yield {"name": res.name, "reason": f"completion failed in {res.stage or 'pipeline'}: {res.reason}"}
            continue
        if res.depth is None:
            yield {"name": res.name, "reason": "the pipeline produced no depth map"}
            continue
        assert res.rgb is not None  # collected with every completed frame
        yield FrameInput(res.name, res.depth, res.rgb, res.intrinsics, res.labels, dict(res.label_names or {}),
                         res.aux.get("timestamp"), positions[i], float(res.timings.get("wall", 0.0)), res.sparse,
                         res.confidence)


def _load_pipeline(pipeline: Any):
    """A `Pipeline` from a Pipeline, a list of stages, a file or a shipped name ("nyu", "nyu-ednet", ...)."""
    from depthkit.pipeline import Pipeline

    if isinstance(pipeline, Pipeline):
        return pipeline
    if isinstance(pipeline, (list, tuple)):
        return Pipeline.from_data(list(pipeline))
    return Pipeline.from_file(str(pipeline))


@with_numpy_defaults
def fuse(pipeline: Any, dataset: Any, out_dir: str | Path | None = None, *, every: int = 1,
         poses: str | Path = "dataset", voxel: float | None = None, depth_max: float | None = None,
         samples: int | None = 200,
         seed: int = 0, sampling: dict[str, Any] | None = None, settings: FusionSettings | None = None,
         odometry: OdometrySettings | None = None, backend: str = "local", jobs: int | str = 1,
         ray_address: str | None = None, progress: bool = False, overwrite: bool = False,
         protected: Sequence[str | Path] = ()) -> FuseResult:
    """Complete every `every`-th frame of `dataset` with `pipeline` and fuse them (see the module docstring).

    `pipeline`: a `Pipeline`, a pipeline file, a shipped pipeline name or a list of stages;
    `dataset`: a `Dataset` or a folder for `open_dataset`; `sampling` overrides `samples`/`seed`
    with any `Sample.to_frame` keywords. `voxel` (default 0.01 m) and `depth_max` (default 3 m)
    set the usual `FusionSettings`; with `settings` they are set there, not here (given both, a
    UsageError). With `out_dir` the output folder is written (checked before any work, swapped in
    whole at the end).
    """
    from depthkit.datasets import open_dataset
    from depthkit.datasets.base import protected_inputs
    from depthkit.io.outfolder import prepare_output
    from depthkit.io.paths import check_resolvable, import_native_without_cwd, path_list
    from depthkit.runner.local import parse_jobs
    from depthkit.runner.run import check_backend

    import_native_without_cwd()  # the current folder removed: Open3D's and torch's MKL would end the process
    protected = path_list(protected, "protected")
    every = check_every(every)
    jobs = parse_jobs(jobs)  # refused as the command line refuses them, before any work
    check_backend(backend, ray_address)
    _check_kinds(out_dir, poses, sampling, settings, odometry)
    samp = {"samples": samples, "seed": seed, **(sampling or {})}
    _check_sampling(samp, progress)
    for arg, value in (("dataset", None if hasattr(dataset, "subset") else dataset), ("out_dir", out_dir),
                       ("poses", None if poses in POSE_MODES else poses)):
        check_resolvable(value, arg)  # the current folder removed: not an OSError from os.path.abspath
    given = [name for name, value in (("voxel", voxel), ("depth_max", depth_max)) if value is not None]
    if settings is not None and given:  # the settings' own would be used: the keyword silently ignored
        raise UsageError(f"{'= and '.join(given)}=: given with settings=, which has its own; set "
                         f"{' and '.join(given)} in the FusionSettings")
    pipe = _load_pipeline(pipeline)
    ds = dataset if hasattr(dataset, "subset") else open_dataset(dataset)
    if len(ds) == 0:
        raise DataError(f"{getattr(ds, 'root', dataset)}: the dataset holds no frames")
    sel = ds.subset(range(0, len(ds), every))
    if len(sel) == 1 < len(ds):
        logging.getLogger("depthkit").warning(
            "--every %d on %d frames fuses frame %s alone: a scene from one view (take --every %d or less to fuse "
            "two or more)", every, len(ds), getattr(sel[0], "name", 0), len(ds) - 1)
    if settings is None:
        defaults = FusionSettings()
        settings = FusionSettings(voxel=defaults.voxel if voxel is None else voxel,
                                  depth_max=defaults.depth_max if depth_max is None else depth_max)
    settings.check()
    pose_list = given_poses(poses, ds, every)
    if pose_list is None:
        check_one_camera(sel)
    check_pose_units(ds, samp, poses)
    config = {"pipeline": pipe.resolved_data(), "dataset": str(Path(str(ds.root)).absolute()), "every": every,
              "poses": str(poses), "sampling": samp, "fusion": settings.to_dict(),
              "odometry": (odometry or OdometrySettings()).to_dict() if pose_list is None else None}
    if getattr(ds, "meta", {}).get("scale"):  # a sparse model's units (depthkit.scale): the meshes are in them
        config["scale"] = ds.meta["scale"]
    staged = None
    if out_dir is not None:
        files, trees = protected_inputs(sel, out_dir)  # a subset keeps the dataset's meta (its input paths)
        from depthkit.pipeline import stage_inputs

        inputs = [p for p in [*protected, *files, poses if pose_list is not None and poses not in POSE_MODES else None,
                              *stage_inputs(config["pipeline"], list(sel.names))] if p]
        staged = prepare_output(out_dir, kind="fuse", inputs=inputs, trees=[ds.root, *trees], overwrite=overwrite,
                                config=config)
        staged.open()
    warn_trajectory_units(ds, samp, poses)  # after every refusal: a refused run's one line stays its only one
    warn_name_order(sel, poses)
    try:
        stream = completed_frames(pipe, sel, samp, backend, jobs, ray_address, progress)
        unit = "model units" if (config.get("scale") or {}).get("mode") == "model" else "m"
        result = fuse_stream(stream, pose_list, settings, odometry, progress=False, total=len(sel), unit=unit)
        result.pipeline = pipe.resolved_data()
        result.metrics["config"] = config
        add_pose_error(result, sel, pose_list is None or poses != "dataset")
        if staged is not None:
            write_fused(result, staged.path)
            staged.commit()
    except BaseException as err:
        if staged is not None:
            staged.abandon(err)
        raise
    return result


def in_model_units(ds: Any) -> bool:
    """Whether `ds` is a sparse model left in its own units (no --scale, no --scale-from)."""
    scale = getattr(ds, "meta", {}).get("scale")
    return isinstance(scale, dict) and scale.get("mode") == "model"


def check_one_camera(sel: Any) -> None:
    """A UsageError before any work when `--poses estimate` would track frames of more than one camera (a frame
    folder's intrinsics.json `frames`, a COLMAP model's cameras): the odometry takes the first frame's camera for
    every frame, so a frame of another size or focal length was tracked (and fused) through the wrong camera,
    without a word."""
    from depthkit.datasets.base import distinct_cameras

    first: tuple[str, Any] | None = None
    for name, k in distinct_cameras(sel):
        if first is None:
            first = (name, k)
            continue
        a, b = first[1], k
        if (a.fx, a.fy, a.cx, a.cy, a.width, a.height) != (b.fx, b.fy, b.cx, b.cy, b.width, b.height):
            raise UsageError(f"--poses estimate: frames {first[0]} and {name} have different cameras ({_camera(a)}; "
                             f"{_camera(b)}), and the RGB-D odometry tracks the frames of one camera: fuse the frames "
                             f"of one camera (--scene, --limit), or give their poses (--poses FILE)")


def _camera(k: Any) -> str:
    """A camera in a message: its size and focal length."""
    return f"{k.width}x{k.height}, fx {k.fx:g}"


def check_pose_units(ds: Any, samp: dict[str, Any], poses: Any) -> None:
    """A UsageError for a sparse model in model units (no --scale) fused with its own poses from samples drawn from
    the ground truth (metres): each frame's depth then came out in metres and its pose in model units, and the
    frames did not fit together ("the fused scene is empty ... within --depth-max 3 model units", or a wrong scene
    where the units happen to be near metres)."""
    sampler = samp.get("sampler") or "random"
    if not in_model_units(ds) or sampler == "dataset" or not (isinstance(poses, str) and poses == "dataset"):
        return
    raise UsageError(f"--sampler {sampler}: draws the samples, and so the depths, from the ground truth in metres, "
                     f"but the poses of {ds.meta.get('model') or ds.root} are in model units (no --scale); pass "
                     f"--scale-from gt (or --scale S, --scale-from poses FILE), or --sampler dataset for the model's "
                     f"own points")


def warn_trajectory_units(ds: Any, samp: dict[str, Any], poses: Any) -> None:
    """One warning for a sparse model in model units (no --scale) whose own points are fused with a trajectory from
    elsewhere (`--poses FILE`): the depths are in model units, and a trajectory of another source (a TUM
    groundtruth.txt, a SLAM log) most likely in metres, so the frames were placed at one scale and built at another
    without a word. `--scale-from poses FILE` fits the model to the trajectory."""
    if not in_model_units(ds) or (samp.get("sampler") or "random") != "dataset" \
            or not isinstance(poses, (str, os.PathLike)) or str(poses) in ("dataset", "estimate"):
        return
    import logging

    logging.getLogger("depthkit").warning(
        "%s is in model units (no --scale) and the poses come from %s: unless that trajectory is in the model's "
        "units too, the frames are placed at one scale and their depths are another; pass --scale-from poses %s "
        "to fit the model to it (or --scale S)", ds.meta.get("model") or ds.root, poses, poses)


def warn_name_order(sel: Any, poses: Any) -> None:
    """One warning when frames without time stamps (a frame folder, an Open3D layout) are fused in an order their
    names' numbers contradict (f_10 before f_2: a folder named without zero padding, read in name order as text)
    while that order matters: `estimate` tracks each frame against the ones before, and a trajectory file is matched
    to them in order. Frame f_10 took the pose of f_2, without a word."""
    from depthkit.io.namefold import number_order_break

    if isinstance(poses, str) and poses == "dataset" or any(t is not None for t in sel.timestamps):
        return
    names = list(sel.names)
    first = number_order_break(names)
    if first is None:
        return
    how = "tracks each frame against the ones before it" if poses == "estimate" else "is matched to them in that order"
    log.warning("fuse: the frames are taken in name order as text (%s before %s), and --poses %s %s: name them "
                "with zero-padded numbers (f_0002.png)", names[first], names[first + 1], poses, how)


#: The keywords of `Sample.to_frame` that `fuse`'s `samples`, `seed` and `sampling` give.
TO_FRAME_KEYS = ("samples", "seed", "sampler", "noise", "beams", "elevation", "azimuth_step", "detector")


def _check_sampling(samp: dict[str, Any], progress: Any) -> None:
    """UsageError, before any work, for `progress` not True or False ("no" was true) and a sampling setting that
    every frame would refuse (seed=-1, an unknown key, an option of another sampler): was one frame skipped after
    another, then "DataError: fuse: no frame could be fused"."""
    if not isinstance(progress, (bool, np.bool_)):
        raise UsageError(f"progress: expected True or False, got {progress!r}")
    unknown = sorted(map(str, set(samp) - set(TO_FRAME_KEYS)))
    if unknown:
        raise UsageError(f"sampling: unknown keyword {unknown[0]!r} (Sample.to_frame takes {', '.join(TO_FRAME_KEYS)})")
    from depthkit.sampling import check_sampler_options, check_seed

    check_seed(samp.get("seed", 0))

    check_sampler_options(samp.get("sampler", "random"),
                          {k: v for k, v in samp.items() if k not in ("samples", "seed", "sampler", "noise")})


def _check_kinds(out_dir: Any, poses: Any, sampling: Any, settings: Any, odometry: Any) -> None:
    """One UsageError naming the `fuse` argument of a wrong kind (a Python caller's), before any work."""
    import os

    from depthkit.io.outfolder import is_text_path, path_kind

    if out_dir is not None and not is_text_path(out_dir):
        raise UsageError(f"out_dir: expected a folder path (str or Path) or None, got {path_kind(out_dir)}")
    if not isinstance(poses, (str, os.PathLike)):
        raise UsageError(f"poses: expected {' or '.join(map(repr, POSE_MODES))} or a trajectory file path, got "
                         f"{type(poses).__name__}")
    if sampling is not None and not isinstance(sampling, dict):
        raise UsageError(f"sampling: expected a dict of Sample.to_frame keywords or None, got "
                         f"{type(sampling).__name__}")
    if settings is not None and not isinstance(settings, FusionSettings):
        raise UsageError(f"settings: expected a FusionSettings or None (voxel= and depth_max= set the usual ones), got "
                         f"{type(settings).__name__}")
    if odometry is not None and not isinstance(odometry, OdometrySettings):
        raise UsageError(f"odometry: expected an OdometrySettings or None, got {type(odometry).__name__}")


def add_pose_error(result: FuseResult, dataset: Any, compare: bool) -> None:
    """metrics["pose_error"]: ATE (rigid alignment) and per-step rotation error against the dataset's own poses."""
    from depthkit.fusion.odometry import rotation_angle_deg
    from depthkit.poses import ate, invert

    if not compare:
        return
    truth = dict(zip(dataset.names, dataset.poses, strict=True))
    pairs = [(p, truth[n]) for n, p in zip(result.names, result.poses, strict=True) if truth.get(n) is not None]
    if len(pairs) < 2:
        return
    est = np.array([p for p, _ in pairs])
    ref = np.array([g for _, g in pairs])
    rot = [rotation_angle_deg(invert(invert(ref[i]) @ ref[i + 1]) @ (invert(est[i]) @ est[i + 1]))
           for i in range(len(est) - 1)]
    still = ate(np.tile(np.eye(4), (len(ref), 1, 1)), ref)
    result.metrics["pose_error"] = {"ate_m": ate(est, ref), "ate_of_a_still_camera_m": still["rmse"],
                                    "relative_rotation_deg": {"mean": float(np.mean(rot)),
                                                              "median": float(np.median(rot)),
                                                              "max": float(np.max(rot))},
                                    "frames_compared": len(pairs)}


# -- writing -------------------------------------------------------------------------------------------------
def view_transform(poses: np.ndarray, vertices: np.ndarray) -> np.ndarray:
    """4×4 world-to-view transform for a picture of a fused scene.

    Axes: the mean orientation of the fused cameras (so "down" is the cameras' down);
    origin: their mean centre moved back along the mean viewing direction until every
    vertex lies at least 0.5 m in front (the renderer projects from the origin).
    """
    from depthkit.poses import align_poses, invert

    poses = np.asarray(poses, dtype=np.float64).reshape(-1, 4, 4)
    mean = invert(align_poses(np.tile(np.eye(4), (len(poses), 1, 1)), poses))  # the pose closest to all of them
    v = np.asarray(vertices, dtype=np.float64)
    local = v @ mean[:3, :3].T + mean[:3, 3] if len(v) else np.zeros((1, 3))
    extent = float(np.ptp(local[:, :2], axis=0).max()) if len(local) > 1 else 1.0
    back = max(0.0, 0.5 - float(np.percentile(local[:, 2], 1))) + 0.5 * extent
    out = mean.copy()
    out[2, 3] += back
    return out


def fused_preview(scene, objects: dict[int, tuple[str, Any]], poses: np.ndarray, width: int = 480,
                  height: int = 360) -> np.ndarray:
    """H×(2W)×3 uint8: the fused scene in its colours (left) and its objects in false colours (right).

    Drawn by the software renderer (`depthkit.render`) from behind the fused cameras (`view_transform`),
    so a world frame with z up (motion capture) still gives an upright picture.
    """
    import open3d as o3d

    from depthkit.render import render_meshes

    view = view_transform(poses, np.asarray(scene.vertices))
    rng = np.random.default_rng(0)
    left = o3d.geometry.TriangleMesh(scene).transform(view)
    parts = []
    for _, (_, mesh) in sorted(objects.items()):
        m = o3d.geometry.TriangleMesh(mesh).transform(view)
        m.paint_uniform_color(rng.uniform(0.15, 0.95, 3))
        parts.append(m)
    kw: dict[str, Any] = dict(width=width, height=height, yaw=20.0, pitch=15.0)
    return np.concatenate([render_meshes([left], **kw), render_meshes(parts or [left], **kw)], axis=1)


def write_fused(result: FuseResult, folder: str | Path) -> list[Path]:
    """Write a `FuseResult` into `folder` (the staging folder of an output)."""
    import yaml

    from depthkit.io.atomic import write_json, write_text_atomic
    from depthkit.io.meshes import object_filename, write_mesh
    from depthkit.io.outputs import _jsonable
    from depthkit.poses import Trajectory, write_tum

    out = Path(folder)
    out.mkdir(parents=True, exist_ok=True)
    written = []
    model = ((result.metrics.get("config") or {}).get("scale") or {}).get("mode") == "model"
    frame = (f"depthkit fuse: units {'model units (a sparse model without --scale)' if model else 'metres'}; world "
             "frame of trajectory.txt")
    if len(result.scene.triangles):
        from depthkit.io.images import write_png

        written.append(write_mesh(out / "scene.ply", result.scene, frame))
        written.append(write_png(out / "preview.png", fused_preview(result.scene, result.objects, result.poses)))
    for gid, (name, mesh) in result.objects.items():
        written.append(write_mesh(out / "objects" / object_filename(gid, name), mesh, frame))
    written.append(write_json(out / "labels.json", {str(k): v for k, (v, _) in result.objects.items()}, indent=1))
    model = ((result.metrics.get("config") or {}).get("scale") or {}).get("mode") == "model"  # no --scale
    written.append(write_tum(out / "trajectory.txt", Trajectory(result.poses, np.asarray(result.timestamps)),
                             comment="depthkit fuse: camera-to-world poses of the fused frames",
                             unit="model units, not metres: the model was fused without --scale" if model else
                             "metres"))
    written.append(write_json(out / "metrics.json", _jsonable(result.metrics)))
    written.append(write_json(out / "timings.json", _jsonable(result.timings)))
    if result.pipeline is not None:
        written.append(write_text_atomic(out / "pipeline.yaml",
                                         "# resolved pipeline (every parameter, defaults included)\n"
                                         + yaml.safe_dump({"stages": result.pipeline}, sort_keys=False)))
    return written
