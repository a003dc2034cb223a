"""Speed of the mesh path, every pipeline side by side in one run (issue 13's "must show").

    .venv/bin/python benchmarks/speed.py [--data ../shared/data/nyu_depth_v2] [--limit N] [--limit-large N]
                                         [--baseline REF|none] [--growth-frames N] [--no-growth]
                                         [--repeat-large N] [--json PATH] [--plot PATH]

Pipelines (built from the shipped files, so the benchmark follows them):
- `nyu`: `samples/nyu.yaml` (felzenszwalb + guided, no meshes);
- `nyu+mesh`: the same + project.pinhole → triangulate.grid → deform.smd → rasterize.raycast;
- `ednet`: `samples/nyu-ednet.yaml` (EDNet + SMD);
- `paper`: the paper-style path with the same EDNet: grid `step: 1`; smd `align: none,
  sampleless: keep, snap_radius: 0, on_rays: false` and full-resolution ARAP (`coarse: 0`,
  the paper has no coarse-to-fine); raycast `detail: mesh, fallback: prediction`;
- `objects`: `samples/nyu-objects.yaml` when it is there (segment.objects + guided + the mesh
  chain); the old code has no `segment.objects`, so its old-code row runs this code's segment
  and predict stages and hands the frame to the old code for the mesh stages.

Sections:
1. Per-stage CPU seconds per frame and accuracy (per-image mean MAE / RMSE over gt > 0) on
   the curated NYU frames: at 304×228 (Ma et al. protocol, 200 samples, seed 0) and at
   640×480 (`protocol none`, 500 samples). Frame after frame, every pipeline runs in turn,
   so they share the machine's load; ratios come from the same run. At 640×480 (8 frames) each
   (frame, pipeline, code) runs `--repeat-large` times (default 2) back to back and the least
   CPU time counts, as `timeit` takes the minimum (runs over 3 s, the paper path, once): on 8 frames one
   disturbed run moved a pipeline's mean by up to 10 % (two identical segment + predict fronts measured 0.593
   and 0.655 s).
2. Before/after: the same pipelines on the *old code* (`--baseline REF`, default the main
   commit before issue 13's work), extracted with `git archive` into a temporary folder and
   run in a worker process that takes the same frames in turn with this one (interleaved:
   each frame goes to both before the next). Reported: old vs new CPU seconds, MAE, and the
   largest per-pixel depth difference between the two outputs. For `ednet`, `paper` and
   `objects` the old code cannot run the first stages (the shipped EDNet takes the guided prior;
   no `segment.objects`), so this code runs them and the old code gets the frame for the mesh stages.
3. Growth of the cost (new code): 50 → 5,000 samples at 640×480, and 0.25 → 4 megapixels
   (the NYU frames resized; 500 samples), on the first `--growth-frames` frames: a table,
   log-log slopes per stage and a log-log plot PNG (`--plot`). The paper path stops at 0.5 MP
   (its full-resolution ARAP grows faster than linearly and needs minutes beyond that).

Timings: process CPU seconds (`time.process_time`, less noisy on the shared machine) and
wall seconds beside them; the 1-minute load average is recorded. The first frame of each
pipeline is run once untimed (imports, compiled kernels, model load). Progress on stderr.
"""
from __future__ import annotations

import argparse
import json
import os
import pickle
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]

#: The main commit before issue 13's speed work: the "old code" of the before/after comparison.
BASELINE_REF = "2873917"

MESH_CHAIN = [
    {"stage": "project", "plugin": "pinhole"},
    {"stage": "triangulate", "plugin": "grid"},
    {"stage": "deform", "plugin": "smd", "params": {"iterations": 10}},
    {"stage": "rasterize", "plugin": "raycast"},
]
PAPER_SMD = {"align": "none", "sampleless": "keep", "snap_radius": 0.0, "on_rays": False}
#: parameters the old code does not know (dropped for the baseline worker)
NEW_PARAMS = {("deform", "smd"): ("coarse",)}


