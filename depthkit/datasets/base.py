"""`Sample`, the lazy `Dataset` sequence, `sample_seed` and `open_dataset` (layout detection).

A dataset is a list of *records* (one per frame, cheap: file paths and names)
and a loader that turns one record into a `Sample` when it is indexed, so
opening a 1000-frame folder reads no image.
"""
from __future__ import annotations

import os
import zlib
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, overload

import numpy as np

from depthkit.camera import Intrinsics
from depthkit.errors import DataError, UsageError


class _DefaultSamples(int):
    """The default of `Sample.to_frame(samples=...)`: 200 for random/keypoints, no cap for lidar/dataset."""

    def __repr__(self) -> str:
        return "DEFAULT_SAMPLES"


DEFAULT_SAMPLES = _DefaultSamples(200)

#: Values accepted by `open_dataset(protocol=...)`.
PROTOCOLS: tuple[str, ...] = ("auto", "ma", "kitti", "none")


def sample_seed(seed: int, name: str) -> int:
    """Stable per-frame seed (0 ≤ result < 2**32): crc32 of the frame name mixed with `seed`.

    The mix is `numpy.random.SeedSequence([crc32(name), seed])`, a documented, stable
    hash, so the same (seed, name) gives the same value on every machine and run,
    and nearby seeds/names do not collide.

    >>> sample_seed(0, "0001") == sample_seed(0, "0001"), sample_seed(0, "0001") != sample_seed(1, "0001")
    (True, True)
    """
    crc = zlib.crc32(str(name).encode("utf-8", "surrogateescape"))  # a name that is not UTF-8: its file name's bytes
    seed = int(seed)
    # a seed of 2**64 or more as itself (it was cut to its low 64 bits: 2**64 gave seed 0's samples)
    entropy = seed if seed > 0xFFFFFFFFFFFFFFFF else seed & 0xFFFFFFFFFFFFFFFF
    return int(np.random.SeedSequence([crc, entropy]).generate_state(1)[0])


def read_own_sparse(read: Callable[[], np.ndarray | None]) -> tuple[np.ndarray | None, str | None]:
    """(sparse, None) from `read()`, or (None, its DataError's text): a frame's own sparse file that cannot be read
    fails the frame only where its samples are used (`Sample.sparse_error`), not under a sampler drawing from gt."""
    try:
        return read(), None
    except DataError as err:
        return None, str(err)


