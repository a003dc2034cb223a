"""A SLAM map as the sparse input of any sequence: a world point cloud + a trajectory -> samples by projection.

    ds = with_point_map(open_dataset("../shared/data/rgbd_dataset_freiburg1_rpy"), "map.ply", "trajectory.txt")

Each frame of the wrapped dataset keeps its image, intrinsics and ground truth; its `sparse`
input becomes the map points that its camera sees (`depthkit.pointmap`: projection with the
frame's pose, a z-buffer of `splat_radius`-pixel splats drops the points behind nearer ones,
one sample per pixel) and its `pose` the trajectory's. The trajectory (`poses`) is a TUM
`.txt`, an Open3D `.log` / `.json`, a COLMAP model folder (matched by image name), or
"dataset" (the sequence's own poses); it is matched to the frames by time stamp when both have
them (≤ 20 ms), else in order. A frame without a pose fails to load (recorded as such); a
trajectory that matches no frame is refused before any work. The map and the trajectory are
in the map's units, scaled by `scale` (`depthkit.scale`) like a COLMAP model.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from depthkit.datasets.base import Dataset, Sample
from depthkit.errors import DataError, UsageError
from depthkit.io.images import DEFAULT_MAX_DEPTH
from depthkit.pointmap import SPLAT_RADIUS, TOLERANCE, project_world, rasterize_samples, read_point_map, visible
from depthkit.scale import (
    ScaleSpec,
    Similarity,
    check_scene_depth,
    fit_trajectory,
    match_poses,
    read_poses,
    scale_from_gt,
)


@dataclass(frozen=True)
class MapRecord:
    """A wrapped frame: the reader's own record (`inner`) and the pose the map's trajectory gives it (or None)."""

    name: str
    scene: str | None
    timestamp: float | None
    pose: np.ndarray | None
    map_file: Path
    inner: Any


class MapLoader:
    """Loads the inner sample and replaces its sparse input and pose (picklable)."""

    def __init__(self, inner: Any, xyz: np.ndarray, trajectory: str, similarity: Similarity,
                 splat_radius: int = SPLAT_RADIUS, tolerance: float = TOLERANCE):
        self.inner = inner
        self.xyz = xyz
        self.trajectory = trajectory
        self.similarity = similarity
        self.splat_radius = splat_radius
        self.tolerance = tolerance

    def samples(self, sample: Sample, pose: np.ndarray) -> np.ndarray:
        """H×W float32: the visible map points' depths in this frame (output units)."""
        shape = sample.shape
        u, v, z = project_world(self.xyz, pose, sample.intrinsics)
        keep = visible(u, v, z, shape, self.splat_radius, self.tolerance)
        sparse, _ = rasterize_samples(u[keep], v[keep], z[keep], shape)
        return sparse

    def __call__(self, rec: MapRecord) -> Sample:
        if rec.pose is None:
            raise DataError(f"{self.trajectory}: no pose for frame {rec.name}")
        sample = self.inner(rec.inner)
        sparse = self.samples(sample, rec.pose)
        source = sample.source
        if not sparse.any():  # say why: the sampler's 'holds no samples' names only the source (the frame's image)
            pu, pv, pz = project_world(self.xyz, rec.pose, sample.intrinsics)
            front = np.isfinite(pz) & (pz > 0)
            h, w = sample.shape
            inside = front & (pu >= -0.5) & (pu < w - 0.5) & (pv >= -0.5) & (pv < h - 0.5)
            source = (f"{rec.map_file} from frame {rec.name} ({int(inside.sum())} of its {len(pz)} points inside the "
                      f"{w}x{h} image, {int(front.sum())} in front of the camera: check the frame's pose)")
        far = ~np.isfinite(sparse) | (sparse > DEFAULT_MAX_DEPTH)
        if far.any():  # a wrong unit or --scale: refused here, as every sparse reader does, not deep in the outputs
            v, u = (int(a[0]) for a in np.nonzero(far))
            z = float(sparse[v, u])
            depth = f"{z:.4g} m" if np.isfinite(z) else "beyond 3.4e38 m"
            raise DataError(f"{rec.map_file}: a map point seen by frame {rec.name} lies at depth {depth} (pixel u={u}, "
                            f"v={v}), above {DEFAULT_MAX_DEPTH:g} m (map units x scale {self.similarity.s:.4g}); check "
                            "the map's units or --scale")
        return dataclasses.replace(sample, sparse=sparse, pose=rec.pose.copy(), sparse_hints={},
                                   scale=dict(self.similarity.record), source=source)