def log(msg: str) -> None:
    print(f"speed: {msg}", file=sys.stderr, flush=True)


def read_stages(path: Path) -> list[dict]:
    import yaml

    data = yaml.safe_load(path.read_text())
    return [dict(s) for s in (data["stages"] if isinstance(data, dict) else data)]


def pipelines(checkpoint: str | None) -> dict[str, list[dict]]:
    """{name: stage list} of the four pipelines (see the module docstring)."""
    nyu = read_stages(REPO / "samples" / "nyu.yaml")
    ednet = read_stages(REPO / "samples" / "nyu-ednet.yaml")
    if checkpoint:
        for s in ednet:
            if s["stage"] == "predict" and s["plugin"] in ("ednet", "ma"):
                s["params"] = {**s.get("params", {}), "checkpoint": checkpoint}
    paper = []
    for s in ednet:
        s = {**s, "params": dict(s.get("params") or {})}
        if s["stage"] == "triangulate":
            s["params"]["step"] = 1
        elif s["stage"] == "deform":
            s["params"].update(PAPER_SMD, coarse=0)
        elif s["stage"] == "rasterize":
            s["params"].update(detail="mesh", fallback="prediction")
        paper.append(s)
    out = {"nyu": nyu, "nyu+mesh": nyu + [dict(s) for s in MESH_CHAIN], "ednet": ednet, "paper": paper}
    if (REPO / "samples" / "nyu-objects.yaml").exists():
        out["objects"] = read_stages(REPO / "samples" / "nyu-objects.yaml")
    return out


#: pipelines whose first stages the old code lacks: those run here, the old code gets the frame after them
#: (labels, prediction) and runs the rest, so the comparison is of the mesh stages. The old code has no
#: `segment.objects`, and cannot load the shipped EDNet since it takes the guided prior (issue 14):
#: segment + guided + ednet run here for `ednet` and `paper`; felzenszwalb + guided + objects for `objects`:
#: every stage before the first mesh stage (`shared_front`).
SHARED_FRONT = ("objects", "ednet", "paper")
#: pipelines left out of the growth section (the object segmenter's own growth is benchmarks/objects.py's)
GROWTH_SKIP = ("objects",)


def shared_front(name: str, stages: list[dict]) -> int:
    """How many leading stages this code runs for the old code: those before `project` (0 if none shared)."""
    if name not in SHARED_FRONT:
        return 0
    return next((i for i, s in enumerate(stages) if s["stage"] == "project"), 0)



def for_old_code(stages: list[dict]) -> list[dict]:
    """The stage list without parameters that the old code does not know."""
    out = []
    for s in stages:
        drop = NEW_PARAMS.get((s["stage"], s["plugin"]), ())
        out.append({**s, "params": {k: v for k, v in (s.get("params") or {}).items() if k not in drop}})
    return out


# ---- running one frame (the same code runs in this process and in the old-code worker) -------------
def build(stages: list[dict], available):
    from depthkit.pipeline import Pipeline

    return Pipeline.from_data(stages).build(available)


def run_frame(frame, plugins) -> dict:
    """Run the plugins in order; per-stage CPU and wall seconds, the result depth."""
    stages: dict[str, list[float]] = {}
    c_all, w_all = time.process_time(), time.perf_counter()
    for p in plugins:
        c0, w0 = time.process_time(), time.perf_counter()
        p(frame)
        stages[p.qualified_name()] = [time.process_time() - c0, time.perf_counter() - w0]
    return {"stages": stages, "cpu": time.process_time() - c_all, "wall": time.perf_counter() - w_all,
            "depth": frame.result_depth(), "deform": frame.log.get("deform", {})}


def frame_inputs(frame) -> dict:
    k = frame.intrinsics
    return {"rgb": frame.rgb, "sparse": frame.sparse, "gt": frame.gt, "name": frame.name,
            "k": (k.fx, k.fy, k.cx, k.cy, k.width, k.height), "labels": frame.labels, "depth_pred": frame.depth_pred}