@dataclass(eq=False)  # two samples are equal when they are one object: `==` of their arrays is no bool
class Sample:
    """One frame of a dataset, loaded from disk.

    `rgb` H×W×3 uint8; `gt` H×W float32 metres (0 = invalid); `intrinsics` for
    this (possibly cropped) image; `gt_labels` H×W int32 class ids (0 =
    unlabelled) or None; `label_names` class id -> name; `sparse` a given sparse
    input (H×W float32 metres, 0 = none, e.g. KITTI velodyne_raw) or None;
    `scene` the scene id when known; `source` the file(s) it came from;
    `pose` the camera-to-world 4×4 float64 pose in metres (see `depthkit.poses`)
    or None; `timestamp` seconds (e.g. a TUM frame's RGB time stamp) or None.
    `dataset` the kind of dataset ("nyu", "kitti", "tum", "open3d", "folder", …);
    `depth_png_scale` its depth-PNG convention (stored value / scale = metres),
    which outputs reuse.

    `sparse_hints` are per-sample reliability hints of the given `sparse` input, each an H×W
    float32 array (0 where there is no sample), from a COLMAP model (`depthkit.datasets.colmap`):
    `track_length` (number of images that observe the sample's 3-D point),
    `reprojection_error` (that point's mean reprojection error, pixels) and `triangulation_angle`
    (degrees: the largest angle between two of its viewing rays, COLMAP's convention);
    `depthkit.hints.prior_weights` turns them into one weight per sample. `scale` says which scale
    the depths and pose are in (`depthkit.scale`: mode and factor), or None for a metric sensor.
    """

    name: str
    rgb: np.ndarray
    gt: np.ndarray | None
    intrinsics: Intrinsics
    scene: str | None = None
    gt_labels: np.ndarray | None = None
    label_names: dict[int, str] = field(default_factory=dict)
    sparse: np.ndarray | None = None
    source: str = ""
    pose: np.ndarray | None = None
    timestamp: float | None = None
    dataset: str = ""
    depth_png_scale: float | None = None
    sparse_hints: dict[str, np.ndarray] = field(default_factory=dict)
    scale: dict[str, Any] | None = None
    #: why the frame's own sparse file could not be read (`read_own_sparse`), or None: the error is raised only
    #: when the samples are the dataset's own; a sampler drawing from gt goes on, with one warning line
    sparse_error: str | None = None
    #: one warning line about the frame's own sparse input (its scale disagrees with the ground truth), said
    #: only where its samples are used
    sparse_note: str | None = None

    @property
    def shape(self) -> tuple[int, int]:
        """(height, width) in pixels."""
        return self.rgb.shape[0], self.rgb.shape[1]

    def to_frame(self, samples: int | None = DEFAULT_SAMPLES, seed: int = 0,
                 sampler: str = "random",
                 **sampler_options: Any):
        """A `depthkit.frame.Frame` whose sparse input comes from `sampler` (see `depthkit.sampling`).

        `samples` left at its default means 200 for "random" and "keypoints" and
        no cap for "lidar" and "dataset". `sampler` "random" (default) draws exactly `samples` pixels from gt > 0 with
        `sample_sparse(gt, samples, seed=sample_seed(seed, name))`, the same ones
        for the same (seed, name); `samples=None` with "random" uses the given
        `sparse` input (as "dataset" does). "dataset" uses the given `sparse`
        input (capped at `samples`), "lidar" simulates a spinning LiDAR
        (`beams`, `elevation`, `azimuth_step`; `samples` caps), "keypoints" takes
        `samples` image corners (`detector`). `Frame.gt` and `Frame.gt_labels` are
        set from the sample; the class names of `gt_labels` go to
        `frame.aux["gt_label_names"]`, the sampler settings to `frame.aux["sampling"]`,
        the dataset kind and its depth-PNG scale to `frame.aux["dataset"]` and
        `frame.aux["depth_png_scale"]`; `pose` and `timestamp` (when known) to
        `frame.aux["pose"]` and `frame.aux["timestamp"]`. When the samples are the dataset's own
        ("dataset"), its `sparse_hints` go to `frame.aux["sparse_hints"]`, each masked to the
        samples kept (0 elsewhere); `scale` goes to `frame.aux["scale"]`.
        """
        from depthkit.frame import Frame
        from depthkit.sampling import draw_samples, sampling_record

        noise = sampler_options.pop("noise", None)
        # a negative seed is refused (sample_seed read -1 as 2**64 - 1: the same samples, under another seed)
        if isinstance(seed, (bool, np.bool_)) or not isinstance(seed, (int, np.integer)) or seed < 0:
            raise UsageError(f"seed: expected an integer ≥ 0, got {seed!r}")
        if samples is DEFAULT_SAMPLES:
            samples = 200 if sampler in ("random", "keypoints") else None
        if samples is not None and (isinstance(samples, bool) or not isinstance(samples, (int, np.integer))):
            raise UsageError(f"samples: expected a positive integer or None, got {samples!r}")
        if self.sparse_error is not None:
            if sampler == "dataset" or (sampler == "random" and samples is None):
                raise DataError(self.sparse_error)
            import logging

            logging.getLogger("depthkit").warning("%s (not needed: --sampler %s draws the samples from the ground "
                                                  "truth)", self.sparse_error, sampler)
        if sampler == "random" and samples is None:
            if self.sparse is None:
                raise DataError(f"{self.name}: this dataset gives no sparse input; pass a number of samples to draw "
                                "from gt")
            sampler = "dataset"
        if self.sparse_note is not None and sampler == "dataset":
            import logging

            logging.getLogger("depthkit").warning("%s", self.sparse_note)
        sparse = draw_samples(sampler, self.gt, rgb=self.rgb, intrinsics=self.intrinsics, given=self.sparse,
                              samples=None if samples is None else int(samples), seed=sample_seed(seed, self.name),
                              source=self.source or self.name, kind=self.dataset, **sampler_options)
        noise_info: dict[str, Any] = {}
        if noise:
            from depthkit.noise import apply_noise, parse_noise

            spec = parse_noise(noise)
            noise = spec.text or None
            if spec:
                sparse = apply_noise(sparse, spec, seed=sample_seed(seed, self.name), gt=self.gt,
                                     intrinsics=self.intrinsics, info=noise_info)
                if not np.any(sparse > 0):
                    raise DataError(f"{self.name}: --noise {spec.text} left no sample")
                if sampler == "dataset":
                    from depthkit.noise import note_real_input

                    note_real_input(spec)
        frame = Frame(rgb=self.rgb, sparse=sparse, intrinsics=self.intrinsics, gt=self.gt,
                      gt_labels=self.gt_labels, name=self.name)
        if noise_info:
            frame.aux["noise_outliers"] = noise_info["outliers"]
        if self.label_names:
            frame.aux["gt_label_names"] = dict(self.label_names)
        if self.scene is not None:
            frame.aux["scene"] = self.scene
        if self.pose is not None:
            frame.aux["pose"] = np.array(self.pose, dtype=np.float64)
        if self.timestamp is not None:
            frame.aux["timestamp"] = float(self.timestamp)
        frame.aux["sampling"] = sampling_record(sampler, None if samples is None else int(samples), seed,
                                                **sampler_options, noise=noise)
        if self.dataset:
            frame.aux["dataset"] = self.dataset
        if self.depth_png_scale:
            frame.aux["depth_png_scale"] = float(self.depth_png_scale)
        if sampler == "dataset" and self.sparse_hints:
            kept = sparse > 0
            frame.aux["sparse_hints"] = {k: np.where(kept, v, 0.0).astype(np.float32)
                                         for k, v in self.sparse_hints.items()}
        if self.scale is not None:
            frame.aux["scale"] = dict(self.scale)
        return frame


