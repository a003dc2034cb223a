"""Object segmentation on the curated NYU frames: segments vs ground-truth objects, structural names, depth.

    .venv/bin/python benchmarks/objects.py [--data ../shared/data/nyu_depth_v2] [--samples 200] [--seed 0]
                                           [--limit N] [--no-depth] [--json PATH] [--figure PNG [--figure-frame NAME]]

Ground-truth objects are the connected components (4-neighbour) of at least 200 pixels of
each `label13` class. For every segmenter (`segment.felzenszwalb` at its defaults,
`segment.geometric`, `segment.objects`, and the ground-truth labels themselves as the
ceiling) it reports, per-image means over the frames:
- covering: size-weighted best IoU of each ground-truth object with any segment;
- median segments per frame, and its ratio to the ground truth's median (target 0.5–2);
- floor / wall / ceiling pixel precision and recall, pooled over frames (unlabelled pixels
  are not counted against a segmenter; segmenters that name nothing show "–");
- seconds per frame of the (last) segment stage (wall clock, this shared machine; noisy).
`objects` measures its geometry on its own internal guided pass; "objects on nyu.yaml's depth" is
how samples/nyu-objects.yaml runs it (on the prediction of samples/nyu.yaml; its seconds are the
segment stage's alone).
The rows are given for all frames, for the frames the thresholds were tuned on
(`TUNED_ON`, see README "Object segments") and for the others.

Depth: `samples/nyu.yaml` against `samples/nyu-objects.yaml` (guided keeps the Felzenszwalb barriers,
segment.objects runs on its prediction) and the variant with the object segments as guided's
barriers (segment.objects first, on its internal guided pass), per-image mean MAE / RMSE,
plus the mesh quality of the per-object meshes of nyu-objects.yaml: objects with a mesh,
the share of image-connected objects whose mesh is one piece, those with a second piece of
more than SLIVER_FACES faces (a real second piece, not a sliver at a max_jump cut), and
triangles spanning a depth discontinuity (corner depths stepping more than a surface at 85° to
the ray can).
Diagnostic rows: "merge_named 10" (touching segments of one structural name merged, e.g. two
walls across a corner), "objects on the true depth (oracle)" (segment.objects measuring its
geometry on the ground-truth depth: how much of the gap is the prediction's), and a per-frame
table of the label13 floor/ceiling pixels whose normal is horizontal on the prediction and on
the ground truth (why floors and ceilings are missed).
Prints Markdown on stdout, progress on stderr; `--json PATH` writes every number;
`--figure PNG` draws one frame's per-object export (RGB, named masks, mesh preview).
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

import depthkit  # noqa: E402,F401  (first: it keeps OpenBLAS single-threaded before numpy loads)

# isort: split
import numpy as np  # noqa: E402

from depthkit.pipeline import Pipeline  # noqa: E402
from depthkit.segment_scores import (  # noqa: E402
    covering,
    discontinuity_triangles,
    mesh_pieces,
    name_confusion,
    reference_objects,
)

#: The frames the thresholds of depthkit.objects were chosen on (by inspection), the first 12 curated frames.
TUNED_ON = ("0001", "0002", "0009", "0014", "0015", "0016", "0017", "0018", "0021", "0028", "0029", "0030")
#: label13 class of each structural name.
STRUCTURE = {"floor": 5, "wall": 12, "ceiling": 3}
MIN_PIXELS = 200

SEGMENTERS: dict[str, list[dict]] = {
    "felzenszwalb": [{"stage": "segment", "plugin": "felzenszwalb"}],
    "geometric": [{"stage": "segment", "plugin": "geometric"}],
    "objects": [{"stage": "segment", "plugin": "objects"}],
    "objects on nyu.yaml's depth": [{"stage": "segment", "plugin": "felzenszwalb"},
                                    {"stage": "predict", "plugin": "guided", "params": {"use": "labels"}},
                                    {"stage": "segment", "plugin": "objects"}],
    "objects on nyu.yaml's depth, merge_named 10": [
        {"stage": "segment", "plugin": "felzenszwalb"},
        {"stage": "predict", "plugin": "guided", "params": {"use": "labels"}},
        {"stage": "segment", "plugin": "objects", "params": {"merge_named": 10.0}}],
    "ground truth": [{"stage": "segment", "plugin": "labels", "params": {"components": True, "min_size": MIN_PIXELS}}],
}


def depth_pipelines() -> dict[str, Pipeline]:
    """samples/nyu.yaml, samples/nyu-objects.yaml, and nyu-objects with the object segments as guided's barriers."""
    base = Pipeline.from_file(REPO / "samples" / "nyu.yaml")
    objects = Pipeline.from_file(REPO / "samples" / "nyu-objects.yaml")
    data = [dict(s) for s in objects.to_data()]
    seg = next(s for s in data if s["plugin"] == "objects")
    barriers = [seg] + [s for s in data if s["stage"] != "segment"]  # segment.objects -> guided (use: labels) -> ...
    return {"samples/nyu.yaml": base, "samples/nyu-objects.yaml": objects,
            "objects as guided's barriers": Pipeline.from_data(barriers, source="nyu-objects, object barriers")}