def with_point_map(dataset: Dataset, map_path: str | Path, poses: str | Path = "dataset",
                   scale: ScaleSpec | None = None, splat_radius: int = SPLAT_RADIUS) -> Dataset:
    """`dataset` with its sparse input projected from a point map (see the module docstring)."""
    if dataset.kind == "colmap":
        raise UsageError(f"--sparse-map: {dataset.root} is a COLMAP model; use --all-points to project all its points")
    if isinstance(splat_radius, bool) or not isinstance(splat_radius, int) or not 0 <= splat_radius <= 64:
        raise UsageError(f"--splat-radius: expected an integer number of pixels in 0..64, got {splat_radius!r}")
    if not str(map_path).strip():
        raise UsageError("--sparse-map: empty path; expected a PLY point cloud of world points")
    if not str(poses).strip():  # an unset shell variable: not the dataset's own poses in silence
        raise UsageError("--poses: empty path; expected the map's trajectory (TUM .txt, Open3D .log/.json, a COLMAP "
                         "model) or 'dataset'")
    map_path = Path(map_path)
    xyz = read_point_map(map_path)
    names, stamps = dataset.names, dataset.timestamps
    if str(poses) == "dataset":
        found = dataset.poses
        if not any(p is not None for p in found):
            raise UsageError(f"--sparse-map: {dataset.root} holds no camera poses; give the map's trajectory "
                             f"with --poses FILE")
        given = [None if p is None else np.asarray(p, np.float64) for p in found]
        source = f"{dataset.root} (its own poses)"
    else:
        idx = match_poses(names, stamps, poses)
        traj, _ = read_poses(poses)
        given = [traj.poses[i] if i >= 0 else None for i in idx]
        source = str(poses)
    loader = MapLoader(dataset._load, xyz, source, Similarity(), int(splat_radius))
    records = [MapRecord(n, r.scene, getattr(r, "timestamp", None), p, map_path, r)
               for n, r, p in zip(names, dataset._records, given, strict=True)]
    posed = [r.pose for r in records if r.pose is not None]
    tum = dataset.kind == "tum" if str(poses) == "dataset" else Path(poses).suffix.lower() == ".txt"
    _check_in_front(xyz, posed, map_path, source, tum)
    _check_near(xyz, posed, map_path, source)
    sim = _resolve(scale or ScaleSpec(), records, loader, dataset, source)
    check_scene_depth(_median_depth(xyz, posed), sim, str(map_path))
    loader.xyz = sim.points(xyz)
    loader.similarity = sim
    records = [dataclasses.replace(r, pose=None if r.pose is None else sim.pose(r.pose)) for r in records]
    spec = scale or ScaleSpec()
    inputs = [*dataset.meta.get("inputs", []), str(map_path), *([] if str(poses) == "dataset" else [str(poses)]),
              *([str(spec.trajectory)] if spec.trajectory else [])]
    meta = {**dataset.meta, "sparse_source": f"point map {map_path} ({len(xyz)} points), z-buffer splat "
            f"{int(splat_radius)} px", "trajectory": source, "scale": sim.record, "inputs": inputs}
    return Dataset(dataset.root, dataset.kind, records, loader, dataset.protocol, meta)


def _median_depth(xyz: np.ndarray, poses: list[np.ndarray], frames: int = 5) -> float:
    """Median z-depth (map units) of the map points in front of the first `frames` posed cameras that have any in
    front (0: none)."""
    z: list[np.ndarray] = []
    for p in poses:
        d = ((xyz - p[:3, 3]) @ p[:3, :3])[:, 2]
        if np.any(d > 0):
            z.append(d[d > 0])
        if len(z) == frames:
            break
    alld = np.concatenate(z) if z else np.zeros(0)
    return float(np.median(alld)) if alld.size else 0.0