class Dataset(Sequence):
    """A lazy, sequence-like dataset: `len(ds)`, `ds[i]` (a `Sample`), `ds[a:b]` (a `Dataset`), iteration.

    `records` are cheap per-frame descriptions (each has `.name` and `.scene`);
    `load(record)` reads one `Sample` from disk.
    """

    def __init__(self, root: str | Path, kind: str, records: Sequence[Any], load: Callable[[Any], Sample],
                 protocol: str = "none", meta: dict[str, Any] | None = None):
        self.root = Path(root)
        self.kind = kind
        self.protocol = protocol
        self._records = list(records)
        self._load = load
        #: What a reader wants recorded about the whole dataset (JSON data: e.g. a COLMAP model's scale,
        #: its unregistered images); summary.json's `dataset` block and the resume key carry it.
        self.meta: dict[str, Any] = dict(meta or {})
        #: Each frame's position in the dataset as it was opened, and that dataset's frame count: a subset (a scene,
        #: every K-th frame, a slice) keeps them, so a trajectory matched in order gives each frame its own pose.
        self.positions: list[int] = list(range(len(self._records)))
        self.opened: int = len(self._records)

    def __len__(self) -> int:
        return len(self._records)

    @overload
    def __getitem__(self, index: int) -> Sample: ...
    @overload
    def __getitem__(self, index: slice) -> Dataset: ...

    def __getitem__(self, index):
        if isinstance(index, slice):
            return self.subset(range(len(self))[index])
        import operator

        try:
            if isinstance(index, (bool, np.bool_)):
                raise TypeError
            i = operator.index(index)  # an int, a numpy integer or a 0-d integer array
        except TypeError:
            hint = " (a frame's name: ds[ds.index(name)])" if isinstance(index, str) else \
                " (several frames: ds.subset(indices))" if isinstance(index, (list, tuple, np.ndarray)) else ""
            raise TypeError(f"dataset indices must be integers or slices, not {type(index).__name__}{hint}") from None
        n = len(self._records)
        if not -n <= i < n:
            raise IndexError(f"frame index {i} out of range for a dataset of {n} frames")
        return self._load(self._records[i])

    def __iter__(self) -> Iterator[Sample]:
        for record in self._records:
            yield self._load(record)

    def __contains__(self, item: object) -> bool:
        """Whether a frame of this name (or the name of this `Sample`) is in the dataset; nothing is loaded."""
        name = item.name if isinstance(item, Sample) else item
        return isinstance(name, str) and name in self.names

    def _position(self, index: Any, what: str) -> int:
        """`index` as a position in 0..len-1 (negative counts from the end), or a UsageError naming `what`."""
        import operator

        n = len(self._records)
        try:
            if isinstance(index, (bool, np.bool_, str, bytes)):
                raise TypeError
            i = operator.index(index)
        except TypeError:
            raise UsageError(f"{what}: expected frame positions (integers), got {index!r}") from None
        if not -n <= i < n:
            raise UsageError(f"{what}: frame position {i} is out of range for a dataset of {n} frames")
        return i % n

    def __repr__(self) -> str:
        return f"Dataset({str(self.root)!r}, kind={self.kind!r}, protocol={self.protocol!r}, frames={len(self)})"

    # -- metadata without loading images ---------------------------------------
    @property
    def names(self) -> list[str]:
        """Frame names in order."""
        return [r.name for r in self._records]

    @property
    def scenes(self) -> list[str | None]:
        """Scene id of each frame in order (None when unknown)."""
        return [r.scene for r in self._records]

    @property
    def timestamps(self) -> list[float | None]:
        """Time stamp (seconds) of each frame in order (None when the layout has none)."""
        return [getattr(r, "timestamp", None) for r in self._records]

    @property
    def poses(self) -> list[np.ndarray | None]:
        """Camera-to-world 4×4 pose of each frame from the dataset itself (e.g. TUM groundtruth), or None."""
        return [getattr(r, "pose", None) for r in self._records]

    def files(self, index: int) -> list[Path]:
        """The files frame `index` is read from (its record's paths, plus the folder's intrinsics.json)."""
        import dataclasses

        rec = self._records[self._position(index, "index")]
        paths: list[Path] = []
        while dataclasses.is_dataclass(rec):  # a wrapping record (e.g. a point map's) holds the reader's as `inner`
            paths += [v for v in (getattr(rec, f.name) for f in dataclasses.fields(rec)) if isinstance(v, Path)]
            rec = getattr(rec, "inner", None)
        meta = self.root / "intrinsics.json"
        return paths + ([meta] if self.root.is_dir() and meta.is_file() else [])

    @property
    def input_paths(self) -> tuple[list[str], list[str]]:
        """(files, folders) besides `root` the dataset was opened from (a point map, a trajectory, a ground-truth
        folder: `meta["inputs"]`); an output folder may not hold them."""
        paths = [str(p) for p in self.meta.get("inputs", [])]
        return [p for p in paths if not Path(p).is_dir()], [p for p in paths if Path(p).is_dir()]

    def outside_files(self) -> list[Path]:
        """One file of each folder outside `root` (real paths) that frames are read from, for --out's protection.

        A TUM list may name `../x.png` or an absolute path, and a sub-folder may be a symbolic link to
        elsewhere: those folders are inputs too, which an `--out ... --overwrite` must not replace.
        """
        import os

        root = os.path.realpath(self.root)
        real_dirs: dict[str, str] = {}
        found: dict[str, Path] = {}
        for i in range(len(self)):
            for f in self.files(i):
                text = os.path.abspath(f)
                folder = os.path.dirname(text)
                if os.path.islink(text):
                    real = os.path.realpath(text)
                    folder = os.path.dirname(real)
                else:
                    folder = real_dirs.setdefault(folder, os.path.realpath(folder))
                    real = os.path.join(folder, os.path.basename(text))
                if folder != root and not folder.startswith(root.rstrip(os.sep) + os.sep) and real != root:
                    found.setdefault(folder, Path(real))
        return list(found.values())

    def subset(self, indices) -> Dataset:
        """A dataset holding the frames at `indices` (in that order)."""
        if isinstance(indices, (str, bytes, dict)) or not hasattr(indices, "__iter__"):
            raise UsageError(f"indices: expected a list or range of frame positions, got {type(indices).__name__}")
        at = [self._position(i, "indices") for i in indices]
        out = Dataset(self.root, self.kind, [self._records[i] for i in at], self._load, self.protocol, self.meta)
        out.positions, out.opened = [self.positions[i] for i in at], self.opened
        return out

    def by_scene(self, scenes) -> Dataset:
        """The frames whose scene is in `scenes` (for scene-wise train/validation splits)."""
        if isinstance(scenes, (str, bytes)) or not hasattr(scenes, "__iter__"):
            hint = f" (one scene: [{scenes!r}])" if isinstance(scenes, str) else ""
            raise UsageError(f"scenes: expected a list of scene ids, got {type(scenes).__name__}{hint}")
        wanted = set(scenes)
        return self.subset([i for i, r in enumerate(self._records) if r.scene in wanted])

    def index(self, name: str) -> int:  # type: ignore[override]
        """Position of the frame called `name`."""
        for i, r in enumerate(self._records):
            if r.name == name:
                return i
        raise DataError(f"{self.root}: no frame named {name!r}")


