"""Build a `Frame` from files given on the command line or in a pipeline's `inputs`."""
from __future__ import annotations

from pathlib import Path

from depthkit.camera import Intrinsics
from depthkit.errors import DataError
from depthkit.frame import Frame
from depthkit.io.images import read_depth, read_labels, read_rgb
from depthkit.io.points import read_sparse


def load_frame(
    rgb: str | Path,
    sparse: str | Path,
    intrinsics: str | Path,
    gt: str | Path | None = None,
    labels: str | Path | None = None,
    sparse_scale: float | str | None = None,
    gt_scale: float | str | None = None,
    name: str | None = None,
) -> Frame:
    """Read and check every input; errors name the file and what was expected."""
    image = read_rgb(rgb)
    h, w = image.shape[:2]
    k = Intrinsics.from_json(intrinsics)
    if (k.width, k.height) != (w, h):
        raise DataError(f"{intrinsics}: intrinsics are for {k.width}x{k.height} but the RGB image {rgb} is {w}x{h}")
    sp = read_sparse(sparse, (h, w), sparse_scale)
    gt_arr = None
    if gt is not None:
        gt_arr = read_depth(gt, gt_scale, what="ground-truth depth")
        if gt_arr.shape != (h, w):
            raise DataError(f"{gt}: ground-truth size {gt_arr.shape[1]}x{gt_arr.shape[0]} does not match the RGB image {w}x{h}")
    lab = None
    if labels is not None:
        lab = read_labels(labels)
        if lab.shape != (h, w):
            raise DataError(f"{labels}: label size {lab.shape[1]}x{lab.shape[0]} does not match the RGB image {w}x{h}")
    return Frame(rgb=image, sparse=sp, intrinsics=k, gt=gt_arr, gt_labels=lab, name=name or frame_name(rgb))


def frame_name(rgb: str | Path) -> str:
    """A readable frame name: the RGB file's stem, or its folder's name for generic stems like `rgb`.

    >>> frame_name("samples/room/rgb.png"), frame_name("nyu/rgb/0001.png")
    ('room', '0001')
    """
    path = Path(rgb)
    if path.stem.lower() in ("rgb", "image", "color", "colour", "img") and path.parent.name:
        return path.parent.name
    return path.stem
