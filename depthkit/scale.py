"""The scale of a sparse model (SfM or SLAM): model units, a given factor, ground truth, or a metric trajectory.

An SfM model has no metric scale. `ScaleSpec` says how to get one, `resolve_scale` turns it into
a `Similarity` (world_out = s·R·world_model + t) and the record that `summary.json` and every
frame's metrics carry under `scale`:

- `model`: model units, s = 1 (the default); record `{"mode": "model", "factor": 1.0}`.
- `given` (`--scale S`): s = S; record `{"mode": "given", "factor": S}`.
- `gt` (`--scale-from gt`): s = the median over every sample of every frame of ground truth /
  model depth (for evaluation: it needs the ground truth); record adds `points`, `frames` and
  `spread` (the ratios' interquartile range / median).
- `poses` (`--scale-from poses FILE`): the Sim(3) (Umeyama) fit of the model's camera centres to
  a metric trajectory (a COLMAP model's by image name, else by time stamp, else in order); R and t
  also move the model into the trajectory's world; record adds `trajectory`, `matched`,
  `residual_m`, `metric_spread_m`, `baseline_ratio`, `conditioning` and `rotation` (what set R:
  the centres, or, when they lie on a line, the cameras' orientations).

A Sim(3) fit of camera centres is ill-conditioned when the cameras barely move compared with
the scene (a camera that mostly rotates, as TUM `rpy`): the centres' spread is then of the
order of their noise and the scale is a guess. `conditioning` says "ill-conditioned" (and a
warning line says why) when the model's centres spread less than `MIN_BASELINE_RATIO` of the
median scene depth or the fit leaves a residual over `MAX_RESIDUAL_RATIO` of the metric spread.
"""
from __future__ import annotations

import logging
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from depthkit.errors import DataError, UsageError

log = logging.getLogger("depthkit")

SCALE_MODES = ("model", "given", "gt", "poses")
#: Camera-centre spread (RMS about the mean) below this share of the median scene depth: ill-conditioned.
MIN_BASELINE_RATIO = 0.05
#: Sim(3) residual (RMS) above this share of the metric centres' spread: ill-conditioned.
MAX_RESIDUAL_RATIO = 0.25


@dataclass(frozen=True)
class ScaleSpec:
    """How to scale a model: `mode` one of `SCALE_MODES`, `factor` for "given", `trajectory` for "poses"."""

    mode: str = "model"
    factor: float | None = None
    trajectory: str | None = None

    @classmethod
    def parse(cls, scale: float | None = None, scale_from: Sequence[str] | str | None = None) -> ScaleSpec:
        """From `--scale S` and `--scale-from gt | poses FILE`; one-line UsageErrors for bad values."""
        if isinstance(scale_from, str):
            scale_from = scale_from.split(None, 1) if scale_from.strip() else None
        if scale is not None and scale_from:
            raise UsageError("--scale and --scale-from: give one of them, not both")
        if scale is not None:
            if isinstance(scale, bool) or not isinstance(scale, (int, float)) or not math.isfinite(scale) or scale <= 0:
                raise UsageError(f"--scale: expected a positive number (metres per model unit), got {scale!r}")
            return cls("given", float(scale))
        if not scale_from:
            return cls()
        head, *rest = list(scale_from)
        if head == "gt" and not rest:
            return cls("gt")
        if head == "poses" and len(rest) == 1 and str(rest[0]).strip():
            return cls("poses", trajectory=str(rest[0]))
        raise UsageError(f"--scale-from: expected 'gt' or 'poses FILE', got {' '.join(scale_from)!r}")


@dataclass
class Similarity:
    """world_out = s·R·world_in + t; `record` describes where it came from (JSON data)."""

    s: float = 1.0
    r: np.ndarray = field(default_factory=lambda: np.eye(3))
    t: np.ndarray = field(default_factory=lambda: np.zeros(3))
    record: dict[str, Any] = field(default_factory=lambda: {"mode": "model", "factor": 1.0})

    def points(self, xyz: np.ndarray) -> np.ndarray:
        """N×3 points moved by the similarity."""
        return self.s * (np.asarray(xyz, dtype=np.float64) @ self.r.T) + self.t

    def pose(self, cam_to_world: np.ndarray) -> np.ndarray:
        """A camera-to-world 4×4 pose in the output world (rotation R·Rc, centre s·R·c + t)."""
        p = np.asarray(cam_to_world, dtype=np.float64)
        out = np.eye(4)
        out[:3, :3] = self.r @ p[:3, :3]
        out[:3, 3] = self.s * (self.r @ p[:3, 3]) + self.t
        return out