def check_sampler_input(dataset: Dataset, sampling: dict[str, Any]) -> None:
    """A DataError before any work when the sampling needs the dataset's own sparse input and it has none.

    That is `sampler: dataset`, or "random" without a number of samples (batch's default). A UsageError
    naming --elevation when "lidar"'s beams all miss the image of a camera of the dataset (`check_lidar_cameras`).
    The first frame stands for the dataset's sparse input (a dataset either has one or not).
    """
    sampler = sampling.get("sampler") or "random"
    wants = sampler == "dataset" or (sampler == "random" and sampling.get("samples", 200) is None)
    check_sample_count(dataset, sampling)
    check_lidar_cameras(dataset, sampling)
    if wants and len(dataset) and first_sample(dataset).sparse is None and first_sample(dataset).sparse_error is None:
        from depthkit.sampling import own_sparse_hint

        why, remedy = own_sparse_hint(first_sample(dataset).dataset or dataset.kind)
        raise DataError(f"--sampler dataset: {dataset.root} has no sparse input of its own ({why}; batch uses it "
                        f"unless --samples is given); {remedy}use --samples N or --sampler random, lidar or keypoints")


def check_lidar_cameras(dataset: Dataset, sampling: dict[str, Any]) -> None:
    """A UsageError naming --elevation, before any work, when "lidar"'s beams all miss the image of any camera of
    `dataset` (`depthkit.sampling.check_lidar_view`); nothing for another sampler.

    One frame per distinct camera (`camera_key`) is checked, not only the first: a first frame of another camera
    refused a whole dataset whose other frames the beams hit, and frames of a later camera they miss each failed
    with "the LiDAR hits no valid ground-truth pixel", which blamed the ground truth. A frame that does not load is
    skipped (the runner records it).
    """
    if (sampling.get("sampler") or "random") != "lidar" or not len(dataset):
        return
    from depthkit.sampling import HDL64_ELEVATION_DEG, check_lidar_view

    lo, hi = sampling.get("elevation") or HDL64_ELEVATION_DEG
    for name, k in distinct_cameras(dataset):
        check_lidar_view(k, sampling.get("beams", 64), (float(lo), float(hi)),
                         f"the camera of frame {name} of {dataset.root}")


def distinct_cameras(dataset: Dataset) -> Iterator[tuple[str, Intrinsics]]:
    """(frame name, intrinsics) of the first frame of each distinct camera (`camera_key`) of `dataset`, in order; a
    frame is loaded only where the dataset does not state its camera (`_stated_camera`), and one that does not load
    is passed over (the runner records it)."""
    seen: set[Any] = set()
    for i in range(len(dataset)):
        key = camera_key(dataset, i)
        if key in seen:
            continue
        seen.add(key)
        k, name = _stated_camera(dataset, i), dataset._records[i].name
        if k is None:
            try:
                sample = first_sample(dataset) if not i else dataset[i]
            except DataError:
                continue
            k, name = sample.intrinsics, sample.name
        if k is not None:
            yield name, k


def _stated_camera(dataset: Dataset, index: int) -> Intrinsics | None:
    """Frame `index`'s intrinsics when the dataset states them without a frame being read (a COLMAP model's camera:
    an image folder's model has one per image), else None."""
    cameras = getattr(dataset._load, "cameras", None)
    camera_id = getattr(dataset._records[int(index)], "camera_id", None)
    if dataset.kind == "colmap" and isinstance(cameras, dict) and camera_id in cameras:
        k = getattr(cameras[camera_id], "intrinsics", None)
        return k if isinstance(k, Intrinsics) else None
    return None


def camera_key(dataset: Dataset, index: int) -> Any:
    """What decides frame `index`'s camera, read without decoding an image: its COLMAP camera, its entry under
    `frames` of intrinsics.json, its calibration file's text and (for a layout whose intrinsics take their size
    from the image: KITTI's) the size its RGB header states. Frames with equal keys share a camera."""
    rec = dataset._records[int(index)]
    while getattr(rec, "inner", None) is not None:  # a wrapping record (a point map's)
        rec = rec.inner
    loader: Any = dataset._load
    while getattr(loader, "inner", None) is not None:  # a wrapping loader (a point map's)
        loader = loader.inner
    frames = getattr(loader, "meta", {}).get("frames") if isinstance(getattr(loader, "meta", None), dict) else None
    entry = repr(frames.get(rec.name)) if isinstance(frames, dict) else None
    calib = getattr(rec, "calib", None)
    text: bytes | str | None = None
    size = None
    if isinstance(calib, Path):
        try:
            text = calib.read_bytes()[:1 << 16]
        except OSError:
            text = str(calib)  # the loader's to report
        size = frame_size_from_header(dataset, index)
    return getattr(rec, "camera_id", None), entry, text, getattr(rec, "camera", None), size


