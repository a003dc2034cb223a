"""`segment.labels`: objects from a label image made by any tool (or the dataset's reference labels).

With `path` the label PNG (8/16-bit, 0 = unlabelled) is read; without it the
frame's `gt_labels` are used (datasets provide them, e.g. NYU label13), with
the class names the dataset put in `frame.aux["gt_label_names"]`.
`components: true` splits every class into connected components, each its own
object id; `frame.label_names` then maps object id -> class name.
Writes `frame.aux["label_classes"]` = {object id: class id}.
"""
from __future__ import annotations

import numpy as np

from depthkit.errors import DataError, UsageError
from depthkit.frame import Frame
from depthkit.plugin import Param, Plugin
from depthkit.registry import register


@register("segment")
class LabelImage(Plugin):
    """Objects from a label PNG (`path`) or the dataset's gt_labels; optional split into components."""

    name = "labels"
    requires = ("rgb",)
    provides = ("labels",)
    params = (
        Param("path", str, None, "label PNG (8/16-bit, 0 = unlabelled); default: the frame's gt_labels", optional=True),
        Param("components", bool, False, "split each class into connected components (one object each)"),
        Param("min_size", int, 1, "with components: drop components smaller than this (pixels)", minimum=1,
              maximum=10**9),
        Param("names", dict, None, "class id -> name", optional=True),
        Param("names_file", str, None, "JSON file of class id -> name (or with a 'classes' mapping)", optional=True),
    )

    @classmethod
    def check_params(cls, params) -> None:
        from depthkit.segmentation import check_min_size, parse_label_names

        parse_label_names(params.get("names"), None, cls.qualified_name())
        check_min_size(params, cls.qualified_name())

    @classmethod
    def check(cls, params, available) -> None:
        super().check(params, available)
        if params.get("path") is None and "gt_labels" not in available:
            raise UsageError(f"{cls.qualified_name()}: needs a label image: give --labels (or 'labels' in the "
                             f"pipeline's inputs), or set its 'path' parameter")

    _held: tuple | None = None  # (id(frame), names, classes) read by check_frame for run

    def check_files(self) -> None:
        """The names file and the label image, read once before a dataset run (their size is checked per frame)."""
        from depthkit.segmentation import parse_label_names

        parse_label_names(self["names"], self["names_file"], self.qualified_name())
        if self["path"] is not None:
            from depthkit.io.images import read_labels

            read_labels(self["path"])

    def check_frame(self, frame: Frame) -> None:
        """Read the label names and the label image before any stage runs (`run` uses what was read)."""
        self._held = None
        self._read(frame)

    def _read(self, frame: Frame) -> tuple[dict[int, str], np.ndarray | None]:
        from depthkit.segmentation import parse_label_names

        held = getattr(self, "_held", None)
        if held is not None and held[0] == id(frame):
            return held[1], held[2]
        where = self.qualified_name()
        names = parse_label_names(self["names"], self["names_file"], where)
        classes = None
        if self["path"] is not None:
            from depthkit.io.frames import at_frame_size, resized_note
            from depthkit.io.images import read_labels

            # a label image of the input size follows --max-side, as --labels does
            classes = at_frame_size(read_labels(self["path"]), frame.log.get("resized"), frame.shape)
            if classes.shape != frame.shape:
                note = resized_note(frame.log.get("resized"))
                raise DataError(f"{where}: {self['path']} is {classes.shape[1]}x{classes.shape[0]}, "
                                f"the image is {frame.shape[1]}x{frame.shape[0]}{note}")
        self._held = (id(frame), names, classes)
        return names, classes

    def run(self, frame: Frame) -> None:
        from depthkit.segmentation import objects_from_classes

        where = self.qualified_name()
        names = dict(frame.aux.get("gt_label_names", {})) if self["path"] is None else {}
        given, read = self._read(frame)
        self._held = None
        names.update(given)
        if read is not None:
            classes = read
        elif frame.gt_labels is not None:
            classes = frame.gt_labels
        else:
            raise DataError(f"{where}: no 'path' given and the frame has no gt_labels (give path: LABELS.png)")
        objects, object_names = objects_from_classes(classes, names, self["components"], self["min_size"])
        frame.set_labels(objects, object_names)
        frame.aux["label_classes"] = {int(o): int(c) for o, c in _classes_of(objects, classes).items()}
        frame.log["objects"] = int(len(frame.aux["label_classes"]))


def _classes_of(objects: np.ndarray, classes: np.ndarray) -> dict[int, int]:
    """Object id -> the class id under it (objects are subsets of one class)."""
    ids, first = np.unique(objects.ravel(), return_index=True)
    return {int(i): int(classes.ravel()[f]) for i, f in zip(ids, first, strict=True) if i > 0}
