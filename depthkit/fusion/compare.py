"""Compare two reconstructions: precision, recall and F-score at distance thresholds.

Points are drawn area-uniformly from each mesh's triangles (seeded numpy, so
the result repeats), and each point's distance is measured to the other
*surface* (Open3D `RaycastingScene.compute_distance`, exact point-to-triangle),
not to the other mesh's sample points: point-to-point distances add the
sampling spacing to every error and depend on the point count.

precision(τ) = share of the reconstruction's points within τ of the reference;
recall(τ) = share of the reference's points within τ of the reconstruction;
F = 2PR / (P + R) (Knapitsch et al., Tanks and Temples).
"""
from __future__ import annotations

from collections.abc import Sequence

import numpy as np

#: Default thresholds (metres) and sample count.
THRESHOLDS: tuple[float, ...] = (0.05, 0.10)
N_POINTS = 200_000


def sample_surface(mesh, n: int = N_POINTS, seed: int = 0) -> np.ndarray:
    """N×3 float64 points drawn uniformly by area from `mesh` (legacy TriangleMesh); empty for an empty mesh."""
    v = np.asarray(mesh.vertices, dtype=np.float64)
    t = np.asarray(mesh.triangles, dtype=np.int64)
    if len(t) == 0 or n <= 0:
        return np.zeros((0, 3))
    a, b, c = v[t[:, 0]], v[t[:, 1]], v[t[:, 2]]
    area = 0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=1)
    if not area.sum() > 0:
        return np.zeros((0, 3))
    rng = np.random.default_rng(seed)
    pick = rng.choice(len(t), size=n, p=area / area.sum())
    r1, r2 = rng.random(n), rng.random(n)
    flip = r1 + r2 > 1
    r1[flip], r2[flip] = 1 - r1[flip], 1 - r2[flip]
    return a[pick] + r1[:, None] * (b[pick] - a[pick]) + r2[:, None] * (c[pick] - a[pick])


def surface_distances(points: np.ndarray, mesh) -> np.ndarray:
    """Unsigned distance (metres) of each N×3 point to the triangles of `mesh`; inf for an empty mesh."""
    import open3d as o3d

    points = np.asarray(points, dtype=np.float32).reshape(-1, 3)
    if len(mesh.triangles) == 0:
        return np.full(len(points), np.inf)
    if len(points) == 0:
        return np.zeros(0)
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(mesh))
    return scene.compute_distance(o3d.core.Tensor(points)).numpy().astype(np.float64)


def fscore(reconstruction, reference, thresholds: Sequence[float] = THRESHOLDS, n: int = N_POINTS,
           seed: int = 0) -> dict[str, dict[str, float]]:
    """{"5cm": {"precision", "recall", "fscore", "threshold_m"}, ...} of `reconstruction` against `reference`."""
    rec_pts = sample_surface(reconstruction, n, seed)
    ref_pts = sample_surface(reference, n, seed + 1)
    d_rec = surface_distances(rec_pts, reference)  # precision: reconstruction -> reference
    d_ref = surface_distances(ref_pts, reconstruction)  # recall: reference -> reconstruction
    out: dict[str, dict[str, float]] = {}
    for tau in thresholds:
        p = float(np.mean(d_rec < tau)) if len(d_rec) else 0.0
        r = float(np.mean(d_ref < tau)) if len(d_ref) else 0.0
        f = 2 * p * r / (p + r) if p + r > 0 else 0.0
        out[f"{tau * 100:g}cm"] = {"threshold_m": float(tau), "precision": p, "recall": r, "fscore": f}
    return out