def check_sample_count(dataset: Dataset, sampling: dict[str, Any]) -> None:
    """A UsageError before any work when "random"/"keypoints" would draw more samples than a frame has pixels.

    Every frame would fail ("asked for N samples but ..."); the first frame that loads stands for the
    dataset's size. "lidar" and "dataset" only cap at `samples`, so any count is fine there.
    """
    samples = sampling.get("samples")
    if (sampling.get("sampler") or "random") not in ("random", "keypoints") or not isinstance(samples, int):
        return
    if not len(dataset):
        return
    sample = first_sample(dataset)
    h, w = sample.shape
    if samples > h * w:
        raise UsageError(f"--samples {samples}: more than the {w}x{h} = {w * h} pixels of a frame ({sample.name} of "
                         f"{dataset.root}); {sampling.get('sampler') or 'random'} samples are that many distinct "
                         "pixels with valid ground truth")


def layout_folders(kind: str) -> tuple[str, ...]:
    """The sub-folders of a dataset's root that its layout reads frames from when they are there (or that would
    make `detect_layout` take the folder for another layout: groundtruth/ beside rgb/ is KITTI's)."""
    if kind == "folder":
        from depthkit.datasets.folder import LABEL_DIRS

        return ("rgb", "depth", "depth_raw", "sparse", *LABEL_DIRS, "groundtruth", "groundtruth_depth")
    # a COLMAP model: images/ is searched for images the model did not register (a run's PNGs there were listed)
    return {"open3d": ("color", "depth", "rgb"), "colmap": ("images", "sparse")}.get(kind, ())


def check_out_outside_layout(dataset: Any, out_dir: str | Path) -> None:
    """A one-line UsageError for an `--out` inside the dataset that lies in (or is) one of the folders its layout
    reads (`layout_folders`): `batch --out DS/sparse` made DS/sparse, which every later run read as the dataset's
    own sparse input ("DS/sparse: has no sparse file for frame '0000'"), and `--out DS/depth/x.png` a folder taken
    for a depth file. A folder there holding other files is left to `check_output_folder`'s own refusal."""
    from depthkit.io.manifest import unknown_files

    root = getattr(dataset, "root", None)
    names = layout_folders(str(getattr(dataset, "kind", "")))
    if root is None or not names:
        return
    real_root, real_out = os.path.realpath(root), os.path.realpath(out_dir)
    if not real_out.startswith(real_root.rstrip(os.sep) + os.sep):
        return
    first = Path(os.path.relpath(real_out, real_root)).parts[0]
    if first not in names or (os.path.isdir(real_out) and unknown_files(real_out)):
        return
    where = "is" if real_out == os.path.join(real_root, first) else "lies in"
    raise UsageError(f"--out {out_dir}: {where} {Path(root) / first}, a folder the dataset's layout reads frames from "
                     f"({', '.join(n + '/' for n in names)}); a run written there would be read as part of the "
                     f"dataset by the next one: write to another folder (e.g. {Path(root) / 'results'})")


def protected_inputs(dataset: Any, out_dir: str | Path) -> tuple[list, list]:
    """(files, folders) besides the dataset's root that an `--out` must not replace: its `input_paths` (a point
    map, a trajectory, a --gt folder) and, when `out_dir` exists already, the folders frames are read from
    outside the dataset (`outside_files`: a TUM list's `../`); a fresh `--out` cannot replace those."""
    from depthkit.io.outfolder import check_name_lengths

    check_name_lengths(out_dir, "--out")  # first: a name no file system takes makes every stat of it an OSError
    check_out_outside_layout(dataset, out_dir)
    files, trees = getattr(dataset, "input_paths", ([], []))
    if hasattr(dataset, "outside_files") and Path(out_dir).exists():
        files = [*files, *dataset.outside_files()]
    return list(files), list(trees)


def check_frame_size(dataset: Dataset, max_pixels: int | None) -> None:
    """A DataError before any work when a frame has more than `max_pixels` pixels (as `depthkit run --max-pixels`).

    The first frame that loads stands for the dataset's size; memory and time grow with the pixels of every
    frame (a mesh pipeline about `depthkit.io.frames.GB_PER_MEGAPIXEL` GB per megapixel and worker). Each frame's
    size is first read from its RGB header (`frame_size_from_header`, the protocol's crop applied): a small PNG
    stating 30000x30000 is refused in milliseconds, not after its 2.7 GB are decoded.
    """
    from depthkit.io.frames import BASE_GB, GB_PER_MEGAPIXEL

    if max_pixels is None or not len(dataset):
        return
    if isinstance(max_pixels, bool) or not isinstance(max_pixels, (int, np.integer)) or max_pixels < 4:
        raise UsageError(f"--max-pixels: must be an integer of at least 4 (2x2), got {max_pixels!r}")

    def refuse(source: str, w: int, h: int) -> DataError:
        mp = h * w / 1e6
        return DataError(f"{source}: the frames are {w}x{h} = {mp:.3g} megapixels, above --max-pixels {max_pixels} (a "
                         f"mesh pipeline needs about {BASE_GB + GB_PER_MEGAPIXEL * mp:.1f} GB of memory and ~10 s per "
                         f"megapixel, per frame and worker); pass --max-pixels {h * w} to run them as they are")

    def before_load(index: int) -> None:  # the size its RGB header states, cropped as the loader would, first
        size = frame_size_from_header(dataset, index)
        if size is not None and size[0] * size[1] > max_pixels:
            raise refuse(size[2], size[0], size[1])

    sample = first_sample(dataset, before_load)
    h, w = sample.shape
    if h * w > max_pixels:
        raise refuse(sample.source or sample.name, w, h)