def align_similarity(source: np.ndarray, target: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
    """(s, R, t) minimising Σ‖s·R·source_i + t − target_i‖² (Umeyama 1991); N×3 inputs, N ≥ 3.

    >>> a = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]])
    >>> s, r, t = align_similarity(a, 2 * a + 1)
    >>> round(s, 9), np.allclose(r, np.eye(3)), np.allclose(t, 1)
    (2.0, True, True)
    """
    src = np.asarray(source, dtype=np.float64)
    dst = np.asarray(target, dtype=np.float64)
    ms, md = src.mean(axis=0), dst.mean(axis=0)
    a, b = src - ms, dst - md
    var = float((a ** 2).sum()) / len(src)
    if var <= 0:
        raise DataError("scale: the model's camera centres all coincide; a Sim(3) fit is impossible")
    u, d, vt = np.linalg.svd(b.T @ a / len(src))
    sign = np.eye(3)
    if np.linalg.det(u) * np.linalg.det(vt) < 0:
        sign[2, 2] = -1.0
    r = u @ sign @ vt
    s = float(np.trace(np.diag(d) @ sign)) / var
    return s, r, md - s * r @ ms


#: Camera centres whose second principal spread is below this share of their first lie on a line (a camera driven
#: straight): their Sim(3) leaves the roll about that line undetermined, so the cameras' orientations settle it.
COLLINEAR_RATIO = 0.02


def _line_rotation(a: np.ndarray, b: np.ndarray, model_rot: np.ndarray, metric_rot: np.ndarray) -> np.ndarray:
    """The rotation R of centred collinear centres `a` onto `b` (N×3): the mean of the orientations' metric·modelᵀ
    (chordal), turned the least so that it maps the model's line direction onto the metric one."""
    m = np.einsum("nij,nkj->ik", metric_rot, model_rot)  # Σ R_metric R_modelᵀ
    u, _, vt = np.linalg.svd(m)
    r = u @ np.diag([1.0, 1.0, np.sign(np.linalg.det(u @ vt)) or 1.0]) @ vt
    da = np.linalg.svd(a, full_matrices=False)[2][0]
    db = b.T @ (a @ da)  # the metric direction, signed as the model's
    norm = float(np.linalg.norm(db))
    if norm <= 0:
        return r
    x, y = r @ da, db / norm
    axis, c = np.cross(x, y), float(np.clip(x @ y, -1.0, 1.0))
    sn = float(np.linalg.norm(axis))
    if sn < 1e-12:
        if c > 0:
            return r
        axis = np.cross(x, [1.0, 0.0, 0.0] if abs(x[0]) < 0.9 else [0.0, 1.0, 0.0])
        sn = float(np.linalg.norm(axis))
    k = axis / sn
    kx = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    turn = np.eye(3) + sn * kx + (1.0 - c) * kx @ kx  # Rodrigues: x onto y
    return turn @ r


def fit_trajectory(centres: np.ndarray, metric: np.ndarray, scene_depth: float, source: str,
                   rotations: tuple[np.ndarray, np.ndarray] | None = None) -> Similarity:
    """The Sim(3) of model camera centres (N×3) onto metric ones, with its conditioning (see the module docstring).

    `rotations` (model, metric camera-to-world rotations, N×3×3 each) settle the roll about the line when the centres
    lie on one (`COLLINEAR_RATIO`); the record's `rotation` says which was used.
    """
    if len(centres) < 3:
        raise DataError(f"--scale-from poses: {source} matches only {len(centres)} of the model's cameras; "
                        f"a Sim(3) fit needs at least 3")
    centres, metric = np.asarray(centres, np.float64), np.asarray(metric, np.float64)
    a = centres - centres.mean(axis=0)
    sv = np.linalg.svd(a, compute_uv=False)
    if not sv[0] > 1e-12 * max(1.0, float(np.max(np.abs(centres)))):
        raise DataError(f"--scale-from poses: the model's camera centres at the {len(centres)} frames matched to "
                        f"{source} all coincide (the model's trajectory does not move), so a Sim(3) fit gives no "
                        f"scale; use --scale S or --scale-from gt")
    collinear = sv[1] < COLLINEAR_RATIO * sv[0]
    how = "camera centres"
    if collinear and rotations is not None:
        r = _line_rotation(a, metric - metric.mean(axis=0), np.asarray(rotations[0], np.float64),
                           np.asarray(rotations[1], np.float64))
        s = float(np.sum((a @ r.T) * (metric - metric.mean(axis=0)))) / float(np.sum(a ** 2))
        t = metric.mean(axis=0) - s * r @ centres.mean(axis=0)
        how = "camera orientations (the centres lie on a line)"
    else:
        s, r, t = align_similarity(centres, metric)
        if collinear:
            how = "camera centres (on a line: the roll about it is undetermined)"
    moved = s * centres @ r.T + t
    residual = float(np.sqrt(np.mean(np.sum((moved - metric) ** 2, axis=1))))
    spread_metric = float(np.sqrt(np.mean(np.sum((metric - metric.mean(axis=0)) ** 2, axis=1))))
    if not (math.isfinite(s) and s > 0) or spread_metric <= 1e-9:
        raise DataError(f"--scale-from poses: {source}: its positions at the {len(centres)} matched cameras all "
                        f"coincide (spread {spread_metric:.3g} m), so a Sim(3) fit gives no scale; use a trajectory "
                        f"that moves, or --scale S")
    spread_model = float(np.sqrt(np.mean(np.sum((centres - centres.mean(axis=0)) ** 2, axis=1))))
    baseline = spread_model / scene_depth if scene_depth > 0 else 0.0
    why = []
    if baseline < MIN_BASELINE_RATIO:
        why.append(f"the cameras' centres spread {baseline * 100:.1f} % of the median scene depth "
                   f"(< {MIN_BASELINE_RATIO * 100:.0f} %: the camera mostly rotates)")
    if spread_metric > 0 and residual > MAX_RESIDUAL_RATIO * spread_metric:
        why.append(f"the fit leaves {residual * 100:.1f} cm RMS against a {spread_metric * 100:.1f} cm spread")
    conditioning = "ill-conditioned: " + "; ".join(why) if why else "ok"
    if why:
        log.warning("--scale-from poses: the Sim(3) fit to %s is ill-conditioned (scale %.4g): %s; prefer "
                    "--scale-from gt or --scale", source, s, "; ".join(why))
    record = {"mode": "poses", "factor": s, "trajectory": source, "matched": int(len(centres)),
              "residual_m": residual, "metric_spread_m": spread_metric, "baseline_ratio": baseline,
              "conditioning": conditioning, "rotation": how}
    return Similarity(s, r, t, record)


#: The median sample depth (metres) a scale may give: a scene nearer than a millimetre or farther than
#: `depthkit.io.images.DEFAULT_MAX_DEPTH` is a wrong unit or scale, not a scene.
MIN_SCENE_DEPTH = 1e-3


def check_scene_depth(median_model_depth: float, sim: Similarity, source: str) -> None:
    """A one-line error when the samples' median depth `median_model_depth` (model units) times the scale is not a
    scene: a UsageError for a given `--scale`, else a DataError (the scale came from the data)."""
    from depthkit.io.images import DEFAULT_MAX_DEPTH

    depth = float(median_model_depth) * sim.s
    if not (math.isfinite(median_model_depth) and median_model_depth > 0) or (
            MIN_SCENE_DEPTH <= depth <= DEFAULT_MAX_DEPTH):
        return
    mode = str(sim.record.get("mode"))
    how = {"model": "in model units (no --scale)", "given": f"at --scale {sim.s:g}",
           "gt": f"at the scale {sim.s:.4g} of --scale-from gt",
           "poses": f"at the scale {sim.s:.4g} fitted to {sim.record.get('trajectory')}"}.get(mode, "")
    text = (f"{source}: the samples' median depth is {depth:.3g} m {how} ({median_model_depth:.4g} model units); "
            f"expected a scene between {MIN_SCENE_DEPTH * 1000:g} mm and {DEFAULT_MAX_DEPTH:g} m: check the scale")
    raise (UsageError if mode == "given" else DataError)(f"--scale: {text}" if mode == "given" else text)


def match_poses(names: Sequence[str], stamps: Sequence[float | None], trajectory_path: str | Path,
                one_each: str | None = None) -> np.ndarray:
    """For each frame the index of its pose in the trajectory (−1: none): by name, time stamp, else in order.

    A COLMAP model's poses are matched by frame name (image name without suffix). Time stamps
    are used when every frame and the trajectory have them (≤ 20 ms, TUM's rule); otherwise
    frame i takes pose i. No frame matched is a DataError naming the file. `one_each` (what the frames are, for
    the message): in order, the trajectory must hold exactly one pose per frame, else a DataError; a trajectory of
    a whole TUM sequence (2000 poses) matched in order to a photo model's 6 images took its first 6 poses, and
    `--scale-from poses` scaled the model by them without a word beyond "ill-conditioned".
    """
    from depthkit.poses import match_stamps

    traj, traj_names = read_poses(trajectory_path)
    if traj_names is not None:
        where = {n: i for i, n in enumerate(traj_names)}
        idx = np.array([where.get(n, -1) for n in names], dtype=np.int64)
        how = "by image name"
    elif traj.timestamps is not None and stamps and all(t is not None for t in stamps):
        idx = match_stamps([float(t) for t in stamps], traj)[0]  # type: ignore[arg-type]
        how = "by time stamp (within 20 ms)"
    else:
        idx = np.where(np.arange(len(names)) < len(traj), np.arange(len(names)), -1)
        how = "in order"
        if one_each is not None and len(traj) != len(names):
            why = "the frames have no time stamps" if traj.timestamps is not None else "it has no time stamps"
            raise DataError(f"{trajectory_path}: {len(traj)} pose(s), matched in order ({why}): expected one per "
                            f"{one_each} ({len(names)}, {names[0]}..{names[-1]}), or a COLMAP model of them")
    if not np.any(idx >= 0):
        raise DataError(f"{trajectory_path}: the trajectory matches no frame {how} "
                        f"(frames {names[0]}..{names[-1]}, {len(traj)} poses)")
    return idx


def read_poses(path: str | Path) -> tuple[Any, list[str] | None]:
    """(`depthkit.poses.Trajectory`, frame names or None) of a trajectory file or a COLMAP model folder.

    A COLMAP model gives its registered images' camera-to-world poses with their frame names.
    """
    from depthkit.poses import read_trajectory

    p = Path(path)
    if not p.exists():
        raise DataError(f"{p}: trajectory file not found")
    if p.is_dir():
        from depthkit.colmap_model import model_folder
        from depthkit.poses import Trajectory, invert

        folder = model_folder(p)
        if folder is None:
            raise DataError(f"{p}: a folder given as a trajectory must be a COLMAP model (cameras, images, points3D)")
        from depthkit.colmap_model import read_model
        from depthkit.datasets.colmap import frame_name

        model = read_model(folder)
        reg = sorted(((im.name, im.cam_from_world) for im in model.images if im.cam_from_world is not None),
                     key=lambda pair: pair[0])
        if not reg:
            raise DataError(f"{folder}: the COLMAP model has no registered image")
        traj = Trajectory(np.array([invert(w2c) for _, w2c in reg]), None, str(folder))
        return traj, [frame_name(name) for name, _ in reg]
    return read_trajectory(p), None


def scale_from_gt(model_depths: Sequence[np.ndarray], gt_depths: Sequence[np.ndarray], source: str) -> Similarity:
    """s = median(gt / model depth) over every sample with ground truth (> 0) of every frame."""
    ratios = []
    frames = 0
    for d, g in zip(model_depths, gt_depths, strict=True):
        ok = (np.asarray(g) > 0) & (np.asarray(d) > 0)
        if np.any(ok):
            frames += 1
            ratios.append(np.asarray(g, np.float64)[ok] / np.asarray(d, np.float64)[ok])
    if not ratios:
        raise UsageError(f"--scale-from gt: {source} has no ground-truth depth at any sample "
                         f"(expected a depth/ folder or --gt); use --scale S or --scale-from poses FILE")
    r = np.concatenate(ratios)
    med = float(np.median(r))
    q1, q3 = np.percentile(r, [25, 75])
    return Similarity(med, record={"mode": "gt", "factor": med, "points": int(r.size), "frames": frames,
                                   "spread": float((q3 - q1) / med)})