def make_frame(inputs: dict):
    from depthkit.camera import Intrinsics
    from depthkit.frame import Frame

    frame = Frame(rgb=inputs["rgb"], sparse=inputs["sparse"], intrinsics=Intrinsics(*inputs["k"]), gt=inputs["gt"],
                  name=inputs["name"])
    if inputs.get("labels") is not None:
        frame.set_labels(inputs["labels"])
    if inputs.get("depth_pred") is not None:
        frame.set_depth_pred(inputs["depth_pred"])
    return frame


# ---- the old-code worker ------------------------------------------------------------------------------
def _isolate(root: Path) -> None:
    """Make `import depthkit` (and depthkit.plugins / depthkit.cli) load the tree at `root`."""
    import importlib.abc
    import importlib.util

    sys.meta_path[:] = [f for f in sys.meta_path if "editable" not in type(f).__module__.lower()
                        and "editable" not in getattr(f, "__name__", "").lower()]
    places = {"depthkit.plugins": root / "plugins", "depthkit.cli": root / "cli", "depthkit": root / "depthkit"}

    class OldTree(importlib.abc.MetaPathFinder):
        def find_spec(self, name, path=None, target=None):
            if name != "depthkit" and not name.startswith("depthkit."):
                return None
            for prefix in ("depthkit.plugins", "depthkit.cli", "depthkit"):
                if name == prefix or name.startswith(prefix + "."):
                    rest = name[len(prefix):].lstrip(".").split(".") if name != prefix else []
                    base = places[prefix].joinpath(*rest)
                    if (base / "__init__.py").exists():
                        return importlib.util.spec_from_file_location(name, base / "__init__.py",
                                                                      submodule_search_locations=[str(base)])
                    if base.with_suffix(".py").exists():
                        return importlib.util.spec_from_file_location(name, base.with_suffix(".py"))
                    return None
            return None

    sys.meta_path.insert(0, OldTree())


def worker(root: str) -> int:
    """Serve (command, ...) requests pickled on stdin with the code at `root`; answers pickled on stdout."""
    _isolate(Path(root))
    import depthkit  # noqa: F401  (OpenBLAS single-threaded before numpy does work)
    # isort: split
    import importlib.util

    mode = os.environ.get("DEPTHKIT_SPEED_KERNELS", "auto")
    if importlib.util.find_spec("depthkit.kernels") is not None:  # old code with compiled kernels: the same mode
        from depthkit import kernels

        kernels.use_compiled({"compiled": True, "numpy": False, "auto": None}[mode])
    try:
        import torch

        torch.set_num_threads(1)
    except ImportError:  # pragma: no cover
        pass
    src, dst = sys.stdin.buffer, sys.stdout.buffer
    built: dict = {}
    while True:
        try:
            cmd, name, payload = pickle.load(src)
        except EOFError:
            return 0
        try:
            if cmd == "run":
                frame = make_frame(payload["frame"])
                if name not in built:
                    built[name] = build(payload["stages"], frame.available())
                answer = run_frame(frame, built[name])
                answer.pop("deform", None)
            else:
                answer = {"root": str(depthkit.__file__)}
        except Exception as err:  # noqa: BLE001  (reported to the driver, which marks the row n/a)
            answer = {"error": f"{type(err).__name__}: {err}"}
        pickle.dump(answer, dst)
        dst.flush()