def frame_size_from_header(dataset: Dataset, index: int) -> tuple[int, int, str] | None:
    """(width, height, file) of frame `index` at least as its loader will make it, without decoding it: a COLMAP
    frame's from its camera, any other from its RGB file's header with the protocol's crop (`protocol_size`); None
    when unknown (no RGB file, a header `depthkit.io.image_header` does not parse)."""
    from depthkit.datasets.transforms import protocol_size
    from depthkit.io.image_header import header_size

    rec = dataset._records[int(index)]
    while getattr(rec, "inner", None) is not None:  # a wrapping record (a point map's)
        rec = rec.inner
    rgb = getattr(rec, "rgb", None)
    if not isinstance(rgb, Path):
        return None
    cameras = getattr(dataset._load, "cameras", None)
    if dataset.kind == "colmap" and isinstance(cameras, dict) and getattr(rec, "camera_id", None) in cameras:
        k = getattr(cameras[rec.camera_id], "intrinsics", None)  # the (undistorted) pinhole frame it makes
        if k is not None and k.width and k.height:
            return int(k.width), int(k.height), str(rgb)
        return None
    try:
        with rgb.open("rb") as fh:
            stated = header_size(fh.read(1 << 20))  # a JPEG's EXIF may put its frame header far in
    except OSError:
        return None  # the loader's to report
    if stated is None:
        return None
    w, h = protocol_size(dataset.protocol, *stated)
    return w, h, str(rgb)


def check_ground_truth(dataset: Dataset) -> None:
    """A DataError before any work when no frame of `dataset` has ground-truth depth (`evaluate` scores against it).

    Frames are loaded in order until one has some; usually that is the first (frames that fail to
    load are the runner's to record; when none loads, the first one's error).
    """
    if not len(dataset):
        return
    gt = first_sample(dataset).gt  # the first load error when no frame loads at all
    if gt is not None and np.any(gt > 0):
        return
    unread: list[DataError] = []
    for i in range(len(dataset)):
        try:
            gt = dataset[i].gt
        except DataError as err:
            unread.append(err)
            continue
        if gt is not None and np.any(gt > 0):
            return
    # frames that did not load were left out without a word: "has no ground-truth depth" of a dataset whose other
    # frames have it (a 64x48 frame under --protocol ma); the line says so, and that the crop left none
    crop = f" inside the protocol '{dataset.protocol}' crop" if dataset.protocol not in ("none", "auto") else ""
    why = (f"; {len(unread)} of {len(dataset)} frames did not load, the first: {unread[0]}" if unread else "")
    # the COLMAP hint was given for every kind: a frame folder whose depth/ PNGs are all 0 was told to add a depth/
    how = ("a COLMAP model: a depth/ folder beside images/, or --gt DIR" if dataset.kind == "colmap"
           else f"{len(dataset) - len(unread)} of {len(dataset)} frames read, none with a depth above 0"
           + (" inside it" if crop else ""))
    raise DataError(f"evaluate: {dataset.root} has no ground-truth depth{crop} to score against ({how}){why}; "
                    "`depthkit batch` completes it without scoring")


#: (dataset, its first sample) of the last `first_sample` call: the checks before a run each ask for it.
_FIRST: tuple[Dataset, Sample] | None = None


def first_sample(dataset: Dataset, before_load: Callable[[int], None] | None = None) -> Sample:
    """The first frame that loads (one that fails is the runner's to record); the first error when none does.

    The checks before a run (frame size, sample count, sampler input, fields) each ask: the last
    dataset's answer is kept, so the frame is read once, not once per check. `before_load(i)` is called
    before frame i is read (a check that may refuse it from its headers); not when the answer is kept.
    """
    global _FIRST
    if _FIRST is not None and _FIRST[0] is dataset:
        return _FIRST[1]
    first: DataError | None = None
    for i in range(len(dataset)):
        if before_load is not None:
            before_load(i)
        try:
            sample = dataset[i]
        except DataError as err:
            first = first or err
            continue
        _FIRST = (dataset, sample)
        return sample
    raise first if first is not None else DataError(f"{dataset.root}: the dataset holds no frames")


def check_protocol(protocol: str) -> str:
    if protocol not in PROTOCOLS:
        raise UsageError(f"protocol: expected one of {', '.join(PROTOCOLS)}, got {protocol!r}")
    return protocol


def check_limit(limit: int | None) -> int | None:
    if limit is not None and (isinstance(limit, bool) or not isinstance(limit, (int, np.integer)) or limit <= 0):
        raise UsageError(f"limit: expected a positive integer or None, got {limit!r}")
    return limit


def apply_limit(records: list, limit: int | None) -> list:
    """The first `limit` records (all when None)."""
    limit = check_limit(limit)
    return records if limit is None else records[: int(limit)]


#: The list files a layout is recognised by, and what each lists (for the message when one is no file).
LISTS = {"rgb.txt": "TUM sequence's list of RGB images as a text file",
         "depth.txt": "TUM sequence's list of depth images as a text file",
         "frames.csv": "frame folder's frame-to-scene list as a text file",
         "associations.txt": "TUM sequence's associate.py list as a text file",
         "associate.txt": "TUM sequence's associate.py list as a text file",
         "intrinsics.json": "dataset's camera intrinsics as a JSON file",
         "camera_intrinsic.json": "Open3D dataset's camera intrinsics as a JSON file"}
