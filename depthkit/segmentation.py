"""Label-image maths shared by the segment, edge and predict stages.

Label images are H×W int32, 0 = no object, every positive value one object.

>>> lab = np.array([[1, 1, 2], [1, 0, 2]], dtype=np.int32)
>>> label_boundaries(lab).astype(int).tolist()
[[0, 1, 1], [1, 1, 1]]
>>> split_components(np.array([[1, 0, 1]]))[0].tolist()
[[1, 0, 2]]
"""
from __future__ import annotations

import numpy as np


def relabel_sequential(labels: np.ndarray) -> np.ndarray:
    """Renumber positive labels to 1..K in order of first appearance (row-major); 0 stays 0."""
    labels = np.asarray(labels)
    flat = labels.ravel()
    values, first = np.unique(flat, return_index=True)
    order = values[np.argsort(first)]
    order = order[order > 0]
    lut = {int(v): i + 1 for i, v in enumerate(order)}
    out = np.zeros(flat.shape, dtype=np.int32)
    if order.size:
        keys = np.array(sorted(lut), dtype=np.int64)
        idx = np.searchsorted(keys, flat)
        idx = np.clip(idx, 0, len(keys) - 1)
        hit = (keys[idx] == flat) & (flat > 0)
        vals = np.array([lut[int(k)] for k in keys], dtype=np.int32)
        out[hit] = vals[idx[hit]]
    return out.reshape(labels.shape)


def split_components(labels: np.ndarray, connectivity: int = 1, min_size: int = 1) -> tuple[np.ndarray, dict[int, int]]:
    """Split every class of `labels` into its connected components.

    Returns (objects, parent): `objects` H×W int32 with one id (1..K) per component,
    components smaller than `min_size` pixels set to 0; `parent` maps object id ->
    the class value it came from. `connectivity` 1 = 4-neighbours, 2 = 8-neighbours.
    Ids run class by class (ascending), and within a class in raster order of each
    component's first pixel. One `skimage.measure.label` pass for all classes (a
    2,504-segment 640×480 map: 5 ms, where one `ndimage.label` per class took 8 s).
    """
    from skimage.measure import label

    labels = np.asarray(labels)
    cls = np.where(labels > 0, labels, 0)
    comp, n = label(cls, background=0, connectivity=connectivity, return_num=True)
    out = np.zeros(labels.shape, dtype=np.int32)
    if n == 0:
        return out, {}
    flat = comp.ravel()
    sizes = np.bincount(flat, minlength=n + 1)
    # class of each component (skimage numbers components in raster order of their first pixel)
    first = np.full(n + 1, flat.size, dtype=np.int64)
    np.minimum.at(first, flat, np.arange(flat.size))
    comp_class = np.zeros(n + 1, dtype=np.int64)
    comp_class[1:] = cls.ravel()[first[1:]]
    keep = np.flatnonzero(sizes >= min_size)
    keep = keep[keep > 0]
    keep = keep[np.lexsort((first[keep], comp_class[keep]))]  # by class, then raster order
    lut = np.zeros(n + 1, dtype=np.int32)
    lut[keep] = np.arange(1, keep.size + 1, dtype=np.int32)
    out = lut[comp].astype(np.int32)
    parent = {i + 1: int(c) for i, c in enumerate(comp_class[keep].tolist())}
    return out, parent


def label_boundaries(labels: np.ndarray, width: int = 1) -> np.ndarray:
    """H×W bool: pixels whose 4-neighbour carries another label, grown to `width` pixels.

    Width 1 marks the pixels on both sides of each change (a 2-pixel-wide band
    split evenly); every extra unit of width dilates the band by one pixel.
    """
    from scipy import ndimage

    lab = np.asarray(labels)
    edge = np.zeros(lab.shape, dtype=bool)
    dv = lab[1:, :] != lab[:-1, :]
    du = lab[:, 1:] != lab[:, :-1]
    edge[1:, :] |= dv
    edge[:-1, :] |= dv
    edge[:, 1:] |= du
    edge[:, :-1] |= du
    if width > 1:
        edge = ndimage.binary_dilation(edge, iterations=width - 1)
    return edge


def merge_small(labels: np.ndarray, min_size: int) -> np.ndarray:
    """Give every object smaller than `min_size` pixels the label of its most common neighbour.

    Objects without any labelled neighbour keep their id. Returns a sequentially
    relabelled H×W int32 image.
    """
    from scipy import ndimage

    lab = relabel_sequential(labels)
    for _ in range(4):
        sizes = np.bincount(lab.ravel())
        small = [i for i in np.flatnonzero((sizes < min_size) & (sizes > 0)) if i > 0]
        if not small:
            break
        changed = False
        for i in small:
            mask = lab == i
            ring = ndimage.binary_dilation(mask) & ~mask
            nb = lab[ring]
            nb = nb[nb > 0]
            if nb.size:
                lab[mask] = np.bincount(nb).argmax()
                changed = True
        if not changed:
            break
    return relabel_sequential(lab)