class OldCode:
    """The baseline worker process (None-safe: `.run` returns None when there is none)."""

    def __init__(self, ref: str, kernels_mode: str = "auto"):
        """`kernels_mode`: compiled, numpy or auto, for old code that has `depthkit.kernels` (as this process)."""
        self.ref = ref
        self.tmp = tempfile.TemporaryDirectory(prefix="depthkit-baseline-")
        tar = subprocess.run(["git", "-C", str(REPO), "archive", ref], capture_output=True, check=True).stdout
        subprocess.run(["tar", "-x", "-C", self.tmp.name], input=tar, check=True)
        env = dict(os.environ, OMP_NUM_THREADS="1", DEPTHKIT_SPEED_KERNELS=kernels_mode)
        self.proc = subprocess.Popen([sys.executable, str(Path(__file__).resolve()), "--worker", self.tmp.name],
                                     stdin=subprocess.PIPE, stdout=subprocess.PIPE, env=env)
        info = self.ask("info", "", None)
        log(f"old code ({ref}) from {info.get('root')}")

    def ask(self, cmd: str, name: str, payload):
        pickle.dump((cmd, name, payload), self.proc.stdin)
        self.proc.stdin.flush()
        return pickle.load(self.proc.stdout)

    def run(self, name: str, stages: list[dict], frame) -> dict:
        return self.ask("run", name, {"stages": for_old_code(stages), "frame": frame_inputs(frame)})

    def close(self) -> None:
        self.proc.stdin.close()
        self.proc.wait(timeout=60)
        self.tmp.cleanup()


# ---- section 1 + 2: per-stage seconds, accuracy, before/after ------------------------------------------
def stage_kind(qualified: str) -> str:
    return qualified.split(".")[0]


#: A (frame, pipeline, code) whose first run takes longer than this (CPU seconds) is not repeated.
REPEAT_MAX_SECONDS = 3.0


def compare_run(dataset, samples: int, pipes: dict, old: OldCode | None, label: str, repeat: int = 1) -> dict:
    """Every pipeline (new, and old when given) on every frame in turn; per-pipeline summaries.

    With `repeat` > 1 each (frame, pipeline, code) is run that many times back to back and the run
    with the least CPU time counts (its per-stage times with it): the least disturbed by the rest of
    the machine, as `timeit` takes the minimum. The depth is the same every time.
    """
    from depthkit.metrics import compute_metrics

    rows: dict[str, dict] = {}
    built: dict = {}
    first = dataset[0].to_frame(samples=samples, seed=0)
    for name, stages in pipes.items():  # warm-up, untimed
        built[name] = build(stages, first.available())
        run_frame(dataset[0].to_frame(samples=samples, seed=0), built[name])
        if old is not None:
            frame = dataset[0].to_frame(samples=samples, seed=0)
            front = shared_front(name, stages)
            run_frame(frame, built[name][:front])
            old.run(name, stages[front:], frame)
    t0 = time.perf_counter()
    for i, item in enumerate(dataset):
        for name, stages in pipes.items():
            for side in ("new", "old"):
                if side == "old" and old is None:
                    continue
                front = shared_front(name, stages)
                best = None
                for _ in range(max(1, repeat)):
                    frame = item.to_frame(samples=samples, seed=0)
                    if side == "new":
                        res = run_frame(frame, built[name])
                    elif front:
                        head = run_frame(frame, built[name][:front])
                        res = old.run(name, stages[front:], frame)
                        if "error" not in res:
                            res["stages"] = {**head["stages"], **res["stages"]}
                            res["cpu"] += head["cpu"]
                            res["wall"] += head["wall"]
                    else:
                        res = old.run(name, stages, frame)
                    if "error" in res:
                        break
                    if best is None or res["cpu"] < best["cpu"]:
                        best = res
                    if res["cpu"] > REPEAT_MAX_SECONDS:  # a long run is one sample already (the paper path)
                        break
                res = res if "error" in res else best
                row = rows.setdefault(f"{name}/{side}", {"frames": 0, "stages": {}, "cpu": 0.0, "wall": 0.0,
                                                         "mae": [], "rmse": [], "arap": 0.0, "error": None})
                if "error" in res:
                    row["error"] = res["error"]
                    continue
                row["frames"] += 1
                row["cpu"] += res["cpu"]
                row["wall"] += res["wall"]
                row["arap"] += float(res.get("deform", {}).get("arap_seconds", 0.0))
                for q, (c, w) in res["stages"].items():
                    acc = row["stages"].setdefault(stage_kind(q), [0.0, 0.0])
                    acc[0] += c
                    acc[1] += w
                m = compute_metrics(res["depth"], frame.gt)
                row["mae"].append(m["mae"])
                row["rmse"].append(m["rmse"])
                if side == "old":
                    new = rows[f"{name}/new"]
                    d = np.abs(res["depth"].astype(np.float64) - new.setdefault("_last_depth", res["depth"]))
                    row.setdefault("max_abs_diff", 0.0)
                    row["max_abs_diff"] = max(row["max_abs_diff"], float(d.max()))
                    row.setdefault("changed_pixels", 0)
                    row["changed_pixels"] += int(np.count_nonzero(d > 1e-6))
                    row.setdefault("pixels", 0)
                    row["pixels"] += d.size
                else:
                    row["_last_depth"] = res["depth"].astype(np.float64)
        log(f"{label}: frame {i + 1}/{len(dataset)} ({item.name}) {time.perf_counter() - t0:.0f} s, "
            f"load {os.getloadavg()[0]:.1f}")
    out = {}
    for key, row in rows.items():
        n = max(row["frames"], 1)
        out[key] = {"frames": row["frames"], "cpu": row["cpu"] / n, "wall": row["wall"] / n,
                    "stages_cpu": {k: v[0] / n for k, v in row["stages"].items()},
                    "stages_wall": {k: v[1] / n for k, v in row["stages"].items()},
                    "arap_seconds": row["arap"] / n,
                    "mae": float(np.mean(row["mae"])) if row["mae"] else None,
                    "rmse": float(np.mean(row["rmse"])) if row["rmse"] else None,
                    "error": row["error"]}
        for k in ("max_abs_diff", "changed_pixels", "pixels"):
            if k in row:
                out[key][k] = row[k]
    return out