def score_segmentation(frame) -> dict:
    """Covering, segment count and structural confusion of `frame.labels` against its label13 objects."""
    ref, _ = reference_objects(frame.gt_labels, MIN_PIXELS)
    labels = frame.labels
    return {
        "covering": covering(labels, ref),
        "segments": int(len(np.unique(labels[labels > 0]))),
        "gt_objects": int(ref.max()),
        "names": name_confusion(labels, frame.label_names, frame.gt_labels, STRUCTURE),
    }


def summarise(rows: list[dict], named: bool) -> dict:
    """Per-image mean covering, median segments, pooled precision/recall of the structural names."""
    out = {"frames": len(rows), "covering": float(np.mean([r["covering"] for r in rows])),
           "median_segments": float(np.median([r["segments"] for r in rows])),
           "median_gt_objects": float(np.median([r["gt_objects"] for r in rows])),
           "seconds": float(np.mean([r["segment_seconds"] for r in rows]))}
    out["segments_ratio"] = out["median_segments"] / max(out["median_gt_objects"], 1e-9)
    for name in STRUCTURE:
        tp = sum(r["names"][name][0] for r in rows)
        pred = sum(r["names"][name][1] for r in rows)
        ref = sum(r["names"][name][2] for r in rows)
        out[f"{name}_precision"] = (tp / pred if pred else 0.0) if named else None
        out[f"{name}_recall"] = (tp / ref if ref else float("nan")) if named else None
    return out


def run_interleaved(dataset, pipes: dict[str, Pipeline], samples: int, seed: int, score,
                    what: str) -> dict[str, list[dict]]:
    """Every pipeline on every frame, frame by frame side by side (shared machine load); rows of `score(frame)`.

    One warm-up run per pipeline on the first frame (imports, caches) is neither timed nor scored.
    """
    built = {}
    first = dataset[0].to_frame(samples=samples, seed=seed)
    for name, pipe in pipes.items():
        built[name] = pipe.build(first.available())
        pipe.run(dataset[0].to_frame(samples=samples, seed=seed), built[name])
    rows: dict[str, list[dict]] = {name: [] for name in pipes}
    t0 = time.perf_counter()
    for i, item in enumerate(dataset):
        for name, pipe in pipes.items():
            frame = item.to_frame(samples=samples, seed=seed)
            t = time.perf_counter()
            pipe.run(frame, built[name])
            seconds = time.perf_counter() - t
            stages = frame.log.get("seconds", {})
            segment = [v for k, v in stages.items() if k.startswith("segment.")]
            rows[name].append({"frame": item.name, "seconds": seconds,
                               "segment_seconds": segment[-1] if segment else 0.0, **score(name, frame)})
        print(f"objects: {what}, frame {i + 1}/{len(dataset)} ({item.name}) {time.perf_counter() - t0:.0f} s",
              file=sys.stderr, flush=True)
    return rows


#: The segmenter whose floor/ceiling normals are diagnosed (what samples/nyu-objects.yaml runs).
DIAGNOSED = "objects on nyu.yaml's depth"
LOGGED = ("tilt_deg", "names", "floor_height_m", "ceiling_height_m", "floor_beyond", "ceiling_beyond", "walls")


def structure_normals(frame, horizontal_deg: float = 30.0) -> dict:
    """Why floor/ceiling are (not) found: for the label13 floor and ceiling pixels, the share whose normal
    lies within `horizontal_deg` of the frame's gravity, on the predicted depth and on the ground truth."""
    from depthkit.camera import backproject
    from depthkit.gravity import pixel_normals
    from depthkit.regions import discontinuity_step

    down = frame.aux.get("gravity")
    if down is None or frame.depth_pred is None:
        return {}
    down = np.asarray(down, dtype=np.float64)
    jump = discontinuity_step(0.5 * (frame.intrinsics.fx + frame.intrinsics.fy))
    cos_h = np.cos(np.radians(horizontal_deg))
    out = {}
    for which, depth in (("pred", frame.depth_pred), ("gt", frame.gt)):
        normals, valid = pixel_normals(backproject(np.asarray(depth, dtype=np.float64), frame.intrinsics), jump)
        up = np.abs(normals @ down) >= cos_h
        for name in ("floor", "ceiling"):
            ref = frame.gt_labels == STRUCTURE[name]
            out[f"{name}_pixels"] = int(np.count_nonzero(ref))
            out[f"{name}_horizontal_{which}"] = float(np.count_nonzero(ref & valid & up)) / max(int(ref.sum()), 1)
    return out