def parse_label_names(names: dict | None = None, names_file: str | None = None,
                      where: str = "labels") -> dict[int, str]:
    """Class id -> name from a mapping and/or a JSON file (the mapping wins on conflicts).

    The JSON file may be `{"1": "bed", ...}`, `{"classes": {...}}`, or an object
    with one entry holding `classes` (as NYU's intrinsics.json `label13`).
    Raises `UsageError` naming `where` for malformed input.
    """
    from pathlib import Path

    from depthkit.errors import DataError, UsageError
    from depthkit.io.configfile import MAX_BYTES, load_json
    from depthkit.io.text import read_text

    out: dict[int, str] = {}
    if names_file:
        path = Path(names_file)
        try:  # read_text: a named pipe nothing writes to is refused (open() waited for ever), a BOM dropped
            text = read_text(path, "label-name", DataError, max_bytes=MAX_BYTES)
        except DataError as err:
            raise DataError(f"{where}: {err}") from None
        try:  # a 5000-digit number or JSON nested 100000 deep was an internal error (ValueError, RecursionError)
            data = load_json(text, str(path))
        except UsageError as err:
            detail = str(err).removeprefix(f"{path}: ")
            raise DataError(f"{where}: {path} is not a readable JSON file ({detail})") from None
        if isinstance(data, dict) and isinstance(data.get("classes"), dict):
            data = data["classes"]
        elif isinstance(data, dict):
            nested = [v["classes"] for v in data.values() if isinstance(v, dict) and isinstance(v.get("classes"), dict)]
            if len(nested) == 1:
                data = nested[0]
        out.update(_int_keys(data, f"{where}: {path}"))
    if names:
        out.update(_int_keys(names, f"{where}: names"))
    return out


def _int_keys(data, where: str) -> dict[int, str]:
    from depthkit.errors import UsageError

    if not isinstance(data, dict):
        raise UsageError(f"{where}: expected a mapping of class id -> name")
    out: dict[int, str] = {}
    spelled: dict[int, object] = {}
    from depthkit.io.configfile import brief
    from depthkit.numbers import parse_number

    for key, value in data.items():
        try:
            if isinstance(key, bool) or (isinstance(key, float) and not key.is_integer()):
                raise ValueError
            # text in decimal digits only: int() read '1_0' as 10 and '٣' as 3
            number = parse_number(key, whole=True) if isinstance(key, str) else int(key)
            if number is None:
                raise ValueError
            cid = int(number)
        except (TypeError, ValueError, OverflowError):
            raise UsageError(f"{where}: class id {brief(key)} is not an integer") from None
        if cid in spelled:  # {1: a, '1': b} kept the last name silently
            raise UsageError(f"{where}: class id {cid} is given twice ({brief(spelled[cid])} and {brief(key)}); "
                             "give each class one name")
        spelled[cid] = key
        if cid < 0:
            raise UsageError(f"{where}: class id {cid} is negative (class ids and label values are ≥ 0)")
        if cid > 2**31 - 1:  # no label image holds it (labels are int32): the name could never be used
            raise UsageError(f"{where}: class id {brief(key)} is above 2147483647, the largest label value (labels "
                             "are int32)")
        if isinstance(value, bool) or not isinstance(value, (str, int, float)) \
                or (isinstance(value, str) and not value.strip()):
            raise UsageError(f"{where}: the name of class {cid} must be text, got {brief(value)}")
        out[cid] = str(value)
    return out


def check_min_size(params: dict, where: str) -> None:
    """`UsageError` for a `min_size` above 1 without `components` (it drops small connected components only)."""
    if params["min_size"] != 1 and not params["components"]:
        from depthkit.errors import UsageError

        raise UsageError(f"{where}: parameter 'min_size' ({params['min_size']}) applies with components: true only "
                         "(it drops connected components smaller than that); set components: true, or leave min_size "
                         "out")


def objects_from_classes(classes: np.ndarray, class_names: dict[int, str], components: bool,
                         min_size: int = 1) -> tuple[np.ndarray, dict[int, str]]:
    """Object ids and their names from a class image (0 = none).

    Without `components` every class is one object (its id is the class id);
    with it every connected component of a class is its own object.
    """
    classes = np.asarray(classes, dtype=np.int32)
    if not components:
        present = [int(c) for c in np.unique(classes) if c > 0]
        return classes, {c: class_names[c] for c in present if c in class_names}
    objects, parent = split_components(classes, connectivity=1, min_size=min_size)
    return objects, {oid: class_names[c] for oid, c in parent.items() if c in class_names}