STAGE_ORDER = ("segment", "edge", "predict", "project", "triangulate", "deform", "rasterize")


def stage_table(title: str, res: dict) -> str:
    kinds = [k for k in STAGE_ORDER if any(k in r["stages_cpu"] for r in res.values())]
    head = ("| pipeline | code | " + " | ".join(kinds) + " | total CPU s | wall s | MAE | RMSE |\n"
            "|---|---|" + "---|" * len(kinds) + "---|---|---|---|")
    lines = [f"### {title}", "", "Per-stage CPU seconds per frame.", "", head]
    for key, r in res.items():
        name, side = key.split("/")
        if r["error"] and not r["frames"]:
            lines.append(f"| {name} | {side} | " + " | ".join("–" for _ in kinds) + f" | n/a ({r['error']}) | | | |")
            continue
        cells = [f"{r['stages_cpu'][k]:.3f}" if k in r["stages_cpu"] else "–" for k in kinds]
        lines.append(f"| {name} | {side} | " + " | ".join(cells) +
                     f" | **{r['cpu']:.3f}** | {r['wall']:.3f} | {r['mae']:.4f} | {r['rmse']:.4f} |")
    return "\n".join(lines)


def ratios(res: dict) -> dict:
    """The issue's target ratios (new code) and the before/after changes."""
    def cpu(k):
        return res[k]["cpu"] if k in res and res[k]["frames"] else None

    out = {}
    if cpu("nyu/new") and cpu("nyu+mesh/new"):
        out["mesh_path_over_nyu"] = cpu("nyu+mesh/new") / cpu("nyu/new")
    if cpu("ednet/new") and cpu("paper/new"):
        out["paper_over_ednet"] = cpu("paper/new") / cpu("ednet/new")
        out["ednet_mae_minus_paper_mae"] = res["ednet/new"]["mae"] - res["paper/new"]["mae"]
    if cpu("nyu/old") and cpu("nyu+mesh/old"):
        out["old_mesh_path_over_nyu"] = cpu("nyu+mesh/old") / cpu("nyu/old")
    if cpu("ednet/old") and cpu("paper/old"):
        out["old_paper_over_ednet"] = cpu("paper/old") / cpu("ednet/old")
    for name in ("nyu", "nyu+mesh", "ednet", "paper", "objects"):
        if cpu(f"{name}/old") and cpu(f"{name}/new"):
            out[f"{name}_speedup"] = cpu(f"{name}/old") / cpu(f"{name}/new")
            out[f"{name}_mae_change"] = res[f"{name}/new"]["mae"] / res[f"{name}/old"]["mae"] - 1.0
    return out