def _sees_any(xyz: np.ndarray, pose: np.ndarray) -> bool:
    """Whether some point of `xyz` lies in front of the camera-to-world `pose` (a subsample first)."""
    stride = max(1, len(xyz) // 20_000)
    for pts in (xyz[::stride], xyz) if stride > 1 else (xyz,):  # all points only when the subsample sees none
        for k in range(0, len(pts), 1 << 18):
            if np.any(((pts[k:k + (1 << 18)] - pose[:3, 3]) @ pose[:3, 2]) > 0):
                return True
    return False


def _check_in_front(xyz: np.ndarray, poses: list[np.ndarray], map_path: Path, source: str, tum: bool = False) -> None:
    """A DataError when no map point lies in front of any posed camera: every frame would fail, each with the same
    reason (a trajectory in another frame or convention, world-to-camera poses, a map of another scene).

    `tum`: the poses were read from a TUM file; when its quaternions read w first (`qw qx qy qz`, as Eigen and
    many SLAM tools print them) put map points in front of every camera, the line says so (nothing is changed)."""
    if not poses or any(_sees_any(xyz, p) for p in poses):
        return
    hint = ""
    if tum:
        from depthkit.poses import read_w_first

        if all(_sees_any(xyz, read_w_first(p)) for p in poses):
            hint = ("; if its quaternions are written w first (qw qx qy qz), reorder them: read that way every camera "
                    "sees the map, and TUM's order is qx qy qz qw")
    raise DataError(f"{map_path}: none of its {len(xyz)} points lies in front of any of the {len(poses)} camera(s) "
                    f"posed by {source}: expected camera-to-world poses in the map's frame (is the trajectory "
                    f"world-to-camera, or of another map?){hint}")


#: Half the posed cameras farther from the map's centre than this many times its size: the trajectory is in
#: other units than the map (a SLAM map in metres, its poses in millimetres), and most frames would see a dot.
FAR_FROM_MAP = 10.0


def _check_near(xyz: np.ndarray, poses: list[np.ndarray], map_path: Path, source: str) -> None:
    """A DataError when the median posed camera lies more than `FAR_FROM_MAP` times the map's size (the diagonal of
    its 1st-99th percentile box) from the map's centre: every such frame would fail on its own, saying only that it
    sees no map point. A map seen from its own trajectory has its cameras among or near its points."""
    if not poses or len(xyz) < 2:
        return
    lo, hi = np.percentile(xyz, [1.0, 99.0], axis=0)
    size = float(np.linalg.norm(hi - lo))
    if not size > 0:
        return
    far = float(np.median([np.linalg.norm(p[:3, 3] - (lo + hi) / 2) for p in poses]))
    if far > FAR_FROM_MAP * size:
        raise DataError(f"{map_path}: the cameras posed by {source} are a median {far:.3g} from the map's centre, "
                        f"{far / size:.0f} times the map's size ({size:.3g}): expected a trajectory in the map's "
                        f"units and frame (are its positions in millimetres, or of another map?)")


def _resolve(spec: ScaleSpec, records: list[MapRecord], loader: MapLoader, dataset: Dataset, source: str) -> Similarity:
    if spec.mode == "model":
        return Similarity()
    if spec.mode == "given":
        return Similarity(float(spec.factor), record={"mode": "given", "factor": float(spec.factor)})  # type: ignore[arg-type]
    posed = [r for r in records if r.pose is not None]
    if spec.mode == "gt":
        model_d, gt_d = [], []
        for rec in posed:
            sample = loader.inner(rec.inner)
            model_d.append(loader.samples(sample, rec.pose))  # type: ignore[arg-type]
            gt_d.append(sample.gt)
        return scale_from_gt(model_d, gt_d, str(dataset.root))
    idx = match_poses([r.name for r in posed], [r.timestamp for r in posed], spec.trajectory)  # type: ignore[arg-type]
    traj, _ = read_poses(spec.trajectory)  # type: ignore[arg-type]
    ok = np.flatnonzero(idx >= 0)
    centres = np.array([posed[i].pose[:3, 3] for i in ok])  # type: ignore[index]
    metric = traj.poses[idx[ok], :3, 3]
    depth = float(np.median(np.linalg.norm(loader.xyz - np.median(centres, axis=0), axis=1))) if len(ok) else 0.0
    rotations = (np.array([posed[i].pose[:3, :3] for i in ok]), traj.poses[idx[ok], :3, :3])  # type: ignore[index]
    return fit_trajectory(centres, metric, depth, str(spec.trajectory), rotations)