class OnTrueDepth:
    """segment.objects measuring its geometry on the ground-truth depth (an oracle row, like "ground truth"):
    how much of the gap is the predicted depth's. Pipeline-like: `build(available)` and `run(frame, built)`."""

    def __init__(self) -> None:
        self.pipe = Pipeline.from_data([{"stage": "segment", "plugin": "objects"}], source="objects on true depth")

    def build(self, available):
        return self.pipe.build(set(available) | {"depth_pred"})

    def run(self, frame, built):
        gt = np.asarray(frame.gt, dtype=np.float32)
        frame.depth_pred = np.where(gt > 0, gt, np.float32(np.median(gt[gt > 0])))  # holes (none in NYU) at the median
        return self.pipe.run(frame, built)


def run_segmenters(dataset, samples: int, seed: int) -> dict[str, list[dict]]:
    def score(name: str, frame) -> dict:
        row = score_segmentation(frame)
        if name.startswith("objects"):
            row["log"] = {k: v for k, v in frame.log.get("objects", {}).items() if k in LOGGED}
        if name == DIAGNOSED:
            row["normals"] = structure_normals(frame)
        return row

    pipes = {name: Pipeline.from_data(stages, source=name) for name, stages in SEGMENTERS.items()}
    pipes = {**{k: v for k, v in pipes.items() if k != "ground truth"},
             "objects on the true depth (oracle)": OnTrueDepth(), "ground truth": pipes["ground truth"]}
    return run_interleaved(dataset, pipes, samples, seed, score, "segmenters")


def mesh_quality(frame) -> dict:
    """Objects with a mesh, one-piece share among image-connected objects, discontinuity triangles."""
    from depthkit.geometry import mesh_pixels
    from depthkit.regions import discontinuity_step
    from depthkit.segmentation import split_components

    meshes = frame.meshes_deformed or frame.meshes
    key = "deformed_mesh_pixels" if frame.meshes_deformed else "mesh_pixels"
    w = frame.shape[1]
    jump = discontinuity_step(0.5 * (frame.intrinsics.fx + frame.intrinsics.fy))
    comps, parent = split_components(frame.labels, connectivity=1)
    pieces_in_image = np.bincount(list(parent.values()), minlength=int(frame.labels.max()) + 1)
    connected = one_piece = split = tris = bad = 0
    for oid, mesh in meshes.items():
        n = len(mesh.triangles)
        tris += n
        bad += discontinuity_triangles(mesh, mesh_pixels(frame, oid, mesh, key, frame.meshes.get(oid)), w, jump)
        if 0 < oid < len(pieces_in_image) and pieces_in_image[oid] == 1:
            connected += 1
            one_piece += mesh_pieces(mesh) == 1
            split += second_piece_faces(mesh) > SLIVER_FACES
    return {"meshes": len(meshes), "connected_objects": connected, "one_piece": one_piece,
            "split_objects": split, "triangles": tris, "discontinuity_triangles": bad}


#: Faces of a mesh piece that counts as a real second piece (smaller ones are slivers at a max_jump cut).
SLIVER_FACES = 50


def second_piece_faces(mesh) -> int:
    """Faces of the second-largest connected piece of an Open3D TriangleMesh (0 when it is one piece)."""
    if len(mesh.triangles) == 0:
        return 0
    _, counts, _ = mesh.cluster_connected_triangles()
    counts = np.sort(np.asarray(counts))[::-1]
    return int(counts[1]) if len(counts) > 1 else 0


def run_depth(dataset, samples: int, seed: int) -> dict[str, list[dict]]:
    from depthkit.metrics import compute_metrics

    def score(name: str, frame) -> dict:
        row = {k: v for k, v in compute_metrics(frame.result_depth(), frame.gt).items() if k in ("mae", "rmse")}
        if frame.meshes:
            row["mesh"] = mesh_quality(frame)
        return row

    return run_interleaved(dataset, depth_pipelines(), samples, seed, score, "depth")


STRUCTURE_COLOURS = {"floor": (0.15, 0.55, 0.15), "wall": (0.80, 0.20, 0.15), "ceiling": (0.15, 0.30, 0.80)}


