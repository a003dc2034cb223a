"""Camera poses from the completed frames themselves: RGB-D odometry, optionally a pose graph with loop closures.

Frame to frame (each new frame against the last frame that was tracked):
1. **Feature start** (OpenCV ORB, ratio-tested matches, `solvePnPRansac` on the
   previous frame's completed depth at its key points, refined by Levenberg–
   Marquardt): large rotations between fused frames (e.g. every 4th frame of a
   hand-held sequence, 20–35°) are beyond the basin of dense odometry alone.
2. **Dense refinement**: Open3D `t.pipelines.odometry.rgbd_odometry_multi_scale`
   with the hybrid (colour + depth) loss, started from step 1 (or, when step 1
   fails, from the last relative motion).
3. **Checks**: when both steps succeed but the dense result keeps fewer than
   `min_agreement` of the feature inliers (reprojection ≤ 3 px), the dense solver
   left the basin and the feature pose is kept. When neither step succeeds
   (fewer than `min_inliers` inliers and dense fitness below `min_fitness`, or
   an Open3D error), the frame is **not tracked**: the caller skips it and logs
   the reason; the next frame is tracked against the last good one. Before that,
   up to `relocalise` recent frames are tried instead of the last one.
4. **Metric anchors**: the frame's sparse samples (sensor depths) moved into the
   other frame must land on its completed surface: a median gap above
   `max_anchor_error` (15 % of their depth) rejects the registration. The gap's
   floor is the completion's own error (2–7 % on an NYU office), so this catches
   gross failures only.

The depth is metric because the completion is anchored by the sparse samples
(it passes through them): the trajectory has metric scale, unlike monocular
odometry. Key points that coincide with a sample (the `keypoints` sampler's
pattern) get exact depths.

Pose graph (`loop_closure=True`, the default; measured against frame-to-frame in
benchmarks/fusion.py): every `keyframe_every`-th tracked frame is a
key frame; each new key frame is matched (step 1 + 2) against the earlier key
frames whose view direction differs by at most `loop_max_angle_deg`. Accepted
matches become uncertain loop-closure edges; odometry edges link consecutive
tracked frames. Open3D's `global_optimization` (Levenberg–Marquardt, line
process pruning of wrong loops) then adjusts every pose.
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from depthkit.camera import Intrinsics
from depthkit.poses import invert


@dataclass(frozen=True)
class OdometrySettings:
    """Thresholds of the tracker (see the module docstring); depths in metres, angles in degrees.

    `depth_max` is the tracker's own range, wider than fusion's default 3 m: rooms seen from
    their middle (NYU offices: median depth 4 m) leave too few pixels within 3 m to register.
    """

    depth_max: float = 6.0
    features: bool = True
    dense: bool = True
    n_features: int = 3000
    min_inliers: int = 25
    min_fitness: float = 0.1
    min_agreement: float = 0.6
    reprojection_px: float = 3.0
    loop_closure: bool = True
    keyframe_every: int = 1
    loop_max_angle_deg: float = 45.0
    loop_min_inliers: int = 40
    relocalise: int = 8
    max_anchor_error: float = 0.15
    min_anchors: int = 10
    loop_candidates: int = 6

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def rotation_angle_deg(t: np.ndarray) -> float:
    """Rotation angle (degrees) of a 4×4 or 3×3 transform."""
    r = np.asarray(t)[:3, :3]
    return math.degrees(math.acos(float(np.clip((np.trace(r) - 1) / 2, -1.0, 1.0))))


@dataclass
class TrackedFrame:
    """What the tracker keeps of a frame: images, features and its pose."""

    name: str
    rgb: np.ndarray
    depth: np.ndarray
    keypoints: np.ndarray  # N×2 float pixel coordinates
    descriptors: np.ndarray | None
    pose: np.ndarray
    index: int = 0
    kp_depth: np.ndarray | None = None  # N depths (metres) at the key points, 0 = none
    anchors: np.ndarray | None = None  # M×3 camera points of the sparse samples (metric, from the sensor)

    def __post_init__(self) -> None:
        if self.kp_depth is None and self.depth is not None:
            h, w = self.depth.shape
            u = np.clip(np.round(self.keypoints[:, 0]).astype(int), 0, w - 1)
            v = np.clip(np.round(self.keypoints[:, 1]).astype(int), 0, h - 1)
            self.kp_depth = self.depth[v, u].astype(np.float32)

    def drop_images(self) -> None:
        """Forget the images (key points, descriptors and their depths stay for loop closures)."""
        self.rgb = self.depth = None  # type: ignore[assignment]


@dataclass
class StepResult:
    """One registration of a source frame against a target frame (`transform` maps source to target camera)."""

    ok: bool
    transform: np.ndarray
    method: str = ""
    inliers: int = 0
    fitness: float = 0.0
    reason: str = ""
    info: np.ndarray | None = None


@dataclass
class Edge:
    source: int
    target: int
    transform: np.ndarray
    info: np.ndarray
    uncertain: bool


class RGBDOdometry:
    """Tracks completed RGB-D frames in order; `track()` gives each frame's camera-to-world pose or a failure."""

    def __init__(self, intrinsics: Intrinsics, settings: OdometrySettings | None = None):
        import cv2

        self.settings = settings or OdometrySettings()
        self.intrinsics = intrinsics
        self.k = intrinsics.matrix
        # OpenCV's stubs list only ORB.create; the module function exists as well
        self._orb = cv2.ORB_create(self.settings.n_features)  # type: ignore[attr-defined]
        self.last: TrackedFrame | None = None
        self.velocity = np.eye(4)
        self.frames: list[TrackedFrame] = []     # tracked frames (for the pose graph: key frames only keep images)
        self.edges: list[Edge] = []
        self.keyframes: list[int] = []
        self.log: list[dict[str, Any]] = []

    # -- features --------------------------------------------------------------------------------
    def _features(self, rgb: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
        import cv2

        grey = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY)
        kps, desc = self._orb.detectAndCompute(grey, None)
        pts = np.array([k.pt for k in kps], dtype=np.float64).reshape(-1, 2)
        return pts, desc

    def _pnp(self, src: TrackedFrame, dst: TrackedFrame) -> StepResult:
        """Source-to-target transform from 3-D points of `src` (its depth) seen at 2-D key points of `dst`."""
        import cv2

        s = self.settings
        if src.descriptors is None or dst.descriptors is None or len(src.keypoints) < 8 or len(dst.keypoints) < 8:
            return StepResult(False, np.eye(4), "features", reason="too few key points")
        pairs = cv2.BFMatcher(cv2.NORM_HAMMING).knnMatch(src.descriptors, dst.descriptors, k=2)
        good = [p[0] for p in pairs if len(p) == 2 and p[0].distance < 0.8 * p[1].distance]
        if len(good) < s.min_inliers:
            return StepResult(False, np.eye(4), "features", reason=f"{len(good)} feature matches (< {s.min_inliers})")
        p_src = src.keypoints[[m.queryIdx for m in good]]
        p_dst = dst.keypoints[[m.trainIdx for m in good]]
        assert src.kp_depth is not None  # dropped only together with the descriptors (checked above)
        z = src.kp_depth[[m.queryIdx for m in good]].astype(np.float64)
        ok = (z > 0) & (z <= s.depth_max)
        if ok.sum() < s.min_inliers:
            return StepResult(False, np.eye(4), "features",
                              reason=f"{int(ok.sum())} matches with depth (< {s.min_inliers})")
        k = self.k
        pts3 = np.stack([(p_src[ok, 0] - k[0, 2]) / k[0, 0] * z[ok], (p_src[ok, 1] - k[1, 2]) / k[1, 1] * z[ok], z[ok]],
                        1)
        pts2 = p_dst[ok]
        found, rvec, tvec, inl = cv2.solvePnPRansac(pts3, pts2, k, None, iterationsCount=500,
                                                    reprojectionError=s.reprojection_px, confidence=0.999,
                                                    flags=cv2.SOLVEPNP_EPNP)
        n_inl = 0 if inl is None else len(inl)
        if not found or n_inl < s.min_inliers:
            return StepResult(False, np.eye(4), "features", n_inl, reason=f"{n_inl} PnP inliers (< {s.min_inliers})")
        idx = inl[:, 0].astype(np.intp)  # OpenCV returns int32 indices; its stubs allow floats
        rvec, tvec = cv2.solvePnPRefineLM(pts3[idx], pts2[idx], k, None, rvec, tvec)
        t = np.eye(4)
        t[:3, :3] = cv2.Rodrigues(rvec)[0]
        t[:3, 3] = tvec.ravel()
        self._pnp_points = (pts3[idx], pts2[idx])  # for the agreement check of the dense result
        return StepResult(True, t, "features", n_inl)

    def _agreement(self, t: np.ndarray) -> float:
        """Share of the last PnP inliers that transform `t` reprojects within `reprojection_px`."""
        pts3, pts2 = self._pnp_points
        p = pts3 @ t[:3, :3].T + t[:3, 3]
        with np.errstate(divide="ignore", invalid="ignore"):
            uv = p[:, :2] / p[:, 2:3] * [self.k[0, 0], self.k[1, 1]] + [self.k[0, 2], self.k[1, 2]]
        err = np.linalg.norm(uv - pts2, axis=1)
        return float(np.mean((p[:, 2] > 0) & (err <= self.settings.reprojection_px)))

    # -- dense -------------------------------------------------------------------------------------
    def _rgbd(self, f: TrackedFrame):
        import open3d as o3d
        import open3d.core as o3c

        colour = o3d.t.geometry.Image(o3c.Tensor(np.ascontiguousarray(f.rgb, dtype=np.float32) / 255.0))
        depth = o3d.t.geometry.Image(o3c.Tensor(np.ascontiguousarray(f.depth, dtype=np.float32)))
        return o3d.t.geometry.RGBDImage(colour, depth)

    def _dense(self, src: TrackedFrame, dst: TrackedFrame, init: np.ndarray) -> StepResult:
        import open3d as o3d
        import open3d.core as o3c

        odo = o3d.t.pipelines.odometry
        s = self.settings
        k = o3c.Tensor(self.k)
        criteria = [odo.OdometryConvergenceCriteria(n) for n in (20, 10, 5)]
        try:
            res = odo.rgbd_odometry_multi_scale(self._rgbd(src), self._rgbd(dst), k, o3c.Tensor(init), 1.0,
                                                float(s.depth_max), criteria, odo.Method.Hybrid)
        except RuntimeError as err:
            import re

            msg = re.sub(r"\x1b\[[0-9;]*m", "", str(err))
            msg = re.split(r"\.(?:cpp|h):\d+: ", msg)[-1].strip().rstrip(".") or "Open3D error"
            return StepResult(False, init, "dense", reason=f"dense odometry: {msg[:80]}")
        t = res.transformation.numpy().astype(np.float64)
        fitness = float(res.fitness)
        if not np.all(np.isfinite(t)):
            return StepResult(False, init, "dense", fitness=fitness, reason="dense odometry gave a non-finite pose")
        return StepResult(fitness >= s.min_fitness, t, "dense", fitness=fitness,
                          reason="" if fitness >= s.min_fitness else f"dense fitness {fitness:.3f} (< {s.min_fitness})")

    def _information(self, src: TrackedFrame, dst: TrackedFrame, t: np.ndarray) -> np.ndarray:
        import open3d as o3d
        import open3d.core as o3c

        if src.depth is None or dst.depth is None:  # features only: point-to-point information of the PnP inliers
            pts = self._pnp_points[0] @ t[:3, :3].T + t[:3, 3]
            info = np.zeros((6, 6))
            for x, y, z in pts:
                j = np.array([[0.0, z, -y, 1, 0, 0], [-z, 0.0, x, 0, 1, 0], [y, -x, 0.0, 0, 0, 1]])
                info += j.T @ j
            return info

        try:
            info = o3d.t.pipelines.odometry.compute_odometry_information_matrix(
                o3d.t.geometry.Image(o3c.Tensor(np.ascontiguousarray(src.depth, dtype=np.float32))),
                o3d.t.geometry.Image(o3c.Tensor(np.ascontiguousarray(dst.depth, dtype=np.float32))),
                o3c.Tensor(self.k), o3c.Tensor(t), 0.07, 1.0, float(self.settings.depth_max)).numpy()
        except RuntimeError:
            info = np.eye(6)
        return np.asarray(info, dtype=np.float64)

    def register(self, src: TrackedFrame, dst: TrackedFrame, guess: np.ndarray,
                 require_features: bool = False) -> StepResult:
        """Source-to-target transform of two frames (feature start, dense refinement, agreement check)."""
        s = self.settings
        feat = self._pnp(src, dst) if s.features else StepResult(False, guess, "features", reason="features off")
        if require_features and not feat.ok:
            return feat
        init = feat.transform if feat.ok else guess
        if not s.dense or src.rgb is None or dst.rgb is None:
            return feat
        dense = self._dense(src, dst, init)
        if feat.ok and dense.ok:
            agree = self._agreement(dense.transform)
            if agree >= s.min_agreement:
                dense.method, dense.inliers = "features+dense", feat.inliers
                return dense
            feat.reason = f"dense result kept {agree:.2f} of the feature inliers: feature pose used"
            feat.fitness = dense.fitness
            return feat
        if dense.ok:
            return dense
        if feat.ok:
            feat.fitness = dense.fitness
            return feat
        return StepResult(False, init, "none", feat.inliers, dense.fitness, f"{feat.reason}; {dense.reason}")

    # -- tracking ------------------------------------------------------------------------------------
    def track(self, name: str, rgb: np.ndarray, depth: np.ndarray,
              sparse: np.ndarray | None = None) -> tuple[np.ndarray | None, dict[str, Any]]:
        """Camera-to-world pose of the next frame (the first is the identity), or (None, info) when tracking failed.

        `sparse` (H×W metres, 0 = none): the frame's samples, used as metric anchors to reject a
        registration that moves them away from the other frame's surface.
        """
        from depthkit.camera import backproject

        depth = np.where((depth > 0) & (depth <= self.settings.depth_max), depth, 0.0).astype(np.float32)
        kps, desc = self._features(rgb) if self.settings.features else (np.zeros((0, 2)), None)
        cur = TrackedFrame(name, rgb, depth, kps, desc, np.eye(4), len(self.frames))
        if sparse is not None:
            v, u = np.nonzero((sparse > 0) & (sparse <= self.settings.depth_max))
            cur.anchors = backproject(sparse[v, u], self.intrinsics, u, v)
        if self.last is None:
            self._accept(cur, None)
            info: dict[str, Any] = {"frame": name, "status": "tracked", "method": "first frame"}
            self.log.append(info)
            return cur.pose.copy(), info
        step = self._check_anchors(cur, self.last, self.register(cur, self.last, self.velocity))
        target = self.last
        if not step.ok:
            target, step = self._relocalise(cur, step)
        info = {"frame": name, "against": target.name, "method": step.method, "inliers": step.inliers,
                "fitness": round(step.fitness, 4)}
        if not step.ok:
            info.update(status="failed", reason=step.reason)
            self.log.append(info)
            return None, info
        if target is not self.last:
            info["relocalised"] = True
        cur.pose = target.pose @ step.transform
        if step.reason:
            info["note"] = step.reason
        self.velocity = step.transform if target is self.last else np.eye(4)
        self._accept(cur, step, target)
        info.update(status="tracked", rotation_deg=round(rotation_angle_deg(step.transform), 3),
                    translation_m=round(float(np.linalg.norm(step.transform[:3, 3])), 4))
        self.log.append(info)
        return cur.pose.copy(), info

    def _relocalise(self, cur: TrackedFrame, failed: StepResult) -> tuple[TrackedFrame, StepResult]:
        """After a failure against the last frame: features against up to `relocalise` earlier frames, newest first."""
        assert self.last is not None  # relocalising follows a failure against the last frame
        kept = [f for f in self.frames[-self.settings.relocalise - 1:-1] if f.descriptors is not None]
        for old in reversed(kept):
            step = self._check_anchors(cur, old, self.register(cur, old, invert(old.pose) @ self.last.pose))
            if step.ok and step.inliers >= self.settings.min_inliers:
                return old, step
        return self.last, failed

    def anchor_error(self, cur: TrackedFrame, target: TrackedFrame, t: np.ndarray) -> tuple[float, int]:
        """Median relative depth gap |z − d| / z between `cur`'s samples moved by `t` into `target` (depth z)
        and `target`'s completed depth d there, and the number of samples compared.

        Its floor is the completion error of `target` away from its own samples (measured on an NYU
        office scene: 2–7 % with the reference poses), so only gross failures stand out.
        """
        if cur.anchors is None or target.depth is None or len(cur.anchors) == 0:
            return 0.0, 0
        from depthkit.camera import project

        p = cur.anchors @ t[:3, :3].T + t[:3, 3]
        u, v, z = project(p, self.intrinsics)
        h, w = target.depth.shape
        with np.errstate(invalid="ignore"):
            ui, vi = np.round(u), np.round(v)
            ok = (z > 0) & (ui >= 0) & (ui < w) & (vi >= 0) & (vi < h)
        d = target.depth[vi[ok].astype(int), ui[ok].astype(int)]
        gap = (np.abs(d - z[ok]) / z[ok])[d > 0]
        return (float(np.median(gap)) if gap.size else 0.0), int(gap.size)

    def _check_anchors(self, cur: TrackedFrame, target: TrackedFrame, step: StepResult) -> StepResult:
        """Turn a registration the sparse samples contradict into a failure (with the reason)."""
        if not step.ok:
            return step
        err, n = self.anchor_error(cur, target, step.transform)
        if n >= self.settings.min_anchors and err > self.settings.max_anchor_error:
            return StepResult(False, step.transform, step.method, step.inliers, step.fitness,
                              f"registered, but its {n} sparse samples lie a median {err * 100:.1f} % of their depth "
                              f"off frame {target.name}'s surface (> {self.settings.max_anchor_error * 100:.0f} %)")
        return step

    def _accept(self, cur: TrackedFrame, step: StepResult | None, target: TrackedFrame | None = None) -> None:
        s = self.settings
        self.frames.append(cur)
        if step is not None and target is not None and s.loop_closure:
            self.edges.append(Edge(cur.index, target.index, step.transform,
                                   self._information(cur, target, step.transform), False))
        if s.loop_closure and (len(self.frames) - 1) % max(1, s.keyframe_every) == 0:
            self._close_loops(cur, target)
            self.keyframes.append(cur.index)
        # images are kept for the relocalisation window only; key frames keep their features (memory stays bounded)
        old = len(self.frames) - 2 - s.relocalise
        if old >= 0:
            f = self.frames[old]
            f.drop_images()
            if f.index not in self.keyframes:
                f.descriptors = f.keypoints = f.kp_depth = None  # type: ignore[assignment]
        self.last = cur

    def _close_loops(self, cur: TrackedFrame, target: TrackedFrame | None) -> None:
        """Loop edges from `cur` to up to `loop_candidates` earlier key frames seen from a similar direction."""
        s = self.settings
        cands = []
        for j in self.keyframes:
            old = self.frames[j]
            if old is target or old.descriptors is None:
                continue
            guess = invert(old.pose) @ cur.pose  # cur -> old from the current estimate
            angle = rotation_angle_deg(guess)
            if angle <= s.loop_max_angle_deg:
                cands.append((angle, j, guess))
        for _, j, guess in sorted(cands, key=lambda c: c[0])[: s.loop_candidates]:
            old = self.frames[j]
            step = self.register(cur, old, guess, require_features=True)
            if step.ok and step.inliers >= s.loop_min_inliers:
                self.edges.append(Edge(cur.index, old.index, step.transform,
                                       self._information(cur, old, step.transform), True))

    # -- pose graph ----------------------------------------------------------------------------------
    def optimise(self) -> np.ndarray:
        """Poses of every tracked frame after pose-graph optimisation (N×4×4); unchanged without loop edges."""
        import open3d as o3d

        poses = np.array([f.pose for f in self.frames])
        if not any(e.uncertain for e in self.edges):
            return poses
        reg = o3d.pipelines.registration
        graph = reg.PoseGraph()
        for p in poses:
            graph.nodes.append(reg.PoseGraphNode(p))
        for e in self.edges:
            graph.edges.append(reg.PoseGraphEdge(e.source, e.target, e.transform, e.info, e.uncertain))
        option = reg.GlobalOptimizationOption(max_correspondence_distance=0.07, edge_prune_threshold=0.25,
                                              preference_loop_closure=0.1, reference_node=0)
        with o3d.utility.VerbosityContextManager(o3d.utility.VerbosityLevel.Error):
            reg.global_optimization(graph, reg.GlobalOptimizationLevenbergMarquardt(),
                                    reg.GlobalOptimizationConvergenceCriteria(), option)
        return np.array([np.asarray(n.pose) for n in graph.nodes])

    def summary(self) -> dict[str, Any]:
        return {"settings": self.settings.to_dict(), "tracked": len(self.frames),
                "failed": sum(1 for r in self.log if r.get("status") == "failed"),
                "keyframes": len(self.keyframes), "loop_edges": sum(1 for e in self.edges if e.uncertain)}
