"""Bad inputs through the real command line, one subprocess each (see test_bad_inputs.py).

Every case runs in its own folder holding a small frame (`in/`), a pipeline file, a tiny
dataset folder with a training config (`in/data/`, `in/t.yaml`), and the output of an
earlier successful run (`out/`, a depthkit folder with a manifest). A case's `setup`
writes its bad file into `in/`, its `prelude` (optional) runs an earlier depthkit command
with the same interpreter (a previous training run, a batch), its `args` build the
command after `depthkit`. The test asserts the exit code, exactly one stderr line
starting `depthkit: error:` that contains `needle`, no traceback, and that every byte
under the case folder (inputs, the earlier outputs, everything beside them) is unchanged
by the command.

Run as a script to print the Markdown table "before → now" of the issue note, e.g.
    python tests/reliability/cases.py --before /path/to/old/venv/bin/python --json out/cases.json
(see `before_now.md` for the committed table; `--before` is any interpreter with an older depthkit installed;
cases it runs for more than `--timeout` seconds are reported as such). The table also holds the runner, fuse and JSON
cases of `runner_cases.py` (Ray address probe, fused objects, --jobs cap, --on-error stop, strict
JSON), the scenarios among them as one verdict per interpreter.
"""
from __future__ import annotations

import hashlib
import json
import os
import shutil
import subprocess
import sys
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[2]
W, H = 48, 36
LINEAR = "- {stage: predict, plugin: linear}\n"
NONUTF8 = os.fsdecode(b"caf\xe9-\xff")  # a folder name that is not valid UTF-8 (legal on Linux)


# -- the folder a case runs in -------------------------------------------------------------
@dataclass
class Env:
    root: Path

    @property
    def inp(self) -> Path:
        return self.root / "in"

    @property
    def out(self) -> Path:
        return self.root / "out"

    def p(self, name: str) -> str:
        return str(self.inp / name)