LAYOUTS = (
    "rgb.txt + depth.txt or associations.txt (TUM RGB-D sequence), "
    "rgb/ and depth/ (NYU-style or generic frame folder), color/ and depth/ (Open3D), *.h5 files (Ma et al. NYU), "
    "image/ or rgb/ + groundtruth/ (KITTI val_selection_cropped), data_depth_annotated/ (official KITTI trees), "
    "images/ + sparse/0/ (a COLMAP model)"
)


#: What each layout `detect_layout` returns is, in messages.
LAYOUT_NAMES = {"tum": "TUM RGB-D sequence", "folder": "frame folder", "open3d": "Open3D dataset",
                "kitti": "KITTI depth-completion folder", "kitti_tree": "official KITTI tree",
                "nyu_h5": "NYU .h5 folder", "colmap": "COLMAP model"}


def detect_layout(path: Path, search_h5: bool = True) -> str:
    """'tum', 'folder', 'open3d', 'kitti', 'kitti_tree', 'nyu_h5' or 'colmap' for a dataset path.

    A path that is none of them is a DataError naming the folder (and the dataset it lies in, for a
    sub-folder such as `rgb/` of a frame folder). `search_h5` False skips the search for .h5 files.
    """
    if not path.exists():
        tilde = " (a '~' in quotes is not your home folder: write the path without quotes)" \
            if any(part.startswith("~") for part in path.parts) else ""
        raise DataError(f"{path}: dataset folder not found{tilde}")
    if path.is_file():
        if path.suffix.lower() in (".h5", ".hdf5"):
            return "nyu_h5"
        _refuse_inside_dataset(path, "a file")
        from depthkit.pointmap import POINT_CLOUD_SUFFIXES

        if path.suffix.lower() in POINT_CLOUD_SUFFIXES:  # a SLAM map: the frames come from elsewhere
            raise DataError(f"{path}: not a dataset but a point cloud; a SLAM map gives the samples of a sequence's "
                            f"frames: --dataset SEQUENCE --sparse-map {path.name} --poses TRAJECTORY")
        raise DataError(f"{path}: not a dataset: expected a folder ({LAYOUTS}) or one .h5 file")
    from depthkit.datasets.tum import association_file
    from depthkit.io.paths import entry_problem

    for name in LISTS:  # named like a layout's list or camera file, but no file to read (a FIFO: never one)
        problem = entry_problem(path / name) if os.path.lexists(path / name) else None
        if problem:
            raise DataError(f"{path / name}: {problem}; expected the {LISTS[name]}")
    if (path / "rgb.txt").is_file() and (path / "depth.txt").is_file():
        return "tum"
    from depthkit.datasets.colmap import is_colmap

    if is_colmap(path):
        return "colmap"
    if association_file(path) is not None:
        return "tum"
    lists = [name for name in ("rgb.txt", "depth.txt") if (path / name).is_file()]
    if lists and not any((path / meta).is_file() for meta in ("intrinsics.json", "camera_intrinsic.json")):
        # half a TUM sequence, and no other layout's metadata: say what is missing, not "intrinsics.json not found"
        other = "depth.txt" if lists == ["rgb.txt"] else "rgb.txt"
        raise DataError(f"{path}: looks like a TUM RGB-D sequence ({lists[0]}) but {other} is missing "
                        f"(a TUM sequence needs rgb.txt and depth.txt)")
    has = {p.name for p in path.iterdir() if p.is_dir()}
    if ({"image", "rgb"} & has) and ({"groundtruth", "groundtruth_depth"} & has):
        return "kitti"
    if "rgb" in has and ({"depth", "depth_raw"} & has):
        return "folder"
    if "color" in has and "depth" in has:
        return "open3d"
    from depthkit.datasets.kitti import is_kitti_tree

    if is_kitti_tree(path):
        return "kitti_tree"
    from depthkit.datasets.nyu_h5 import h5_files

    if search_h5 and h5_files(path, first=True):
        return "nyu_h5"
    from depthkit.colmap_model import model_problem

    problem = model_problem(path)  # images/ + sparse/ whose model is empty or damaged: not "expected … sparse/0/"
    if problem:
        raise DataError(problem)
    if search_h5:  # a sub-folder of a dataset (its rgb/, a KITTI drive): name the dataset to give instead
        _refuse_inside_dataset(path, "a folder")
    raise DataError(f"{path}: not a dataset folder: expected {LAYOUTS}")


def _refuse_inside_dataset(path: Path, what: str) -> None:
    """A DataError naming the dataset that `path` (a file or folder that is no dataset) lies in, if any."""
    for parent in list(path.absolute().parents)[:4]:
        try:
            kind = detect_layout(parent, search_h5=False)
        except (DataError, OSError):
            continue
        raise DataError(f"{path}: not a dataset but {what} inside the {LAYOUT_NAMES[kind]} {parent}; give that "
                        f"folder as the dataset")


