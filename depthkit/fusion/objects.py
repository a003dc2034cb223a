"""Objects across frames: a voxel label store, frame-to-scene object association and per-object meshes.

Each frame's object masks (`frame.labels`, ids local to that frame) are
back-projected with the completed depth and the pose into world points. Those
points vote for their object in two sparse voxel label maps (Open3D
`core.HashMap`, key = integer voxel coordinates, value = label and weight):

- a *fine* map at the TSDF voxel size, which labels the vertices of the fused
  mesh, so each object's mesh is cut out of the one scene surface;
- a *coarse* map (4 voxels, at least 4 cm), which absorbs the depth noise of
  completed frames, for association.

A voxel keeps one label with the Boyer–Moore majority vote (same label: weight
+ votes; another label: weight − votes, the label flips when the weight goes
below zero), so it costs 8 bytes whatever the number of objects.

Association of a frame's object l: its points' coarse voxels that already hold
a label are its *known* points. When at least `min_known` of its points are
known and one fused object holds at least `min_overlap` of the known ones, l
is that object; otherwise l starts a new object. Several frame objects may go
to the same fused object (over-segmentation), never one frame object to two.
Names: the most frequent `frame.label_names[l]` among the frames that fed an
object ("object" when the segmenter gives none).
"""
from __future__ import annotations

from collections import Counter
from typing import Any

import numpy as np

#: Offset and bit width of each packed voxel coordinate (±2^20 voxels: ±10 km at 1 cm).
_BITS = 21
_OFF = 1 << (_BITS - 1)


def voxel_keys(points: np.ndarray, voxel: float) -> np.ndarray:
    """N×3 int32 integer voxel coordinates floor(p / voxel) of N×3 points (metres)."""
    return np.floor(np.asarray(points, dtype=np.float64) / voxel).astype(np.int32)


def _pack(keys: np.ndarray) -> np.ndarray:
    k = keys.astype(np.int64) + _OFF
    return (k[:, 0] << (2 * _BITS)) | (k[:, 1] << _BITS) | k[:, 2]


def _unpack(packed: np.ndarray) -> np.ndarray:
    mask = (1 << _BITS) - 1
    return np.stack([(packed >> (2 * _BITS)) & mask, (packed >> _BITS) & mask, packed & mask],
                    axis=1).astype(np.int64) - _OFF