def before_after_table(title: str, res: dict) -> str:
    lines = [f"### {title}", "", "| pipeline | old CPU s | new CPU s | speed-up | old MAE | new MAE | MAE change | "
             "largest per-pixel |Δ depth| m | pixels changed > 1 µm |", "|---|---|---|---|---|---|---|---|---|"]
    for name in ("nyu", "nyu+mesh", "ednet", "paper", "objects"):
        o, n = res.get(f"{name}/old"), res.get(f"{name}/new")
        if not o or not n or not o["frames"] or not n["frames"]:
            continue
        share = o.get("changed_pixels", 0) / max(o.get("pixels", 1), 1)
        lines.append(f"| {name} | {o['cpu']:.3f} | {n['cpu']:.3f} | {o['cpu'] / n['cpu']:.2f}× | {o['mae']:.5f} | "
                     f"{n['mae']:.5f} | {100 * (n['mae'] / o['mae'] - 1):+.3f} % | {o.get('max_abs_diff', 0):.2e} | "
                     f"{100 * share:.3f} % |")
    return "\n".join(lines)


# ---- section 3: growth ---------------------------------------------------------------------------------
def resized(sample, megapixels: float):
    """A copy of a dataset sample resized to about `megapixels` (rgb bilinear, gt nearest, intrinsics scaled)."""
    import copy

    import cv2

    from depthkit.camera import Intrinsics

    h, w = sample.gt.shape
    s = float(np.sqrt(megapixels * 1e6 / (h * w)))
    nw, nh = int(round(w * s)), int(round(h * s))
    sx, sy = nw / w, nh / h
    out = copy.copy(sample)
    out.rgb = cv2.resize(sample.rgb, (nw, nh), interpolation=cv2.INTER_AREA if s < 1 else cv2.INTER_LINEAR)
    out.gt = cv2.resize(sample.gt, (nw, nh), interpolation=cv2.INTER_NEAREST)
    out.gt_labels = None
    k = sample.intrinsics
    out.intrinsics = Intrinsics(k.fx * sx, k.fy * sy, (k.cx + 0.5) * sx - 0.5, (k.cy + 0.5) * sy - 0.5, nw, nh)
    return out


GROWTH_SAMPLES = (50, 200, 500, 2000, 5000)
GROWTH_MP = (0.25, 0.5, 1.0, 2.0, 4.0)
PAPER_MAX_MP = 0.5


def growth(dataset, pipes: dict, frames: int) -> dict:
    """CPU seconds per frame (total and per stage) against the sample count and the image size."""
    out: dict = {"samples": {}, "megapixels": {}}
    items = [dataset[i] for i in range(min(frames, len(dataset)))]
    built: dict = {}
    for axis, values in (("samples", GROWTH_SAMPLES), ("megapixels", GROWTH_MP)):
        for value in values:
            for name, stages in pipes.items():
                if name in GROWTH_SKIP or (axis == "megapixels" and name == "paper" and value > PAPER_MAX_MP):
                    continue
                acc = {"cpu": 0.0, "wall": 0.0, "stages": {}}
                for item in items:
                    sample = resized(item, value) if axis == "megapixels" else item
                    n = 500 if axis == "megapixels" else int(value)
                    frame = sample.to_frame(samples=n, seed=0)
                    if name not in built:
                        built[name] = build(stages, frame.available())
                        run_frame(sample.to_frame(samples=n, seed=0), built[name])  # warm-up
                    res = run_frame(frame, built[name])
                    acc["cpu"] += res["cpu"]
                    acc["wall"] += res["wall"]
                    for q, (c, _) in res["stages"].items():
                        acc["stages"][stage_kind(q)] = acc["stages"].get(stage_kind(q), 0.0) + c
                k = len(items)
                out[axis].setdefault(name, {})[value] = {"cpu": acc["cpu"] / k, "wall": acc["wall"] / k,
                                                         "stages": {s: c / k for s, c in acc["stages"].items()},
                                                         "pixels": int(frame.gt.size)}
                log(f"growth {axis}={value} {name}: {acc['cpu'] / k:.3f} CPU s/frame")
    return out


