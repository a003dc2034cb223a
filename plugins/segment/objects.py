"""`segment.objects`: object-level segments with floor, ceiling and wall named (no network).

A colour over-segmentation is merged over a region adjacency graph by colour, 3-D
continuity (depth steps relative to depth), normal agreement, LCCP/CPC convexity and
size; gravity is estimated per frame from the dominant planes and the structural
surfaces are named `floor`, `ceiling`, `wall`, everything else `object`
(`frame.label_names`). The geometry comes from the frame's `depth_pred` when an earlier
predict stage made one, else from an internal pass of the weight-free guided
propagation (`depthkit.propagation.guided_plane_fit`). See `depthkit.objects` for the
criteria; every parameter below is one of them.

Logs `frame.log["objects"]`: colour segments, segments, names, gravity (unit "down"
vector in the camera frame) and its tilt from the camera's own down axis, and why
nothing was named when gravity could not be estimated. `frame.aux["gravity"]` holds the
down vector (or None). A frame without enough depth to estimate gravity, and a frame
whose segments exceed `max_segments`, print one warning line on stderr.
"""
from __future__ import annotations

import sys
from dataclasses import fields
from typing import Any

import numpy as np

from depthkit.frame import Frame
from depthkit.objects import CRITERIA_DOCS, ObjectCriteria
from depthkit.plugin import Param, Plugin
from depthkit.registry import register


def _criteria_params() -> tuple[Param, ...]:
    out = []
    for f in fields(ObjectCriteria):
        doc, lo, hi = CRITERIA_DOCS[f.name]
        out.append(Param(f.name, type(f.default), f.default, doc, minimum=lo, maximum=hi))
    return tuple(out)


@register("segment")
class ObjectSegmenter(Plugin):
    """Object segments from colour + geometry (RAG merging), floor/ceiling/wall named via gravity."""

    name = "objects"
    requires = ("rgb", "sparse", "intrinsics")
    provides = ("labels", "label_names")
    either_order = ("depth_pred",)  # segment first (geometry from guided) is as meant as predict first
    lazy_imports = ("depthkit.objects",)
    params = (
        Param("depth", str, "auto", "geometry from: auto (depth_pred when present, else guided), guided",
              choices=("auto", "guided")),
    ) + _criteria_params()

    @classmethod
    def reads(cls, params: dict[str, Any], available: frozenset[str]) -> tuple[str, ...]:
        """depth: auto measures the geometry on an earlier stage's depth_pred when there is one."""
        return cls.requires + (("depth_pred",) if params["depth"] == "auto" else ())

    def run(self, frame: Frame) -> None:
        from depthkit.objects import segment_objects

        criteria = ObjectCriteria(**{f.name: self[f.name] for f in fields(ObjectCriteria)})
        depth = None
        if self["depth"] == "auto" and frame.depth_pred is not None and np.all(frame.depth_pred > 0):
            depth = frame.depth_pred
        result = segment_objects(frame.rgb, frame.sparse, frame.intrinsics, depth=depth, criteria=criteria)
        frame.set_labels(result.labels, result.names)
        frame.aux["gravity"] = None if result.gravity is None else result.gravity.tolist()
        info = dict(result.info)
        notes = info.pop("notes", [])
        counts: dict[str, int] = {}
        for name in result.names.values():
            counts[name] = counts.get(name, 0) + 1
        info["names"] = dict(sorted(counts.items()))
        frame.log["objects"] = info
        for note in notes:
            print(f"depthkit: warning: {frame.name}: segment.objects: {note}", file=sys.stderr, flush=True)