def _object_colours(frame) -> dict[int, tuple[float, float, float]]:
    """A colour per object id: structures in their family colour (shaded per id), objects from a palette."""
    import matplotlib

    pal = matplotlib.colormaps["Set3"]
    out = {}
    for i, oid in enumerate(sorted(int(x) for x in np.unique(frame.labels))):
        name = frame.label_names.get(oid, "object")
        if name in STRUCTURE_COLOURS:
            base = np.array(STRUCTURE_COLOURS[name])
            out[oid] = tuple(np.clip(base * (0.8 + 0.25 * ((oid * 7) % 5) / 4), 0, 1))
        else:
            out[oid] = tuple(pal((i * 5) % 12)[:3])
    return out


def _painted(meshes: dict, colours: dict) -> list:
    """Copies of the meshes painted in their object's colour (for the preview)."""
    import open3d as o3d

    out = []
    for oid, mesh in sorted(meshes.items()):
        m = o3d.geometry.TriangleMesh(mesh)
        m.paint_uniform_color(colours.get(int(oid), (0.6, 0.6, 0.6)))
        out.append(m)
    return out


def draw_figure(item, samples: int, seed: int, path: Path) -> None:
    """One frame through samples/nyu-objects.yaml: RGB | named object masks | per-object mesh preview (PNG)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from skimage.segmentation import find_boundaries

    from depthkit.render import render_meshes

    frame = item.to_frame(samples=samples, seed=seed)
    Pipeline.from_file(REPO / "samples" / "nyu-objects.yaml").run(frame)
    colours = _object_colours(frame)
    mask = np.zeros(frame.labels.shape + (3,))
    for oid, col in colours.items():
        mask[frame.labels == oid] = col
    mask[find_boundaries(frame.labels)] = 0.0
    fig = plt.figure(figsize=(13.5, 3.9), dpi=110)
    ax = fig.add_subplot(1, 3, 1)
    ax.imshow(frame.rgb)
    ax.set_title(f"NYU frame {item.name}: RGB (+{samples} depth samples)")
    ax.axis("off")
    ax = fig.add_subplot(1, 3, 2)
    ax.imshow(mask)
    for oid in np.unique(frame.labels):
        name = frame.label_names.get(int(oid), "object")
        vv, uu = np.nonzero(frame.labels == oid)
        if name != "object" and vv.size > 800:
            ax.text(np.median(uu), np.median(vv), f"{name} {int(oid)}", ha="center", va="center", fontsize=8,
                    bbox={"facecolor": "white", "alpha": 0.7, "pad": 1, "linewidth": 0})
    n_obj = sum(1 for n in frame.label_names.values() if n == "object")
    ax.set_title(f"segment.objects: {len(frame.label_names)} objects ({n_obj} 'object')")
    ax.axis("off")
    ax = fig.add_subplot(1, 3, 3)
    meshes = frame.meshes_deformed or frame.meshes
    ax.imshow(render_meshes(_painted(meshes, colours), 480, 360, yaw=30.0, pitch=15.0))
    ax.set_title(f"per-object meshes, seen from 30° aside ({len(meshes)} PLYs)")
    ax.axis("off")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)


def markdown_normals(rows: list[dict]) -> str:
    """Per frame with label13 floor or ceiling of at least 1% of the image: found, recall, horizontal normals."""
    lines = ["| frame | set | structure | pixels | recall | level found (m) | horizontal normals, prediction | "
             "horizontal normals, ground truth |", "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        n = r.get("normals") or {}
        for name in ("floor", "ceiling"):
            px = n.get(f"{name}_pixels", 0)
            if px < 0.01 * 304 * 228:
                continue
            tp, _, ref = r["names"][name]
            level = r.get("log", {}).get(f"{name}_height_m")
            lines.append(f"| {r['frame']} | {'tuned' if r['frame'] in TUNED_ON else 'held-out'} | {name} | {px} | "
                         f"{tp / max(ref, 1):.2f} | {'–' if level is None else f'{level:.2f}'} | "
                         f"{n[f'{name}_horizontal_pred']:.2f} | {n[f'{name}_horizontal_gt']:.2f} |")
    return "\n".join(lines)


def _pct(x) -> str:
    return "–" if x is None else ("n/a" if x != x else f"{x:.2f}")


def markdown_segments(summary: dict[str, dict[str, dict]]) -> str:
    lines = []
    for subset, rows in summary.items():
        lines += [f"\n**{subset}**\n",
                  "| segmenter | covering | median segments (GT) | ×GT | floor P / R | wall P / R | ceiling P "
                  "/ R | s/frame |",
                  "|---|---|---|---|---|---|---|---|"]
        for name, s in rows.items():
            lines.append(
                f"| {name} | {s['covering']:.3f} | {s['median_segments']:.0f} ({s['median_gt_objects']:.0f}) | "
                f"{s['segments_ratio']:.2f} | " + " | ".join(
                    f"{_pct(s[f'{k}_precision'])} / {_pct(s[f'{k}_recall'])}" for k in STRUCTURE)
                + f" | {s['seconds']:.3f} |")
    return "\n".join(lines)


def markdown_depth(rows: dict[str, list[dict]]) -> str:
    lines = ["| pipeline | MAE (m) | RMSE (m) | s/frame | meshes/frame | one-piece objects | "
             f"objects with a second piece > {SLIVER_FACES} faces | discontinuity triangles |",
             "|---|---|---|---|---|---|---|---|"]
    for name, rs in rows.items():
        mae = np.mean([r["mae"] for r in rs])
        rmse = np.mean([r["rmse"] for r in rs])
        sec = np.mean([r["seconds"] for r in rs])
        if rs and "mesh" in rs[0]:
            m = [r["mesh"] for r in rs]
            conn = sum(x["connected_objects"] for x in m)
            one = sum(x["one_piece"] for x in m)
            tris = sum(x["triangles"] for x in m)
            bad = sum(x["discontinuity_triangles"] for x in m)
            split = sum(x["split_objects"] for x in m)
            extra = (f"{np.mean([x['meshes'] for x in m]):.1f} | {one}/{conn} ({one / max(conn, 1):.1%}) | "
                     f"{split}/{conn} | {bad}/{tris} ({bad / max(tris, 1):.2%})")
        else:
            extra = "– | – | – | –"
        lines.append(f"| {name} | {mae:.4f} | {rmse:.4f} | {sec:.2f} | {extra} |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", default=str(REPO.parent / "shared" / "data" / "nyu_depth_v2"))
    ap.add_argument("--samples", type=int, default=200)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--limit", type=int, default=None, help="first N frames only")
    ap.add_argument("--no-depth", action="store_true", help="skip the depth / mesh comparison")
    ap.add_argument("--json", type=Path, default=None)
    ap.add_argument("--figure", type=Path, default=None, help="write one frame's per-object export as a PNG")
    ap.add_argument("--figure-frame", default="0015", help="frame name for --figure")
    args = ap.parse_args(argv)
    try:
        import torch

        torch.set_num_threads(1)
    except ImportError:  # pragma: no cover
        pass
    from depthkit.datasets import open_dataset
    from depthkit.errors import DepthkitError

    try:
        dataset = open_dataset(args.data, limit=args.limit)
        if args.figure is not None:
            item = next((s for s in dataset if s.name == args.figure_frame), dataset[0])
            draw_figure(item, args.samples, args.seed, args.figure)
            print(f"objects: wrote {args.figure}", file=sys.stderr)
        seg_rows = run_segmenters(dataset, args.samples, args.seed)
        depth_rows = {} if args.no_depth else run_depth(dataset, args.samples, args.seed)
    except DepthkitError as err:
        print(f"objects: error: {err}", file=sys.stderr)
        return err.exit_code
    subsets = {"all frames": lambda n: True, "tuned-on frames": lambda n: n in TUNED_ON,
               "held-out frames": lambda n: n not in TUNED_ON}
    summary: dict[str, dict[str, dict]] = {}
    for subset, keep in subsets.items():
        part = {name: [r for r in rows if keep(r["frame"])] for name, rows in seg_rows.items()}
        if all(part.values()):
            summary[f"{subset} ({len(part['objects'])})"] = {
                name: summarise(rs, named=name != "felzenszwalb" and name != "geometric") for name, rs in part.items()}
    print(f"## Segments against label13 objects ({len(dataset)} frames, {args.samples} samples, seed {args.seed})")
    print(markdown_segments(summary))
    print(f"\n## Floor and ceiling normals ({DIAGNOSED})\n")
    print(markdown_normals(seg_rows[DIAGNOSED]))
    if depth_rows:
        print(f"\n## Depth and meshes ({len(dataset)} frames, per-image means)\n")
        print(markdown_depth(depth_rows))
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps({"data": args.data, "samples": args.samples, "seed": args.seed,
                                         "tuned_on": list(TUNED_ON), "summary": summary,
                                         "segment_rows": seg_rows, "depth_rows": depth_rows}, indent=1))
        print(f"objects: wrote {args.json}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