def slope(xs, ys) -> float:
    """Least-squares slope of log y against log x."""
    lx, ly = np.log(np.asarray(xs, float)), np.log(np.maximum(np.asarray(ys, float), 1e-6))
    return float(np.polyfit(lx, ly, 1)[0]) if len(lx) >= 2 else float("nan")


def growth_tables(g: dict) -> str:
    lines = []
    for axis, unit in (("samples", "samples (640×480)"), ("megapixels", "megapixels (500 samples)")):
        values = GROWTH_SAMPLES if axis == "samples" else GROWTH_MP
        lines += [f"### Growth with {unit}: CPU s per frame, and the log-log slope (1 = linear)", "",
                  "| pipeline | " + " | ".join(str(v) for v in values) + " | slope | slope per stage |",
                  "|---|" + "---|" * len(values) + "---|---|"]
        for name, by in g[axis].items():
            xs = [v for v in values if v in by]
            x_for_slope = [by[v]["pixels"] for v in xs] if axis == "megapixels" else xs
            cells = [f"{by[v]['cpu']:.3f}" if v in by else "–" for v in values]
            kinds = [k for k in STAGE_ORDER if k in by[xs[0]]["stages"]]
            per = ", ".join(f"{k} {slope(x_for_slope, [by[v]['stages'].get(k, 0.0) for v in xs]):.2f}" for k in kinds)
            lines.append(f"| {name} | " + " | ".join(cells)
                         + f" | {slope(x_for_slope, [by[v]['cpu'] for v in xs]):.2f} | {per} |")
        lines.append("")
    return "\n".join(lines)


def plot_growth(g: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2))
    for ax, axis, xlabel in ((axes[0], "samples", "sparse samples (640×480)"),
                             (axes[1], "megapixels", "megapixels (500 samples)")):
        for name, by in g[axis].items():
            xs = sorted(by)
            ax.loglog(xs, [by[x]["cpu"] for x in xs], "o-", label=name)
        xs = np.array(sorted(next(iter(g[axis].values()))))
        ref = next(iter(g[axis].values()))[xs[0]]["cpu"]
        ax.loglog(xs, ref * xs / xs[0], "k:", label="linear (slope 1)")
        ax.set_xlabel(xlabel)
        ax.set_ylabel("CPU s per frame")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=8)
    fig.suptitle("depthkit: cost growth per pipeline (log-log)")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