def open_dataset(path: str | Path, protocol: str = "auto", limit: int | None = None,
                 intrinsics: Intrinsics | str | Path | None = None, **colmap: Any) -> Dataset:
    """Open a dataset folder (or one .h5 file), detecting its layout; nothing is loaded yet.

    `protocol`: "auto" applies the Ma et al. NYU transform to 640×480 NYU frames
    (and the 304×228 centre crop to 320×240 NYU frames), "ma" forces it on every
    frame, "kitti" gives every frame KITTI's bottom-centre 1216×352 crop, "none"
    leaves images as stored. `limit` keeps the first N frames
    (sorted by name; in time order for a TUM sequence). `intrinsics` (an
    `Intrinsics` or a JSON path) overrides a TUM sequence's published camera. `colmap` keywords
    (`gt`, `gt_scale`, `scale`, `all_points`, `splat_radius`, `points`) go to
    `depthkit.datasets.colmap.open_colmap`.
    """
    check_protocol(protocol)
    check_limit(limit)
    unknown = sorted(set(colmap) - set(COLMAP_KEYWORDS))
    if unknown:  # a typo such as limt=2 was "limt: only apply to a COLMAP model"
        import difflib

        keywords = ["path", "protocol", "limit", "intrinsics", *COLMAP_KEYWORDS]
        close = difflib.get_close_matches(unknown[0], keywords, n=1)
        hint = f"; did you mean {close[0]!r}?" if close else ""
        raise UsageError(f"open_dataset: unknown keyword argument {unknown[0]!r}{hint} (keywords: protocol, limit, "
                         f"intrinsics; for a COLMAP model: {', '.join(COLMAP_KEYWORDS)})")
    if not isinstance(path, (str, Path)):
        raise UsageError(f"path: expected a dataset folder or .h5 file (str or Path), got {type(path).__name__}")
    if not str(path).strip():  # '' was the current folder
        raise UsageError("path: empty; give the dataset folder (or .h5 file)")
    from depthkit.io.paths import check_resolvable, import_native_without_cwd

    import_native_without_cwd()  # the current folder removed: Open3D's and torch's MKL would end the process
    for arg, value in (("path", path), ("intrinsics", intrinsics), ("gt", colmap.get("gt"))):
        check_resolvable(value, arg)  # the current folder removed: not "ds: dataset folder not found"
    intrinsics = _intrinsics_override(intrinsics)
    return check_unique_names(_open_layout(Path(path), protocol, limit, intrinsics, colmap))


#: `open_dataset`'s keywords for `depthkit.datasets.colmap.open_colmap`.
COLMAP_KEYWORDS = ("gt", "gt_scale", "scale", "all_points", "splat_radius", "points")


def _intrinsics_override(intrinsics: Any) -> Intrinsics | str | Path | None:
    """`open_dataset`'s `intrinsics` as an `Intrinsics` or a JSON path: a dict (with width and height) and an Open3D
    PinholeCameraIntrinsic are converted; any other kind is a UsageError."""
    if intrinsics is None or isinstance(intrinsics, (Intrinsics, str, Path)):
        return intrinsics
    if isinstance(intrinsics, dict):
        return Intrinsics.from_dict(intrinsics, source="intrinsics")
    if hasattr(intrinsics, "intrinsic_matrix") and hasattr(intrinsics, "width"):
        return Intrinsics.from_open3d(intrinsics)
    raise UsageError(f"intrinsics: expected an Intrinsics, a dict (fx, fy, cx, cy, width, height), an Open3D "
                     f"PinholeCameraIntrinsic or a JSON path, got {type(intrinsics).__name__}")


def check_unique_names(dataset: Dataset) -> Dataset:
    """`dataset`, or a DataError naming two frames with one name (each frame's outputs and results go by its name).

    E.g. `a_b/c.h5` and `a/b_c.h5` (both `a_b_c`), or two rgb.txt lines with one time stamp.
    """
    seen: dict[str, int] = {}
    for i, name in enumerate(dataset.names):
        j = seen.setdefault(name, i)
        if j != i:
            first, second = (str(dataset.files(k)[0]) if dataset.files(k) else f"frame {k}" for k in (j, i))
            raise DataError(f"{dataset.root}: two frames are named {name!r} ({first} and {second}); frame names must "
                            "be unique, as each names the frame's output folder and results row")
    return dataset


def _open_layout(path: Path, protocol: str, limit: int | None, intrinsics: Intrinsics | str | Path | None,
                 colmap: dict[str, Any]) -> Dataset:
    layout = detect_layout(path)
    if layout == "colmap":
        from depthkit.datasets.colmap import open_colmap

        if intrinsics is not None:
            raise UsageError(f"intrinsics: {path} is a COLMAP model; its cameras give the intrinsics")
        return open_colmap(path, protocol=protocol, limit=limit, **colmap)
    if colmap:
        raise UsageError(f"{', '.join(sorted(colmap))}: only apply to a COLMAP model; {path} is a {layout} dataset")
    if layout == "tum":
        from depthkit.datasets.tum import open_tum

        return open_tum(path, protocol=protocol, limit=limit, intrinsics=intrinsics)
    if intrinsics is not None:
        raise UsageError(f"intrinsics: an override is only used for TUM sequences; {path} is a {layout} dataset "
                         f"with its own intrinsics")
    if layout == "kitti":
        from depthkit.datasets.kitti import open_kitti

        return open_kitti(path, protocol=protocol, limit=limit)
    if layout == "kitti_tree":
        from depthkit.datasets.kitti import open_kitti_tree

        return open_kitti_tree(path, protocol=protocol, limit=limit)
    if layout == "open3d":
        from depthkit.datasets.folder import open_open3d

        return open_open3d(path, protocol=protocol, limit=limit)
    if layout == "nyu_h5":
        from depthkit.datasets.nyu_h5 import open_nyu_h5

        return open_nyu_h5(path, protocol=protocol, limit=limit)
    from depthkit.datasets.folder import open_folder

    return open_folder(path, protocol=protocol, limit=limit)