def write_frame(folder: Path) -> None:
    """rgb.png, gt.png (mm), sparse.csv / sparse.png, labels.png, k.json, linear.yaml, mesh.yaml: a tilted plane."""
    from depthkit.io.images import write_depth_png, write_png

    folder.mkdir(parents=True, exist_ok=True)
    v, u = np.mgrid[0:H, 0:W]
    gt = (2.0 + 0.01 * u + 0.005 * v).astype(np.float32)
    labels = np.where(u < W // 2, 1, 2).astype(np.uint16)
    rgb = np.where(labels[..., None] == 1, [200, 60, 40], [40, 90, 210]).astype(np.uint8)
    write_png(folder / "rgb.png", rgb)
    write_depth_png(folder / "gt.png", gt)
    write_png(folder / "labels.png", labels)
    sparse = np.zeros((H, W), np.float32)
    pts = [(x, y) for y in range(2, H, 5) for x in range(3, W, 6)]
    for x, y in pts:
        sparse[y, x] = gt[y, x]
    write_depth_png(folder / "sparse.png", sparse)
    (folder / "sparse.csv").write_text("u,v,depth\n" + "".join(f"{x},{y},{gt[y, x]:.4f}\n" for x, y in pts))
    (folder / "k.json").write_text(json.dumps({"fx": 40.0, "fy": 40.0, "cx": W / 2 - 0.5, "cy": H / 2 - 0.5,
                                               "width": W, "height": H}))
    (folder / "linear.yaml").write_text(LINEAR)
    write_dataset(folder / "data")
    (folder / "t.yaml").write_text(TRAIN_CONFIG)
    (folder / "mesh.yaml").write_text(
        "- {stage: segment, plugin: labels}\n- {stage: predict, plugin: linear}\n- {type: project.pinhole}\n"
        "- {stage: triangulate, plugin: grid}\n- {stage: deform, plugin: smd, params: {iterations: 2}}\n"
        "- {stage: rasterize, plugin: raycast}\n")


def run_args(env: Env, pipeline: str | None = None, out: str | None = None, **override: str) -> list[str]:
    """`run PIPELINE --rgb … --sparse … --intrinsics … --out OUT` with `override` replacing or adding options."""
    opts = {"rgb": env.p("rgb.png"), "sparse": env.p("sparse.csv"), "intrinsics": env.p("k.json")}
    opts.update(override)
    args = ["run", pipeline or env.p("linear.yaml")]
    for key, value in opts.items():
        if value is not None:
            args += [f"--{key.replace('_', '-')}", value]
    return args + ["--out", str(env.out) if out is None else out]


def tree_hash(root: Path) -> dict[str, str]:
    """{relative path: sha256, '/' or 'link:TARGET'} of everything under `root`, hidden entries included."""
    out: dict[str, str] = {}
    for dirpath, dirnames, filenames in os.walk(root):
        for name in dirnames:
            out[os.path.relpath(os.path.join(dirpath, name), root)] = "/"
        for name in filenames:
            p = os.path.join(dirpath, name)
            if os.path.islink(p):
                out[os.path.relpath(p, root)] = "link:" + os.readlink(p)
                continue
            with open(p, "rb") as fh:
                out[os.path.relpath(p, root)] = hashlib.sha256(fh.read()).hexdigest()
    return out


def write_dataset(folder: Path, frames: int = 4) -> None:
    """A frame-folder dataset (rgb/, depth/ in mm, intrinsics.json; no sparse input of its own) of tilted planes."""
    from depthkit.io.images import write_depth_png, write_png

    (folder / "rgb").mkdir(parents=True, exist_ok=True)
    (folder / "depth").mkdir(exist_ok=True)
    v, u = np.mgrid[0:H, 0:W]
    for i in range(frames):
        write_png(folder / "rgb" / f"{i:04d}.png",
                  np.dstack([u * 5 % 256, v * 7 % 256, np.full_like(u, 40 * i)]).astype(np.uint8))
        write_depth_png(folder / "depth" / f"{i:04d}.png", (2.0 + 0.01 * u + 0.005 * v + 0.1 * i).astype(np.float32))
    (folder / "intrinsics.json").write_text(json.dumps({"fx": 40.0, "fy": 40.0, "cx": W / 2 - 0.5, "cy": H / 2 - 0.5,
                                                        "width": W, "height": H, "depth_scale": 1000}))


#: A training run of a few seconds on `in/data` (one batch, no validation); `data` is relative to the config.
TRAIN_CONFIG = ("data: data\nmodel: {name: ednet, base_width: 4}\nloss: l1\nedges: null\ncrop: [32, 24]\n"
                "batch_size: 2\n"
                "epochs: 1\nmax_batches: 1\nval_fraction: 0.0\nprogress: false\ndevice: cpu\nsamples: 20\n"
                "val_samples: 20\naugment: false\n")


# -- helpers that write bad files ----------------------------------------------------------
def text(name: str, content: str | bytes) -> Callable[[Env], None]:
    def setup(env: Env) -> None:
        data = content.encode() if isinstance(content, str) else content
        (env.inp / name).write_bytes(data)
    return setup


def npy(name: str, array: np.ndarray) -> Callable[[Env], None]:
    def setup(env: Env) -> None:
        np.save(env.inp / name, array, allow_pickle=True)
    return setup


def png(name: str, array: np.ndarray) -> Callable[[Env], None]:
    def setup(env: Env) -> None:
        from depthkit.io.images import write_png

        write_png(env.inp / name, array)
    return setup


def truncated_png(env: Env) -> None:
    data = (env.inp / "rgb.png").read_bytes()
    (env.inp / "cut.png").write_bytes(data[: len(data) // 2])


def sparse_depths(value: float) -> np.ndarray:
    a = np.zeros((H, W), np.float32)
    a[5, 5], a[10, 20], a[20, 30] = 2.0, 2.5, value
    return a


def k_json(**fields) -> str:
    base = {"fx": 40.0, "fy": 40.0, "cx": W / 2 - 0.5, "cy": H / 2 - 0.5, "width": W, "height": H}
    base.update(fields)
    return json.dumps({k: v for k, v in base.items() if v is not None})


def open3d_k(matrix) -> str:
    return json.dumps({"width": W, "height": H, "intrinsic_matrix": matrix})


def huge_frame(env: Env) -> None:
    """A 4000x3000 RGB (compresses to a few kB) with matching intrinsics."""
    from depthkit.io.images import write_png

    write_png(env.inp / "huge.png", np.zeros((3000, 4000, 3), np.uint8))
    (env.inp / "huge_k.json").write_text(json.dumps({"fx": 3000.0, "fy": 3000.0, "cx": 1999.5, "cy": 1499.5,
                                                     "width": 4000, "height": 3000}))
    (env.inp / "huge.csv").write_text("u,v,depth\n10,10,2\n2000,1500,3\n3900,2900,4\n")


def tiny_frame(env: Env) -> None:
    from depthkit.io.images import write_png

    write_png(env.inp / "one.png", np.full((1, 1, 3), 9, np.uint8))
    (env.inp / "one_k.json").write_text(json.dumps({"fx": 1.0, "fy": 1.0, "cx": 0.0, "cy": 0.0, "width": 1,
                                                    "height": 1}))
    (env.inp / "one.csv").write_text("u,v,depth\n0,0,2\n")


def nonutf8_inputs(env: Env) -> None:
    folder = env.inp / NONUTF8
    folder.mkdir()
    for name in ("rgb.png", "k.json"):
        shutil.copy2(env.inp / name, folder / name)
    (folder / "bad.csv").write_text("u,v,depth\n1,1,nan\n")


def foreign_out(env: Env) -> None:
    (env.root / "photos").mkdir()
    (env.root / "photos" / "holiday.jpg").write_bytes(b"\xff\xd8 irreplaceable")


def out_file(env: Env) -> None:
    (env.root / "afile").write_text("x")


def chattr(path: Path, flag: str) -> bool:
    if os.geteuid() != 0:
        path.chmod(0o555 if flag == "+i" else 0o755)
        return True
    return subprocess.run(["chattr", flag, str(path)], capture_output=True).returncode == 0


def readonly_parent(env: Env) -> None:
    (env.root / "ro").mkdir()
    if not chattr(env.root / "ro", "+i"):
        raise NotImplementedError("cannot make a folder read-only here")


def readonly_objects(env: Env) -> None:
    (env.out / "objects").mkdir(exist_ok=True)
    if not chattr(env.out / "objects", "+i"):
        raise NotImplementedError("cannot make a folder read-only here")


def undo_readonly(env: Env) -> None:
    for p in (env.root / "ro", env.out / "objects"):
        if p.exists():
            chattr(p, "-i")


# -- the cases -------------------------------------------------------------------------------
@dataclass
class Case:
    id: str
    args: Callable[[Env], list[str]]
    code: int
    needle: str = ""
    setup: Callable[[Env], None] | None = None
    what: str = ""  # for the table: the bad input in words
    cwd: str = "in"  # where the command runs, relative to the case folder ("" = the case folder itself)
    teardown: Callable[[Env], None] | None = field(default=None, repr=False)
    #: an earlier depthkit command (run by the same interpreter, in `cwd`, before the case folder is hashed)
    prelude: Callable[[Env], list[str]] | None = field(default=None, repr=False)
    #: accepted cases: the command must leave every byte under the case folder as it was
    unchanged: bool = False


def R(**kw) -> Callable[[Env], list[str]]:
    """run_args with values that may name files in in/ (a value starting with '@')."""
    def build(env: Env) -> list[str]:
        resolved = {k: (env.p(v[1:]) if isinstance(v, str) and v.startswith("@") else v) for k, v in kw.items()}
        pipeline = resolved.pop("pipeline", None)
        out = resolved.pop("out", None)
        return run_args(env, pipeline, out, **resolved)
    return build


S = "@bad.csv"
CASES: list[Case] = [
    # RGB
    Case("rgb-missing", R(rgb="@nope.png"), 1, "RGB image file not found", what="RGB file missing"),
    Case("rgb-folder", R(rgb="@."), 2, "is a folder, not a file", what="RGB path is a folder"),
    Case("rgb-empty", R(rgb="@e.png"), 1, "empty", text("e.png", b""), "RGB file empty"),
    Case("rgb-garbage", R(rgb="@g.png"), 1, "not a readable RGB image", text("g.png", b"no png here" * 9),
         "RGB bytes not an image"),
    Case("rgb-truncated", R(rgb="@cut.png"), 1, "not a readable RGB image", truncated_png,
         "RGB PNG cut in half (libpng chatter)"),
    Case("rgb-npy", R(rgb="@rgb.npy"), 1, "not a readable RGB image", npy("rgb.npy", np.zeros((H, W, 3), np.uint8)),
         "RGB given as a .npy"),
    Case("rgb-1x1", R(rgb="@one.png", intrinsics="@one_k.json", sparse="@one.csv"), 1, "at least 2x2", tiny_frame,
         "1x1 image (numpy warnings)"),
    Case("rgb-huge", R(rgb="@huge.png", intrinsics="@huge_k.json", sparse="@huge.csv"), 1, "--max-pixels", huge_frame,
         "4000x3000 image"),
    Case("rgb-nonutf8-path",
         lambda e: run_args(e, rgb=str(e.inp / NONUTF8 / "rgb.png"), intrinsics=str(e.inp / NONUTF8 / "k.json"),
                            sparse=str(e.inp / NONUTF8 / "bad.csv")), 1, "NaN", nonutf8_inputs,
         "inputs in a non-UTF-8 folder (+ a NaN sample)"),
    # sparse CSV / JSON
    Case("sparse-missing", R(sparse="@nope.csv"), 1, "not found", what="sparse file missing"),
    Case("csv-header", R(sparse=S), 1, "header", text("bad.csv", "x,y,z\n1,2,3\n"), "CSV wrong header"),
    Case("csv-two-columns", R(sparse=S), 1, "line 2", text("bad.csv", "u,v,depth\n1,2\n"), "CSV row of two numbers"),
    Case("csv-word", R(sparse=S), 1, "line 3", text("bad.csv", "u,v,depth\n1,2,3\n1,2,far\n"), "CSV cell not a number"),
    Case("csv-nan", R(sparse=S), 1, "NaN", text("bad.csv", "u,v,depth\n1,2,nan\n"), "CSV NaN depth"),
    Case("csv-inf", R(sparse=S), 1, "infinite", text("bad.csv", "u,v,depth\n1,2,inf\n"), "CSV inf depth"),
    Case("csv-negative", R(sparse=S), 1, "positive", text("bad.csv", "u,v,depth\n1,2,-3\n"), "CSV negative depth"),
    Case("csv-zero", R(sparse=S), 1, "positive", text("bad.csv", "u,v,depth\n1,2,0\n"), "CSV zero depth"),
    Case("csv-outside", R(sparse=S), 1, "outside", text("bad.csv", "u,v,depth\n1,2,3\n100,2,3\n"),
         "CSV point outside the image"),
    Case("csv-empty", R(sparse=S), 1, "no sparse points", text("bad.csv", "u,v,depth\n"), "CSV header only"),
    Case("csv-1e30", R(sparse=S), 1, "--max-depth", text("bad.csv", "u,v,depth\n1,2,3\n5,5,1e30\n"),
         "CSV depth 1e30 m"),
    Case("csv-binary", R(sparse=S), 1, "not UTF-8", text("bad.csv", bytes(range(128, 256)) * 4), "CSV binary bytes"),
    Case("csv-nul", R(sparse=S), 1, "bad.csv", text("bad.csv", "u,v,depth\n1,\x002,3\n"), "CSV with a NUL byte"),
    Case("json-invalid", R(sparse="@bad.json"), 1, "not valid JSON", text("bad.json", "[[1, 2, 3]"),
         "JSON points cut off"),
    Case("json-dict", R(sparse="@bad.json"), 1, "expected a list", text("bad.json", '{"pts": []}'),
         "JSON points without 'points'"),
    Case("json-strings", R(sparse="@bad.json"), 1, "three numbers", text("bad.json", '[["1", "2", "3"]]'),
         "JSON point of strings"),
    Case("json-huge-int", R(sparse="@bad.json"), 1, "too large", text("bad.json", "[[1, 2, " + "9" * 400 + "]]"),
         "JSON 400-digit depth"),
    Case("json-deep", R(sparse="@bad.json"), 1, "nested too deeply", text("bad.json", "[" * 100000 + "]" * 100000),
         "JSON nested 100000 deep"),
    Case("json-keys", R(sparse="@bad.json"), 1, "needs keys", text("bad.json", '[{"x": 1, "y": 2}]'),
         "JSON objects without u, v"),
    # sparse PNG / NPY
    Case("png-uint8", R(sparse="@s8.png"), 1, "uint16", png("s8.png", np.full((H, W), 3, np.uint8)),
         "sparse PNG 8-bit"),
    Case("png-size", R(sparse="@small.png"), 1, "does not match", png("small.png", np.full((10, 12), 3000, np.uint16)),
         "sparse PNG wrong size"),
    Case("png-zero", R(sparse="@z.png"), 1, "no sparse depth samples", png("z.png", np.zeros((H, W), np.uint16)),
         "sparse PNG all zero"),
    Case("png-rgb", R(sparse="@c.png"), 1, "single-channel", png("c.png", np.zeros((H, W, 3), np.uint8)),
         "sparse PNG colour"),
    Case("scale-tiny", R(sparse="@sparse.png", sparse_scale="1e-30"), 1, "--max-depth", what="--sparse-scale 1e-30"),
    Case("scale-zero", R(sparse="@sparse.png", sparse_scale="0"), 2, "positive", what="--sparse-scale 0"),
    Case("scale-word", R(sparse="@sparse.png", sparse_scale="metres"), 2, "--sparse-scale: expected a depth scale",
         what="--sparse-scale metres"),
    Case("scale-nan", R(sparse="@sparse.png", sparse_scale="nan"), 2, "positive", what="--sparse-scale nan"),
    Case("npy-nan", R(sparse="@bad.npy"), 1, "NaN", npy("bad.npy", sparse_depths(np.nan)), ".npy with NaN"),
    Case("npy-negative", R(sparse="@bad.npy"), 1, "negative", npy("bad.npy", sparse_depths(-1.0)),
         ".npy with a negative depth"),
    Case("npy-3d", R(sparse="@bad.npy"), 1, "H×W", npy("bad.npy", np.ones((H, W, 2), np.float32)),
         ".npy of shape HxWx2"),
    Case("npy-int-mm", R(sparse="@bad.npy"), 1, "holds integers",
         npy("bad.npy", (sparse_depths(3.0) * 1000).astype(np.int64)), "int64 .npy in millimetres, no scale"),
    Case("npy-object", R(sparse="@bad.npy"), 1, "not a readable .npy",
         npy("bad.npy", np.array([{"a": 1}], dtype=object)), ".npy of Python objects"),
    Case("npy-corrupt", R(sparse="@bad.npy"), 1, "not a readable .npy", text("bad.npy", b"\x93NUMPY\x01\x00garbage"),
         ".npy header garbage"),
    Case("npy-bool", R(sparse="@bad.npy"), 1, "must hold numbers", npy("bad.npy", np.ones((H, W), bool)),
         ".npy of booleans"),
    Case("npy-far", R(sparse="@bad.npy"), 1, "--max-depth", npy("bad.npy", sparse_depths(5000.0)), ".npy depth 5000 m"),
    # intrinsics
    Case("k-missing", R(intrinsics="@nope.json"), 1, "not found", what="intrinsics file missing"),
    Case("k-invalid", R(intrinsics="@bad.json"), 1, "not valid JSON", text("bad.json", "{fx: 1"),
         "intrinsics not JSON"),
    Case("k-list", R(intrinsics="@bad.json"), 1, "JSON object", text("bad.json", "[1, 2]"), "intrinsics a JSON list"),
    Case("k-no-cx", R(intrinsics="@bad.json"), 1, "cx", text("bad.json", k_json(cx=None)), "intrinsics without cx"),
    Case("k-negative-fx", R(intrinsics="@bad.json"), 1, "focal", text("bad.json", k_json(fx=-40.0)),
         "intrinsics fx < 0"),
    Case("k-outside", R(intrinsics="@bad.json"), 1, "outside", text("bad.json", k_json(cx=500.0)),
         "principal point outside"),
    Case("k-size", R(intrinsics="@bad.json"), 1, "640x480", text("bad.json", k_json(width=640, height=480)),
         "intrinsics for 640x480"),
    Case("k-width-float", R(intrinsics="@bad.json"), 1, "width", text("bad.json", k_json(width=48.5)),
         "intrinsics width 48.5"),
    Case("k-fx-string", R(intrinsics="@bad.json"), 1, "fx", text("bad.json", k_json(fx="40")),
         "intrinsics fx a string"),
    Case("k-nan", R(intrinsics="@bad.json"), 1, "finite", text("bad.json", k_json().replace("40.0", "NaN", 1)),
         "intrinsics fx NaN"),
    Case("k-o3d-string", R(intrinsics="@bad.json"), 1, "intrinsic_matrix[6]",
         text("bad.json", open3d_k([40, 0, 0, 0, 40, 0, "23.5", 17.5, 1])), "Open3D matrix with a string"),
    Case("k-o3d-row-major", R(intrinsics="@bad.json"), 1, "row-major",
         text("bad.json", open3d_k([40, 0, 23.5, 0, 40, 17.5, 0, 0, 1])), "Open3D matrix row-major"),
    Case("k-o3d-short", R(intrinsics="@bad.json"), 1, "9 numbers", text("bad.json", open3d_k([40, 0, 0])),
         "Open3D matrix of 3"),
    # ground truth, labels
    Case("gt-size", R(gt="@small.png"), 1, "does not match", png("small.png", np.full((10, 12), 3000, np.uint16)),
         "ground truth wrong size"),
    Case("gt-uint8", R(gt="@g8.png"), 1, "uint16", png("g8.png", np.full((H, W), 3, np.uint8)), "ground truth 8-bit"),
    Case("gt-scale", R(gt="@gt.png", gt_scale="1e-9"), 1, "--max-depth", what="--gt-scale 1e-9"),
    Case("labels-size", R(labels="@l.png"), 1, "label size", png("l.png", np.ones((10, 12), np.uint8)),
         "labels wrong size"),
    Case("labels-rgb", R(labels="@l.png"), 1, "single-channel", png("l.png", np.ones((H, W, 3), np.uint8)),
         "labels colour PNG"),
    # pipeline files and parameters
    Case("pipe-missing", R(pipeline="@nope.yaml"), 2, "pipeline file not found", what="pipeline file missing"),
    Case("pipe-yaml", R(pipeline="@p.yaml"), 2, "not valid YAML",
         text("p.yaml", "- {stage: predict, plugin: [linear\n"), "pipeline not YAML"),
    Case("pipe-binary", R(pipeline="@p.yaml"), 2, "p.yaml", text("p.yaml", bytes(range(256))), "pipeline binary bytes"),
    Case("pipe-empty", R(pipeline="@p.yaml"), 2, "non-empty list", text("p.yaml", "[]\n"), "pipeline empty list"),
    Case("pipe-stage", R(pipeline="@p.yaml"), 2, "unknown stage 'predikt'",
         text("p.yaml", "- {stage: predikt, plugin: linear}\n"), "unknown stage"),
    Case("pipe-plugin", R(pipeline="@p.yaml"), 2, "unknown predict plugin",
         text("p.yaml", "- {stage: predict, plugin: lineer}\n"), "unknown plugin"),
    Case("pipe-param", R(pipeline="@p.yaml"), 2, "unknown parameter",
         text("p.yaml", "- {stage: predict, plugin: guided, params: {spacin: 2}}\n"), "unknown parameter"),
    Case("pipe-type", R(pipeline="@p.yaml"), 2, "must be a float",
         text("p.yaml", "- {stage: predict, plugin: guided, params: {spacing: wide}}\n"),
         "parameter of the wrong type"),
    Case("pipe-nan", R(pipeline="@p.yaml"), 2, "finite",
         text("p.yaml", "- {stage: predict, plugin: guided, params: {spacing: .nan}}\n"), "parameter .nan"),
    Case("pipe-inf", R(pipeline="@p.yaml"), 2, "finite",
         text("p.yaml", "- {stage: predict, plugin: guided, params: {spacing: .inf}}\n"), "parameter .inf"),
    Case("pipe-flow", R(pipeline="@p.yaml"), 2, "requires labels",
         text("p.yaml", "- {stage: edge, plugin: canny}\n- {stage: predict, plugin: linear}\n"),
         "stage input nothing provides"),
    Case("pipe-labels", R(pipeline="@p.yaml"), 2, "needs a label image",
         text("p.yaml", "- {stage: segment, plugin: labels}\n- {stage: predict, plugin: linear}\n"),
         "segment.labels without --labels"),
    Case("pipe-file-param", R(pipeline="@p.yaml"), 2, "file nope.npy not found",
         text("p.yaml", "- {stage: predict, plugin: file, params: {path: nope.npy}}\n"),
         "predict.file on a missing file"),
    Case("pipe-top-key", R(pipeline="@p.yaml"), 2, "unknown top-level key", text("p.yaml", "stagez: []\n"),
         "unknown top-level key"),
    Case("pipe-inputs", R(pipeline="@p.yaml"), 2, "'inputs' must be a mapping",
         text("p.yaml", "inputs: [a]\nstages: [{type: predict.linear}]\n"), "'inputs' a list"),
    Case("set-malformed", lambda e: run_args(e) + ["--set", "predict"], 2, "expected STAGE.PARAM=VALUE",
         what="--set without ="),
    Case("set-stage", lambda e: run_args(e) + ["--set", "deform.iterations=3"], 2, "no 'deform' stage",
         what="--set on an absent stage"),
    # the command line itself
    Case("cli-no-out", lambda e: run_args(e)[:-2], 2, "Missing option '--out'", what="no --out"),
    Case("cli-no-pipeline", lambda e: ["run"], 2, "Missing argument 'PIPELINE'", what="no pipeline argument"),
    Case("cli-option", lambda e: run_args(e) + ["--colour"], 2, "No such option", what="unknown option"),
    Case("cli-command", lambda e: ["rn"], 2, "Did you mean 'run'", what="unknown command"),
    Case("cli-max-side", lambda e: run_args(e) + ["--max-side", "1"], 2, "--max-side", what="--max-side 1"),
    Case("cli-max-depth", lambda e: run_args(e) + ["--max-depth", "-1"], 2, "--max-depth", what="--max-depth -1"),
    Case("chain-no-export",
         lambda e: ["load", "--rgb", e.p("rgb.png"), "--sparse", e.p("sparse.csv"), "--intrinsics", e.p("k.json"),
                    "predict", "--plugin", "linear"], 2, "export --out", what="chain without export"),
    Case("chain-smd",
         lambda e: ["load", "--rgb", e.p("rgb.png"), "--sparse", e.p("sparse.csv"), "--intrinsics", e.p("k.json"),
                    "segment", "--plugin", "felzenszwalb", "predict", "--plugin", "linear", "deform", "--plugin", "smd",
                    "export", "--out", str(e.out)], 2, "requires meshes", what="chain deform.smd without meshes"),
    # the output folder
    Case("out-empty", R(out=""), 2, "empty path", what='--out ""', cwd=""),
    Case("out-input-folder", lambda e: run_args(e, out=str(e.inp)), 2, "would replace the folder holding the input",
         what="--out = the inputs' folder"),
    Case("out-above-inputs", lambda e: run_args(e, out=str(e.root)), 2, "would replace the folder holding the input",
         what="--out = a folder above the inputs"),
    Case("out-is-file", lambda e: run_args(e, out=str(e.root / "afile")), 2, "is a file", out_file,
         "--out an existing file"),
    Case("out-under-file", lambda e: run_args(e, out=str(e.root / "afile" / "sub")), 2, "is a file", out_file,
         "--out FILE/sub"),
    Case("out-cwd", lambda e: run_args(e, out=".") + ["--overwrite"], 2, "current folder", foreign_out,
         '--out . --overwrite in a folder of photos', cwd="photos"),
    Case("out-foreign", lambda e: run_args(e, out=str(e.root / "photos")), 2, "did not write", foreign_out,
         "--out a folder of photos"),
    Case("out-readonly-parent", lambda e: run_args(e, out=str(e.root / "ro" / "out")), 2, "cannot write",
         readonly_parent, "--out in a read-only folder", teardown=undo_readonly),
    Case("out-readonly-objects", lambda e: run_args(e, pipeline=e.p("mesh.yaml"), labels=e.p("labels.png")), 2,
         "not writable", readonly_objects, "--out with a read-only objects/", teardown=undo_readonly),
    Case("out-nonutf8", lambda e: run_args(e, out=str(e.root / NONUTF8), sparse=e.p("bad.csv")), 1, "NaN",
         text("bad.csv", "u,v,depth\n1,1,nan\n"), "--out on a non-UTF-8 path (+ a NaN sample)"),
    # other commands
    Case("validate-labels", lambda e: ["validate", e.p("p.yaml")], 2, "needs a label image",
         text("p.yaml", "- {stage: segment, plugin: labels}\n- {stage: predict, plugin: linear}\n"),
         "validate: segment.labels, no labels"),
    Case("validate-input", lambda e: ["validate", e.p("p.yaml")], 1, "not found",
         text("p.yaml", "inputs: {rgb: nope.png}\nstages: [{type: predict.linear}]\n"),
         "validate: pipeline input missing"),
    Case("train-config", lambda e: ["train", e.p("t.yaml"), "--out", str(e.root / "runs" / "t")], 2, "epochs",
         text("t.yaml", "data: nowhere\nepochs: -1\nmodel: {name: ednet}\n"), "train: epochs -1", cwd=""),
    Case("train-missing", lambda e: ["train", e.p("nope.yaml")], 2, "nope.yaml", what="train: config missing"),
    Case("train-no-data", lambda e: ["train", str(REPO / "samples" / "nyu-ednet-train.yaml"), "--set", "data=nowhere",
                                     "--out", str(e.root / "runs" / "x")], 1, "nowhere",
         what="train: data folder missing", cwd=""),
    # noise models (issue 21): one line, exit 2, nothing written
    Case("noise-unknown", R(noise="foo:1"), 2, "unknown model 'foo'", what="--noise: unknown model"),
    Case("noise-negative", R(noise="relative:-0.1"), 2, "expected a number ≥ 0", what="--noise: negative σ"),
    Case("noise-nan", R(noise="relative:nan"), 2, "--noise relative: parameters must be numbers, got 'nan'",
         what="--noise: NaN σ"),
    Case("noise-fraction", R(noise="outliers:1"), 2, "fraction in [0, 1)", what="--noise: outlier fraction ≥ 1"),
    Case("noise-empty-model", R(noise="relative:0.1,,outliers"), 2, "empty model", what="--noise: empty model"),
    Case("noise-parallax-no-gt", R(noise="parallax:0.1"), 2, "needs the dense ground truth",
         what="--noise parallax without --gt"),
]


# -- sparse models (COLMAP, point maps) and sfm ---------------------------------------------------
CAMERA_PINHOLE = f"1 PINHOLE {W} {H} 40 40 {W / 2} {H / 2}"


def colmap_model(camera: str = CAMERA_PINHOLE, points: bool = True, images: tuple[str, ...] = ("a.png", "b.png"),
                 listed: tuple[str, ...] = ("a.png", "b.png")) -> Callable[[Env], None]:
    """in/model/: images/ (copies of rgb.png) and a two-image COLMAP text model in sparse/0/."""
    def setup(env: Env) -> None:
        root = env.inp / "model"
        (root / "images").mkdir(parents=True)
        for name in images:
            shutil.copy2(env.inp / "rgb.png", root / "images" / name)
        model = root / "sparse" / "0"
        model.mkdir(parents=True)
        (model / "cameras.txt").write_text(camera + "\n")
        lines = []
        for i, name in enumerate(listed, 1):
            lines += [f"{i} 1 0 0 0 {-0.1 * (i - 1)} 0 0 1 {name}", "20.5 15.5 1 30.5 20.5 2"]
        (model / "images.txt").write_text("\n".join(lines) + "\n")
        if points:
            track = " ".join(f"{i} 0" for i in range(1, len(listed) + 1))
            track2 = " ".join(f"{i} 1" for i in range(1, len(listed) + 1))
            (model / "points3D.txt").write_text(f"1 -0.2 -0.1 2.0 200 60 40 0.5 {track}\n"
                                                f"2 0.3 0.12 2.4 40 90 210 0.7 {track2}\n")
    return setup


def frame_sequence(env: Env) -> None:
    """in/seq/: a two-frame TUM sequence (rgb.txt, depth.txt, intrinsics.json) of the case frame."""
    seq = env.inp / "seq"
    for sub in ("rgb", "depth"):
        (seq / sub).mkdir(parents=True)
    for t in ("1.000000", "2.000000"):
        shutil.copy2(env.inp / "rgb.png", seq / "rgb" / f"{t}.png")
        shutil.copy2(env.inp / "gt.png", seq / "depth" / f"{t}.png")
    (seq / "rgb.txt").write_text("# color\n1.000000 rgb/1.000000.png\n2.000000 rgb/2.000000.png\n")
    (seq / "depth.txt").write_text("# depth\n1.000000 depth/1.000000.png\n2.000000 depth/2.000000.png\n")
    (seq / "intrinsics.json").write_text(k_json(depth_scale=1000.0))
    (env.inp / "traj.txt").write_text("1.0 0 0 0 0 0 0 1\n2.0 0.1 0 0 0 0 0 1\n")
    (env.inp / "far.txt").write_text("500.0 0 0 0 0 0 0 1\n600.0 0.1 0 0 0 0 0 1\n")
    (env.inp / "map.ply").write_text("ply\nformat ascii 1.0\nelement vertex 2\nproperty float x\nproperty float y\n"
                                     "property float z\nend_header\n0 0 2\n0.1 0.1 2.2\n")
    (env.inp / "empty.ply").write_text("ply\nformat ascii 1.0\nelement vertex 0\nproperty float x\nproperty float y\n"
                                       "property float z\nend_header\n")


def both(*setups: Callable[[Env], None]) -> Callable[[Env], None]:
    def setup(env: Env) -> None:
        for s in setups:
            s(env)
    return setup


def one_image(env: Env) -> None:
    (env.inp / "one").mkdir()
    shutil.copy2(env.inp / "rgb.png", env.inp / "one" / "a.png")


def flat_images(env: Env) -> None:
    (env.inp / "flat").mkdir()
    for name in ("a.png", "b.png", "c.png"):
        shutil.copy2(env.inp / "rgb.png", env.inp / "flat" / name)


def half_written_sfm(env: Env) -> None:
    flat_images(env)
    out = env.root / "model"
    (out / "images").mkdir(parents=True)
    (out / "depthkit-sfm.json").write_text(json.dumps({"phase": "extract", "config": {}}))


def empty_points3d(env: Env) -> None:
    """in/model/ as `colmap_model()`, with a points3D.txt that holds no point."""
    colmap_model()(env)
    (env.inp / "model" / "sparse" / "0" / "points3D.txt").write_text(
        "# 3D point list with one line of data per point:\n")


def truncated_map(env: Env) -> None:
    """in/seq/ as `frame_sequence`, and in/cut.ply: a PLY whose header declares 5 vertices and holds 1."""
    frame_sequence(env)
    (env.inp / "cut.ply").write_text("ply\nformat ascii 1.0\nelement vertex 5\nproperty float x\nproperty float y\n"
                                     "property float z\nend_header\n0 0 2\n")


def garbage_object_ply(env: Env) -> None:
    """in/res/: an output folder whose one object PLY is not a PLY."""
    (env.inp / "res" / "objects").mkdir(parents=True)
    (env.inp / "res" / "objects" / "object_1.ply").write_bytes(b"junk, not a mesh")


def EV(dataset: str, *extra: str) -> Callable[[Env], list[str]]:
    """`-q evaluate linear.yaml --dataset in/DATASET --sampler dataset --out NEW EXTRA...`."""
    return lambda e: ["-q", "evaluate", e.p("linear.yaml"), "--dataset", e.p(dataset), "--sampler", "dataset",
                      "--out", str(e.root / "new"), *(e.p(x[1:]) if x.startswith("@") else x for x in extra)]


SPARSE_CASES: list[Case] = [
    Case("colmap-no-points3D", EV("model"), 1, "without points3D", colmap_model(points=False),
         "COLMAP model folder without points3D"),
    Case("colmap-spherical", EV("model"), 1, "cannot be undistorted",
         colmap_model(camera=f"1 EQUIRECTANGULAR {W} {H} {W} {H}"), "a camera model that cannot be undistorted"),
    Case("colmap-scale-zero", EV("model", "--scale", "0"), 2, "--scale: expected a positive number", colmap_model(),
         "--scale 0"),
    Case("colmap-scale-nan", EV("model", "--scale", "nan"), 2, "'--scale': 'nan' is not a number", colmap_model(),
         "--scale NaN"),
    Case("colmap-scale-negative", EV("model", "--scale=-2"), 2, "--scale: expected a positive number", colmap_model(),
         "--scale -2"),
    Case("colmap-scale-from-word", EV("model", "--scale-from", "sky"), 2, "--scale-from: expected", colmap_model(),
         "--scale-from with an unknown source"),
    Case("colmap-scale-from-gt-none", EV("model", "--scale-from", "gt"), 2, "no ground-truth depth", colmap_model(),
         "--scale-from gt on a model without depth"),
    Case("colmap-min-tri-angle-bad", EV("model", "--min-tri-angle", "200"), 2, "--min-tri-angle: expected degrees",
         colmap_model(), "--min-tri-angle out of range"),
    Case("colmap-min-track-negative", EV("model", "--min-track-length=-1"), 2,
         "--min-track-length: expected an integer", colmap_model(), "--min-track-length below 0"),
    Case("point-filter-on-plain-dataset", EV("seq", "--min-track-length", "3"), 2, "COLMAP model", frame_sequence,
         "a point filter on a dataset that is no sparse model"),
    Case("map-empty-ply", EV("seq", "--sparse-map", "@empty.ply"), 1, "holds no points", frame_sequence,
         "a PLY with no points"),
    # found by a hostile sweep: RPly stopped at the cut and the run went on with the points before it
    Case("map-truncated-ply", EV("seq", "--sparse-map", "@cut.ply", "--poses", "@traj.txt"), 1,
         "truncated or malformed PLY", truncated_map, "a PLY cut short of its declared vertices"),
    Case("colmap-empty-points3D", EV("model"), 1, "holds no 3-D points", empty_points3d,
         "a COLMAP model whose points3D holds no point"),
    Case("colmap-no-ground-truth", EV("model"), 1, "no ground-truth depth", colmap_model(),
         "evaluate on a COLMAP model without depth images"),
    Case("view-garbage-object", lambda e: ["view", e.p("res"), "--no-window"], 1, "not a readable triangle mesh",
         garbage_object_ply, "view of a folder whose object PLY is garbage"),
    Case("map-trajectory-no-match", EV("seq", "--sparse-map", "@map.ply", "--poses", "@far.txt"), 1, "matches no frame",
         frame_sequence, "a trajectory that matches no frame"),
    Case("scale-on-plain-dataset", EV("seq", "--scale", "2"), 2, "COLMAP model", frame_sequence,
         "--scale on a dataset that is no sparse model"),
    Case("sfm-one-image", lambda e: ["-q", "sfm", e.p("one"), "--out", str(e.root / "new")], 1, "at least 2 images",
         one_image, "sfm on a folder with 1 image"),
    Case("sfm-nothing-registered", lambda e: ["-q", "sfm", e.p("flat"), "--out", str(e.root / "new")], 1,
         "registered no image (phase map", flat_images, "sfm where mapping registers nothing"),
    Case("sfm-half-written", lambda e: ["-q", "sfm", e.p("flat"), "--out", str(e.root / "model")], 2, "half-written",
         half_written_sfm, "sfm into a half-written --out"),
    Case("sfm-bad-camera",
         lambda e: ["-q", "sfm", e.p("flat"), "--camera", "PINHOLE:1,2", "--out", str(e.root / "new")], 2,
         "--camera: PINHOLE takes 4", flat_images, "sfm --camera with the wrong count"),
]

CASES += SPARSE_CASES


def nonutf8_out_and_inputs(env: Env) -> None:
    folder = env.inp / NONUTF8
    folder.mkdir()
    for name in ("rgb.png", "k.json", "sparse.csv"):
        shutil.copy2(env.inp / name, folder / name)


def _out_is(expected_absent: tuple[str, ...] = (), expected_present: tuple[str, ...] = ("depth.png",), out=None):
    def check(env: Env, result: Result | None = None) -> None:
        from runner_cases import strict_json_problems

        from depthkit.io.manifest import changed_files, read_manifest

        folder = env.out if out is None else out(env)
        assert read_manifest(folder) is not None and changed_files(folder) == [], "the new output is not complete"
        assert strict_json_problems(folder) == [], f"not strict JSON: {strict_json_problems(folder)}"
        for name in expected_present:
            assert (folder / name).exists(), name
        for name in expected_absent:
            assert not (folder / name).exists(), f"stale {name} left"
    return check


#: Inputs the issue found refused, crashing or harmful that are now accepted and run: exit 0, the
#: output complete (its manifest verifies), the inputs unchanged, no staging folder left. The check
#: gets the case folder and the command's `Result`.
GOOD_CASES: list[tuple[Case, Callable[..., None]]] = [
    (Case("ok-csv-bom", R(sparse=S), 0, "",
          text("bad.csv", b"\xef\xbb\xbfu,v,depth\r\n5,5,2.0\r\n20,10,2.5\r\n30,25,2.4\r\n"), "CSV with a UTF-8 BOM"),
     _out_is()),
    (Case("ok-duplicates", R(sparse=S), 0, "averaged",
          text("bad.csv", "u,v,depth\n5,5,2.0\n5.2,4.9,2.2\n20,10,2.5\n30,25,2.4\n"), "two samples on one pixel"),
     _out_is()),
    (Case("ok-nonutf8",
          lambda e: run_args(e, rgb=str(e.inp / NONUTF8 / "rgb.png"), intrinsics=str(e.inp / NONUTF8 / "k.json"),
                             sparse=str(e.inp / NONUTF8 / "sparse.csv"), out=str(e.root / NONUTF8)),
          0, "", nonutf8_out_and_inputs, "inputs and --out on non-UTF-8 paths"),
     _out_is(out=lambda e: e.root / NONUTF8)),
    (Case("ok-rerun-no-stale", R(), 0, "", None, "predict-only rerun into a full mesh run's folder"),
     _out_is(expected_absent=("objects", "scene.ply", "error.png", "objects_original"))),
    (Case("ok-overwrite", lambda e: run_args(e, out=str(e.root / "photos")) + ["--overwrite"], 0, "", foreign_out,
          "--overwrite on a folder of photos"),
     _out_is(expected_absent=("holiday.jpg",), out=lambda e: e.root / "photos")),
    (Case("ok-max-side",
          lambda e: run_args(e, rgb=e.p("huge.png"), intrinsics=e.p("huge_k.json"),
                             sparse=e.p("huge.csv")) + ["--max-side", "400"], 0, "", huge_frame,
          "4000x3000 image with --max-side 400"), _out_is()),
]


def every_case() -> tuple[list[Case], list[tuple[Case, Callable[..., None]]]]:
    """(refused cases, accepted cases) of both rounds: these and `cases_cli`'s (issue 23's CLI half)."""
    from cases_cli import CLI_CASES, CLI_GOOD_CASES

    return CASES + CLI_CASES, GOOD_CASES + CLI_GOOD_CASES


def prepare(root: Path, template: Path, case: Case) -> Env:
    """Copy the template (frame + earlier output) to `root` and apply the case's setup."""
    shutil.copytree(template, root, symlinks=True)
    env = Env(root)
    if case.setup is not None:
        case.setup(env)
    return env


def make_template(root: Path, python: str = sys.executable) -> Path:
    """in/ with the frame, the dataset and the training config; real earlier runs: out/ of the mesh pipeline
    (a depthkit folder), runs/t/ of the training config (one epoch), b/ of a two-frame batch of in/data."""
    write_frame(root / "in")
    env = Env(root)
    earlier = [run_args(env, str(root / "in" / "mesh.yaml"), labels=str(root / "in" / "labels.png")),
               ["train", env.p("t.yaml"), "--out", str(root / "runs" / "t")],
               ["batch", env.p("linear.yaml"), "--dataset", env.p("data"), "--samples", "20", "--limit", "2",
                "--no-meshes", "--out", str(root / "b")]]
    for args in earlier:
        done = subprocess.run([python, "-m", "depthkit.cli.main", "-q", *args], capture_output=True, env=child_env(),
                              timeout=120, cwd=root)
        if done.returncode != 0:
            raise RuntimeError(f"the template run {args[0]} failed: {done.stderr.decode(errors='replace')[-2000:]}")
    return root


def child_env() -> dict[str, str]:
    env = dict(os.environ)
    env.update(OMP_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1", MKL_NUM_THREADS="1", PYTHONDONTWRITEBYTECODE="1")
    env.pop("DEPTHKIT_DEBUG", None)
    return env


#: The end of the one line every API call gives for a relative path after its current folder was removed.
CWD_GONE_TAIL = "is a relative path, but the current folder no longer exists"


def in_a_removed_folder(script: str, gone: Path, *args: Path, timeout: float) -> tuple[list[str], str]:
    """Run `script` (python -c; it enters `gone`, removes it, then prints one line per call) with `gone` and
    `args`; asserts exit 0. Returns (the printed lines, stderr)."""
    done = subprocess.run([sys.executable, "-c", script, str(gone), *map(str, args)], capture_output=True,
                          text=True, env=child_env(), timeout=timeout)
    assert done.returncode == 0, done.stderr
    return done.stdout.splitlines(), done.stderr


def up_to_cwd_gone(lines: list[str]) -> list[str]:
    """Each line cut after `CWD_GONE_TAIL` (what follows names the fix)."""
    return [ln.split(CWD_GONE_TAIL)[0] + CWD_GONE_TAIL for ln in lines]


@dataclass
class Result:
    code: int | None
    stderr: str
    stdout: str
    changed: list[str]
    seconds: float
    prelude_failed: bool = False

    @property
    def lines(self) -> list[str]:
        return [line for line in self.stderr.splitlines() if line.strip()]


def run_case(case: Case, env: Env, python: str = sys.executable, timeout: float = 60) -> Result:
    import time

    cwd = env.root / case.cwd
    if case.prelude is not None:
        done = subprocess.run([python, "-m", "depthkit.cli.main", "-q", *case.prelude(env)], capture_output=True,
                              cwd=cwd, env=child_env(), timeout=timeout)
        if done.returncode != 0:
            return Result(done.returncode, "prelude failed: " + done.stderr.decode("utf-8", "replace"), "", [], 0.0,
                          True)
    before = tree_hash(env.root)
    t0 = time.perf_counter()
    try:
        done = subprocess.run([python, "-m", "depthkit.cli.main", *case.args(env)], capture_output=True, cwd=cwd,
                              env=child_env(), timeout=timeout)
        code, out, err = done.returncode, done.stdout, done.stderr
    except subprocess.TimeoutExpired as exc:
        code, out, err = None, exc.stdout or b"", exc.stderr or b""
    seconds = time.perf_counter() - t0
    after = tree_hash(env.root)
    changed = sorted(k for k in set(before) | set(after) if before.get(k) != after.get(k))
    if case.teardown is not None:
        case.teardown(env)
    return Result(code, err.decode("utf-8", "replace"), out.decode("utf-8", "replace"), changed, seconds)


def assert_refused(case: Case, r: Result) -> None:
    """A refused input: the case's exit code, one `depthkit: error:` line holding its needle, no traceback,
    nothing on stdout, nothing changed on disk."""
    assert r.code == case.code, (r.code, r.stderr[-2000:])
    assert len(r.lines) == 1, r.stderr[-3000:]
    assert "Traceback" not in r.stderr and r.stdout == ""
    assert r.lines[0].startswith("depthkit: error: "), r.lines[0]
    assert case.needle in r.lines[0], (case.needle, r.lines[0])
    assert r.changed == [], f"changed on disk: {r.changed[:8]}"


def call_check(check: Callable[..., None], env: Env, r: Result) -> None:
    """An accepted case's check: `check(env, result)`, or `check(env)` for checks that need no result."""
    import inspect

    if len(inspect.signature(check).parameters) >= 2:
        check(env, r)
    else:
        check(env)


def assert_accepted(case: Case, check: Callable[..., None], env: Env, inputs: dict[str, str], r: Result) -> None:
    """An accepted input: exit 0, the case's needle on stderr, no traceback, the inputs (hashed as `inputs`
    before the run) unchanged, no staging folder left, and the case's own `check` of its output."""
    assert r.code == 0, r.stderr[-3000:]
    assert "Traceback" not in r.stderr and case.needle in r.stderr, r.stderr
    assert tree_hash(env.inp) == inputs
    assert not [p for p in tree_hash(env.root) if ".depthkit-staging-" in p or ".depthkit-old-" in p]
    if case.unchanged:
        assert r.changed == [], f"changed on disk: {r.changed[:8]}"
    call_check(check, env, r)


def run_accepted(cases: list[tuple[Case, Callable[..., None]]], template: Path,
                 root: Path) -> dict[str, tuple[Env, dict[str, str], Result]]:
    """Every accepted case run once, two at a time: `{id: (its folders, inputs' hashes before, result)}`."""
    def one(case: Case) -> tuple[str, tuple[Env, dict[str, str], Result]]:
        env = prepare(root / case.id, template, case)
        inputs = tree_hash(env.inp)
        return case.id, (env, inputs, run_case(case, env))

    with ThreadPoolExecutor(2) as pool:
        return dict(pool.map(one, [c for c, _ in cases]))


def describe(r: Result, timeout: float) -> str:
    """A table cell: exit code, stderr lines, traceback, what changed on disk."""
    if r.code is None:
        return f"still running after {timeout:.0f} s (killed)"
    if r.prelude_failed:
        return f"the earlier command failed (exit {r.code})"
    code = {-11: "SIGSEGV (139)", -6: "SIGABRT (134)"}.get(r.code, str(r.code))
    bits = [f"exit {code}", f"{len(r.lines)} stderr line{'s' if len(r.lines) != 1 else ''}"]
    if "Traceback" in r.stderr:
        bits.append("traceback")
    if r.changed:
        bits.append(f"{len(r.changed)} path(s) changed on disk")
    return ", ".join(bits)


def check_output(check: Callable[[Env], None] | None, env: Env, r: Result) -> str:
    """The table's note on an accepted case's output: its check passed or why not ("" for a refused case)."""
    if check is None or r.code != 0:
        return ""
    try:
        call_check(check, env, r)
    except AssertionError as err:
        return f"; output check FAILS: {str(err).splitlines()[0][:100] if str(err).strip() else 'assertion'}"
    except Exception as err:  # noqa: BLE001 - the old output may not even be readable
        return f"; output check FAILS: {type(err).__name__}"
    return "; output check passes"


def main() -> None:
    import argparse
    import tempfile
    from concurrent.futures import ThreadPoolExecutor

    ap = argparse.ArgumentParser(description="Run every bad-input case; print the before -> now Markdown table.")
    ap.add_argument("--before", help="an interpreter with the older depthkit installed")
    ap.add_argument("--timeout", type=float, default=30.0)
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--json", help="write the results here")
    ap.add_argument("--only", default="", help="only the cases whose id starts with one of these (comma-separated)")
    a = ap.parse_args()
    import runner_cases  # the runner, fuse and JSON cases (imports this module: loaded only here)
    from cases_cli import API_CASES, describe_api, run_api

    pythons = {"now": sys.executable}
    if a.before:
        pythons = {"before": a.before, **pythons}
    refused, accepted = every_case()
    every = refused + runner_cases.BAD_CASES + [c for c, _ in accepted + runner_cases.GOOD_CASES]
    scenarios = runner_cases.SCENARIOS
    api_cases = API_CASES
    if a.only:
        prefixes = tuple(p.strip() for p in a.only.split(",") if p.strip())
        every = [c for c in every if c.id.startswith(prefixes)]
        scenarios = [sc for sc in scenarios if sc.id.startswith(prefixes)]
        api_cases = [c for c in api_cases if c[0].startswith(prefixes)]
    checks = {c.id: check for c, check in accepted + runner_cases.GOOD_CASES}  # an accepted case's check of its output
    rows: dict[str, dict[str, str]] = {c.id: {} for c in every}
    raw: dict[str, dict] = {c.id: {} for c in every}
    for sc in scenarios:
        rows[sc.id], raw[sc.id] = {}, {}
    with tempfile.TemporaryDirectory() as tmp:
        template = make_template(Path(tmp) / "template")
        for label, python in pythons.items():
            def one(i_case, label=label, python=python):
                i, case = i_case
                try:
                    env = prepare(Path(tmp) / f"{label}-{i}", template, case)
                except NotImplementedError as err:
                    return case, None, str(err)
                r = run_case(case, env, python, a.timeout)
                return case, r, check_output(checks.get(case.id), env, r)
            with ThreadPoolExecutor(a.jobs) as pool:
                for case, r, note in pool.map(one, enumerate(every)):
                    if r is None:
                        rows[case.id][label] = f"skipped: {note}"
                        continue
                    first = r.lines[0] if r.lines else ""
                    rows[case.id][label] = describe(r, a.timeout) + note
                    rows[case.id][label + "_line"] = first
                    raw[case.id][label] = {"code": r.code, "lines": len(r.lines), "traceback": "Traceback" in r.stderr,
                                           "changed": r.changed[:10], "first_line": first,
                                           "seconds": round(r.seconds, 2)}
                    print(f"{label} {case.id}: {rows[case.id][label]}", file=sys.stderr)
            runner_cases.Listener.stop_all()
            for sc in scenarios:  # one at a time: each runs its own commands side by side
                (Path(tmp) / f"{label}-{sc.id}").mkdir()
                verdict = sc.run(Path(tmp) / f"{label}-{sc.id}", python, a.timeout * 4)
                rows[sc.id][label] = ("ok: " if verdict.ok else "FAILS: ") + verdict.text.replace("|", "\\|")
                raw[sc.id][label] = {"ok": verdict.ok, "verdict": verdict.text}
                print(f"{label} {sc.id}: {rows[sc.id][label]}", file=sys.stderr)
            for i, (cid, _what, statement, _) in enumerate(api_cases):
                env = prepare(Path(tmp) / f"{label}-api-{i}", template, Case(cid, lambda e: [], 0))
                r = run_api(statement, env, python, a.timeout)
                rows[cid] = {**rows.get(cid, {}), label: describe_api(r), label + "_line": r.stdout.strip()[-300:]}
                raw.setdefault(cid, {})[label] = {"code": r.code, "stdout": r.stdout[-300:], "changed": r.changed[:10]}
                print(f"{label} {cid}: {rows[cid][label]}", file=sys.stderr)
    cols = list(pythons)
    said = [c for c in cols if c != "now"] + ["now"]
    print("| case | bad input | " + " | ".join(cols) + " | " + " | ".join(f"message {c}" for c in said) + " |")
    print("|---|---|" + "---|" * (len(cols) + len(said)))
    whats = [(c.id, c.what or c.id) for c in every] + [(cid, f"API: {what}") for cid, what, _, _ in api_cases]
    for cid, what in whats:
        cells = ([rows[cid].get(c, "") for c in cols]
                 + [rows[cid].get(c + "_line", "").replace("|", "\\|") for c in said])
        print(f"| {cid} | {what} | " + " | ".join(cells) + " |")
    for sc in scenarios:
        print(f"| {sc.id} | {sc.what} | " + " | ".join(rows[sc.id].get(c, "") for c in cols) + " |" + " |" * len(said))
    sys.stdout.flush()
    if a.json:
        Path(a.json).parent.mkdir(parents=True, exist_ok=True)
        Path(a.json).write_text(json.dumps(raw, indent=1) + "\n")


if __name__ == "__main__":
    main()