def _neighbour_pairs(labels: np.ndarray, values: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(label a, label b, value at a, value at b) of every 4-neighbour pixel pair, right then down."""
    a = np.r_[labels[:, :-1].ravel(), labels[:-1, :].ravel()]
    b = np.r_[labels[:, 1:].ravel(), labels[1:, :].ravel()]
    va = np.r_[values[:, :-1].ravel(), values[:-1, :].ravel()]
    vb = np.r_[values[:, 1:].ravel(), values[1:, :].ravel()]
    return a, b, va, vb


def segment_planes(labels: np.ndarray, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Least-squares plane of every label's 3-D points: (unit normals K×3, centroids K×3), K = max label + 1.

    `points` is H×W×3 (metres, camera frame); the normal is the eigenvector of the
    smallest eigenvalue of each label's point covariance.
    """
    lab = np.asarray(labels, dtype=np.int64).ravel()
    k = int(lab.max()) + 1
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    cnt = np.maximum(np.bincount(lab, minlength=k).astype(np.float64), 1.0)
    mu = np.stack([np.bincount(lab, p[:, i], k) for i in range(3)], 1) / cnt[:, None]
    cov = np.zeros((k, 3, 3))
    for i in range(3):
        for j in range(i, 3):
            cov[:, i, j] = cov[:, j, i] = np.bincount(lab, p[:, i] * p[:, j], k) / cnt - mu[:, i] * mu[:, j]
    _, vecs = np.linalg.eigh(cov)
    return vecs[:, :, 0], mu


def merge_coplanar(labels: np.ndarray, depth: np.ndarray, points: np.ndarray, jump: float = 0.03,
                   angle: float = 15.0) -> np.ndarray:
    """Merge adjacent segments that continue each other in 3-D.

    Two neighbours merge when the mean relative depth step across their shared
    boundary is below `jump` and their plane normals differ by less than `angle`
    degrees. `depth` is H×W metres (> 0), `points` its H×W×3 back-projection.
    Returns sequential H×W int32 labels.
    """
    lab = np.asarray(labels, dtype=np.int64)
    k = int(lab.max()) + 1
    normals, _ = segment_planes(lab, points)
    a, b, da, db = _neighbour_pairs(lab, np.asarray(depth, dtype=np.float64))
    cross = a != b
    a, b, da, db = a[cross], b[cross], da[cross], db[cross]
    if a.size == 0:
        return relabel_sequential(lab)
    rel = np.abs(da - db) / np.maximum(np.minimum(da, db), 1e-6)
    key = np.minimum(a, b) * k + np.maximum(a, b)
    pairs, inv = np.unique(key, return_inverse=True)
    mean_jump = np.bincount(inv, rel) / np.bincount(inv)
    pa, pb = pairs // k, pairs % k
    cos = np.abs((normals[pa] * normals[pb]).sum(1))
    ok = (mean_jump < jump) & (cos > np.cos(np.radians(angle))) & (pa > 0) & (pb > 0)
    parent = np.arange(k)

    def find(x: int) -> int:
        while parent[x] != x:
            parent[x] = parent[parent[x]]
            x = parent[x]
        return x

    for x, y in zip(pa[ok], pb[ok], strict=True):
        rx, ry = find(int(x)), find(int(y))
        if rx != ry:
            parent[max(rx, ry)] = min(rx, ry)
    root = np.array([find(i) for i in range(k)])
    return relabel_sequential(root[lab])


def split_at_jumps(labels: np.ndarray, depth: np.ndarray, jump: float = 0.05, min_size: int = 20) -> np.ndarray:
    """Split segments along depth discontinuities (relative 4-neighbour step > `jump`).

    Pixels next to a discontinuity are cut out, each segment's remaining pixels are
    split into connected components, and the cut pixels join their nearest piece.
    Pieces smaller than `min_size` pixels are merged back into a neighbour.
    """
    from scipy import ndimage

    lab = np.asarray(labels, dtype=np.int64)
    d = np.asarray(depth, dtype=np.float64)
    big = np.zeros(lab.shape, dtype=bool)
    rel_h = np.abs(np.diff(d, axis=1)) / np.maximum(np.minimum(d[:, 1:], d[:, :-1]), 1e-6) > jump
    rel_v = np.abs(np.diff(d, axis=0)) / np.maximum(np.minimum(d[1:, :], d[:-1, :]), 1e-6) > jump
    big[:, 1:] |= rel_h
    big[:, :-1] |= rel_h
    big[1:, :] |= rel_v
    big[:-1, :] |= rel_v
    if not big.any():
        return relabel_sequential(lab)
    kept = np.where(big, 0, lab)
    pieces, _ = split_components(kept, connectivity=1)
    if pieces.max() == 0:
        return relabel_sequential(lab)
    _, (iv, iu) = ndimage.distance_transform_edt(pieces == 0, return_indices=True)
    filled = pieces[iv, iu]
    filled = np.where(lab > 0, filled, 0)
    return merge_small(filled, min_size)