def majority_per_key(keys: np.ndarray, labels: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Unique keys (M×3 int32), the most frequent label of each (M), and its count (M)."""
    ok = np.all(np.abs(keys.astype(np.int64)) < _OFF, axis=1)
    packed, labels = _pack(keys[ok]), np.asarray(labels, dtype=np.int64)[ok]
    if packed.size == 0:
        return np.zeros((0, 3), np.int32), np.zeros(0, np.int32), np.zeros(0, np.float32)
    order = np.lexsort((labels, packed))
    p, lab = packed[order], labels[order]
    new_pair = np.ones(p.size, bool)
    new_pair[1:] = (p[1:] != p[:-1]) | (lab[1:] != lab[:-1])
    starts = np.flatnonzero(new_pair)
    counts = np.diff(np.append(starts, p.size))
    pp, ll = p[starts], lab[starts]
    order = np.lexsort((-counts, pp))  # per key, the largest count first
    pp, ll, counts = pp[order], ll[order], counts[order]
    first = np.ones(pp.size, bool)
    first[1:] = pp[1:] != pp[:-1]
    return _unpack(pp[first]).astype(np.int32), ll[first].astype(np.int32), counts[first].astype(np.float32)


class LabelVoxels:
    """A sparse voxel map holding one object label and a vote weight per voxel (majority vote)."""

    def __init__(self, voxel: float, capacity: int = 1 << 16):
        import open3d.core as o3c

        self.voxel = float(voxel)
        self._o3c = o3c
        self.map = o3c.HashMap(capacity, o3c.int32, (3,), [o3c.int32, o3c.float32], [(1,), (1,)], o3c.Device("CPU:0"))

    def __len__(self) -> int:
        return int(self.map.size())

    def memory_bytes(self) -> int:
        """Rough bytes held: keys (12) + values (8) + hash slots (~16) per allocated entry."""
        return int(self.map.capacity()) * 36

    def lookup_keys(self, keys: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(labels, weights) of N×3 int32 keys; label 0, weight 0 where nothing was voted."""
        n = len(keys)
        if n == 0 or len(self) == 0:
            return np.zeros(n, np.int32), np.zeros(n, np.float32)
        buf, found = self.map.find(self._o3c.Tensor(np.ascontiguousarray(keys, dtype=np.int32)))
        buf, found = buf.numpy().astype(np.int64), found.numpy().astype(bool)
        lab = self.map.value_tensor(0).numpy()[:, 0]
        wt = self.map.value_tensor(1).numpy()[:, 0]
        labels = np.where(found, lab[buf], 0).astype(np.int32)
        weights = np.where(found, wt[buf], 0.0).astype(np.float32)
        labels[weights <= 0] = 0
        return labels, weights

    def lookup(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(labels, weights) of the voxels holding N×3 world points."""
        return self.lookup_keys(voxel_keys(points, self.voxel))

    def vote(self, points: np.ndarray, labels: np.ndarray) -> None:
        """Each point votes for its label (> 0) in its voxel; one frame's votes are reduced to a majority first."""
        o3c = self._o3c
        labels = np.asarray(labels)
        keep = labels > 0
        keys, lab, cnt = majority_per_key(voxel_keys(np.asarray(points)[keep], self.voxel), labels[keep])
        if len(keys) == 0:
            return
        query = o3c.Tensor(np.ascontiguousarray(keys))
        _, found = self.map.find(query)
        found = found.numpy().astype(bool)
        if np.any(~found):
            new = ~found
            self.map.insert(o3c.Tensor(np.ascontiguousarray(keys[new])),
                            [o3c.Tensor(lab[new].reshape(-1, 1).astype(np.int32)),
                             o3c.Tensor(cnt[new].reshape(-1, 1).astype(np.float32))])
        if np.any(found):
            # An insert that grows the map rehashes it: every entry gets a new buffer index (in the
            # order of Open3D's parallel rehash), so indices found before the insert point at other
            # voxels. Find the keys again after inserting, and fetch the buffers then too.
            buf = self.map.find(query)[0].numpy().astype(np.int64)
            lab_buf = self.map.value_tensor(0).numpy()
            wt_buf = self.map.value_tensor(1).numpy()
            b = buf[found]
            stored, w = lab_buf[b, 0], wt_buf[b, 0]
            same = stored == lab[found]
            w = np.where(same, w + cnt[found], w - cnt[found])
            flip = w < 0
            lab_buf[b, 0] = np.where(flip, lab[found], stored)
            wt_buf[b, 0] = np.abs(w)


class ObjectTracker:
    """Gives each frame's object masks ids of fused objects (see the module docstring)."""

    def __init__(self, voxel: float, coarse_voxel: float | None = None, min_overlap: float = 0.5,
                 min_known: float = 0.1, min_points: int = 50):
        self.fine = LabelVoxels(voxel)
        self.coarse = LabelVoxels(coarse_voxel if coarse_voxel is not None else max(4 * voxel, 0.04))
        self.min_overlap = float(min_overlap)
        self.min_known = float(min_known)
        self.min_points = int(min_points)
        self.names: dict[int, Counter] = {}
        self.frames_seen: dict[int, int] = {}
        self.next_id = 1

    def associate(self, points: np.ndarray, local: np.ndarray) -> dict[int, int]:
        """{local id: fused id} for one frame's N×3 world points and their N local object ids (0 = none)."""
        local = np.asarray(local)
        coarse_labels, _ = self.coarse.lookup(points)
        mapping: dict[int, int] = {}
        ids, counts = np.unique(local[local > 0], return_counts=True)
        for lid, n in zip(ids.tolist(), counts.tolist(), strict=True):
            if n < self.min_points:
                continue
            g = coarse_labels[local == lid]
            known = g[g > 0]
            target = 0
            if known.size >= self.min_known * n:
                vals, cnt = np.unique(known, return_counts=True)
                best = int(np.argmax(cnt))
                if cnt[best] >= self.min_overlap * known.size:
                    target = int(vals[best])
            if target == 0:
                target = self.next_id
                self.next_id += 1
            mapping[int(lid)] = target
        return mapping

    def add(self, points: np.ndarray, local: np.ndarray, names: dict[int, str] | None = None) -> dict[int, int]:
        """Associate one frame's objects, then let its points vote; returns {local id: fused id}."""
        local = np.asarray(local)
        mapping = self.associate(points, local)
        lut = np.zeros(int(local.max(initial=0)) + 1, dtype=np.int32)
        for lid, gid in mapping.items():
            lut[lid] = gid
        fused = lut[np.clip(local, 0, None)]
        self.fine.vote(points, fused)
        self.coarse.vote(points, fused)
        for lid, gid in mapping.items():
            name = (names or {}).get(lid) or "object"
            self.names.setdefault(gid, Counter())[str(name)] += 1
            self.frames_seen[gid] = self.frames_seen.get(gid, 0) + 1
        return mapping

    def name(self, gid: int) -> str:
        """The most frequent segmenter name of fused object `gid` (ties: alphabetical)."""
        c = self.names.get(gid)
        if not c:
            return "object"
        top = max(c.values())
        return sorted(k for k, v in c.items() if v == top)[0]

    def vertex_labels(self, vertices: np.ndarray) -> np.ndarray:
        """Fused object id of each mesh vertex: its fine voxel's label, else its coarse voxel's, else 0."""
        labels, _ = self.fine.lookup(vertices)
        miss = labels == 0
        if np.any(miss):
            labels[miss] = self.coarse.lookup(np.asarray(vertices)[miss])[0]
        return labels

    def stats(self) -> dict[str, Any]:
        return {"objects": self.next_id - 1, "fine_voxels": len(self.fine), "coarse_voxels": len(self.coarse),
                "bytes": self.fine.memory_bytes() + self.coarse.memory_bytes(),
                "coarse_voxel_m": self.coarse.voxel, "min_overlap": self.min_overlap, "min_known": self.min_known}


def triangle_labels(triangles: np.ndarray, vertex_labels: np.ndarray) -> np.ndarray:
    """Label of each triangle: the label two or three of its vertices share, else its first vertex's."""
    t = vertex_labels[np.asarray(triangles, dtype=np.int64)]
    return np.where((t[:, 1] == t[:, 2]) & (t[:, 0] != t[:, 1]), t[:, 1], t[:, 0])


def split_mesh(mesh, vertex_labels: np.ndarray, min_triangles: int = 1) -> dict[int, Any]:
    """{label: TriangleMesh} cut from `mesh` by triangle label (label 0 dropped; colours kept)."""
    import open3d as o3d

    v = np.asarray(mesh.vertices)
    t = np.asarray(mesh.triangles, dtype=np.int64)
    colours = np.asarray(mesh.vertex_colors) if mesh.has_vertex_colors() else None
    if len(t) == 0:
        return {}
    tl = triangle_labels(t, np.asarray(vertex_labels))
    out: dict[int, Any] = {}
    for lab in np.unique(tl):
        if lab == 0:
            continue
        tri = t[tl == lab]
        if len(tri) < min_triangles:
            continue
        used, inverse = np.unique(tri.reshape(-1), return_inverse=True)
        part = o3d.geometry.TriangleMesh()
        part.vertices = o3d.utility.Vector3dVector(v[used])
        part.triangles = o3d.utility.Vector3iVector(inverse.reshape(-1, 3).astype(np.int32))
        if colours is not None:
            part.vertex_colors = o3d.utility.Vector3dVector(colours[used])
        out[int(lab)] = part
    return out