# ---- main ------------------------------------------------------------------------------------------------
def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", default=str(REPO.parent / "shared" / "data" / "nyu_depth_v2"))
    ap.add_argument("--limit", type=int, default=None, help="first N frames at 304×228 (default all)")
    ap.add_argument("--limit-large", type=int, default=8,
                    help="first N frames at 640×480 (default 8: the paper path takes ~15 s a frame there)")
    ap.add_argument("--baseline", default=BASELINE_REF, help="git ref of the old code, or 'none'")
    ap.add_argument("--growth-frames", type=int, default=1, help="frames per growth point (default 1)")
    ap.add_argument("--no-growth", action="store_true")
    ap.add_argument("--json", type=Path, default=None)
    ap.add_argument("--plot", type=Path, default=None, help="growth plot PNG (default beside --json, else out/)")
    ap.add_argument("--only", default=None, help="comma-separated pipelines (default: all four)")
    ap.add_argument("--skip-large", action="store_true", help="no 640×480 section")
    ap.add_argument("--repeat-large", type=int, default=2,
                    help="runs of each 640×480 (frame, pipeline, code); the least CPU counts (default 2)")
    ap.add_argument("--kernels", choices=("compiled", "numpy", "auto"), default="compiled",
                    help="depthkit.kernels in this process: compiled (default, as batch/evaluate run), "
                         "numpy twins, or auto (as a single `depthkit run`)")
    ap.add_argument("--worker", default=None, help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.worker:
        return worker(args.worker)
    os.environ.setdefault("OMP_NUM_THREADS", "1")  # as in the worker: the same torch kernels on both sides
    sys.path.insert(0, str(REPO))
    import depthkit  # noqa: F401  (first, before torch loads numpy)
    # isort: split
    import torch

    from depthkit import kernels

    kernels.use_compiled({"compiled": True, "numpy": False, "auto": None}[args.kernels])
    torch.set_num_threads(1)
    from depthkit.datasets import open_dataset
    from depthkit.models.inference import SHIPPED_EDNET

    pipes = pipelines(str(SHIPPED_EDNET))
    if args.only:
        pipes = {k: v for k, v in pipes.items() if k in args.only.split(",")}
    old = None if args.baseline == "none" else OldCode(args.baseline, args.kernels)
    t_start = time.perf_counter()
    report: dict = {"baseline": args.baseline, "ednet_checkpoint": str(SHIPPED_EDNET.relative_to(REPO)),
                    "pipelines": pipes, "kernels": args.kernels, "load_average_start": os.getloadavg()[0]}
    md = ["## depthkit speed (benchmarks/speed.py)", ""]
    try:
        small = open_dataset(args.data, protocol="auto", limit=args.limit)
        res = compare_run(small, 200, pipes, old, "304x228")
        report["304x228"] = {"samples": 200, "frames": len(small), "results": res, "ratios": ratios(res)}
        if not args.skip_large:
            n_large = min(args.limit_large, args.limit) if args.limit else args.limit_large
            large = open_dataset(args.data, protocol="none", limit=n_large)
            res_l = compare_run(large, 500, pipes, old, "640x480", repeat=args.repeat_large)
            report["640x480"] = {"samples": 500, "frames": len(large), "repeat": args.repeat_large, "results": res_l,
                                 "ratios": ratios(res_l)}
    finally:
        if old is not None:
            old.close()
    for key in ("304x228", "640x480"):
        if key not in report:
            continue
        part = report[key]
        best = f", the least CPU of {part['repeat']} runs each" if part.get("repeat", 1) > 1 else ""
        md += [stage_table(f"{key.replace('x', '×')}, {part['samples']} samples, {part['frames']} frames{best}",
                           part["results"]), ""]
        if old is not None:
            md += [before_after_table(f"Before/after at {key.replace('x', '×')} (old code = {args.baseline})",
                                      part["results"]), ""]
        md += ["| ratio | value |", "|---|---|"] + [f"| {k} | {v:.4f} |" for k, v in part["ratios"].items()] + [""]
    if not args.no_growth:
        g = growth(open_dataset(args.data, protocol="none", limit=args.growth_frames), pipes, args.growth_frames)
        report["growth"] = g
        md += [growth_tables(g)]
        plot = args.plot or ((args.json.with_suffix(".png")) if args.json else REPO / "out" / "speed_growth.png")
        plot_growth(g, plot)
        md += [f"Growth plot: `{plot}`", ""]
        report["plot"] = str(plot)
    report["load_average_end"] = os.getloadavg()[0]
    report["benchmark_seconds"] = time.perf_counter() - t_start
    print("\n".join(md))
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(report, indent=1, default=float) + "\n")
        log(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
