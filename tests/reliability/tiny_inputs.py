"""Tiny inputs the hostile tests share: a 3-frame TUM sequence (a box before a wall), a gradient frame folder."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

W, H, F = 48, 36, 45.0


def box_depth(tx: float) -> np.ndarray:
    """H×W depth (m) of a wall at 2 m and a box at 1.5 m seen from a camera at x = tx (metres)."""
    u, v = np.meshgrid(np.arange(W), np.arange(H))
    x, y = tx + 1.5 * (u - (W - 1) / 2) / F, 1.5 * (v - (H - 1) / 2) / F
    return np.where((np.abs(x) < 0.25) & (np.abs(y) < 0.2), 1.5, 2.0)


def write_sequence(root: Path, frames: int = 3) -> tuple[Path, np.ndarray]:
    """(root/seq, N×3 world points of every 3rd pixel): a TUM sequence, camera moving 5 cm along x per frame.

    It has rgb.txt, depth.txt, groundtruth.txt and intrinsics.json; the points are what map.ply should hold.
    """
    from depthkit.io.images import write_depth_png, write_png

    s = root / "seq"
    (s / "rgb").mkdir(parents=True)
    (s / "depth").mkdir()
    lists: dict[str, list[str]] = {"rgb": [], "depth": [], "gt": []}
    pts = []
    for i in range(frames):
        t, tx = f"{100 + 0.1 * i:.6f}", 0.05 * i
        d = box_depth(tx)
        write_png(s / "rgb" / f"{t}.png", np.dstack([(d * 100).astype(np.uint8)] * 3))
        write_depth_png(s / "depth" / f"{t}.png", d, scale=5000.0)
        lists["rgb"].append(f"{t} rgb/{t}.png")
        lists["depth"].append(f"{t} depth/{t}.png")
        lists["gt"].append(f"{t} {tx} 0 0 0 0 0 1")
        u, v = np.meshgrid(np.arange(0, W, 3), np.arange(0, H, 3))
        z = d[v, u]
        pts.append(np.stack([tx + z * (u - (W - 1) / 2) / F, z * (v - (H - 1) / 2) / F, z], -1).reshape(-1, 3))
    for key, name in (("rgb", "rgb.txt"), ("depth", "depth.txt"), ("gt", "groundtruth.txt")):
        (s / name).write_text("\n".join(lists[key]) + "\n")
    (s / "intrinsics.json").write_text(json.dumps({"fx": F, "fy": F, "cx": (W - 1) / 2, "cy": (H - 1) / 2,
                                                   "width": W, "height": H}))
    return s, np.concatenate(pts)


def write_gradient_frames(ds: Path, count: int, w: int = 48, h: int = 36) -> Path:
    """`ds` as a frame folder of `count` w×h frames: coloured gradients, tilted-plane depth 1.5 m + 0.2 m per frame."""
    from depthkit.io.images import write_depth_png, write_png

    (ds / "rgb").mkdir(parents=True)
    (ds / "depth").mkdir()
    v, u = np.mgrid[0:h, 0:w]
    for i in range(count):
        write_png(ds / "rgb" / f"{i:04d}.png",
                  np.stack([(u * 5 + 40 * i) % 256, (v * 7) % 256, np.full_like(u, 90)], -1).astype(np.uint8))
        write_depth_png(ds / "depth" / f"{i:04d}.png", (1.5 + 0.2 * i + 0.01 * u + 0.005 * v).astype(np.float32))
    (ds / "intrinsics.json").write_text(json.dumps({"fx": 40.0, "fy": 40.0, "cx": w / 2 - 0.5, "cy": h / 2 - 0.5,
                                                    "width": w, "height": h, "depth_scale": 1000.0}))
    return ds
