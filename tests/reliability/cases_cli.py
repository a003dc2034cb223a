"""Round-2 cases (issue 23, the command-line / input / message half), in the harness of `cases.py`.

`CLI_CASES` are refused inputs (one line, exit code, nothing changed); `CLI_GOOD_CASES` are
commands that now succeed, each with a check of what it wrote; `API_CASES` are Python API
calls run in a subprocess (`run_api`), which must raise one-line `UsageError`s. `cases.py`
prints them all in its before -> now table (`every_case`).
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
from collections.abc import Callable

import numpy as np
from cases import (
    TRAIN_CONFIG,
    Case,
    Env,
    H,
    R,
    Result,
    W,
    _out_is,
    child_env,
    foreign_out,
    k_json,
    readonly_parent,
    run_args,
    text,
    undo_readonly,
    write_dataset,
)


# -- commands, earlier commands (preludes) and bad files ---------------------------------------
def train_run(out: str = "runs/t") -> Callable[[Env], list[str]]:
    """Train in/t.yaml into the case folder's `out` (the template's runs/t holds a finished one-epoch run)."""
    return lambda e: ["train", e.p("t.yaml"), "--out", str(e.root / out)]


def mesh_run(out: str) -> Callable[[Env], list[str]]:
    """The mesh pipeline with labels and ground truth into the case folder's `out`."""
    return lambda e: run_args(e, e.p("mesh.yaml"), out=str(e.root / out), labels=e.p("labels.png"), gt=e.p("gt.png"))


def jpeg_labels(env: Env) -> None:
    import cv2

    labels = np.where(np.mgrid[0:H, 0:W][1] < W // 2, 60, 180).astype(np.uint8)
    ok, buf = cv2.imencode(".jpg", labels)
    assert ok
    (env.inp / "l.jpg").write_bytes(buf.tobytes())


def textured_rgb(env: Env) -> None:
    """kp.png: the frame with six small dark squares (a few FAST corners each, far fewer than 150)."""
    from depthkit.io.images import read_rgb, write_png

    rgb = read_rgb(env.inp / "rgb.png").copy()
    for x, y in ((6, 6), (30, 6), (6, 24), (30, 24), (18, 15), (40, 15)):
        rgb[y:y + 4, x:x + 4] = 0
    write_png(env.inp / "kp.png", rgb)


def symlink_loop(env: Env) -> None:
    os.symlink("loop.png", env.inp / "loop.png")


def half_tum(env: Env) -> None:
    """A TUM-looking folder (rgb.txt, rgb/, depth/) whose depth.txt is missing."""
    folder = env.inp / "tum"
    (folder / "rgb").mkdir(parents=True)
    (folder / "depth").mkdir()
    (folder / "rgb.txt").write_text("# timestamp filename\n1.0 rgb/1.0.png\n")


def second_dataset(env: Env) -> None:
    write_dataset(env.root / "ds")


def config(name: str, extra: str) -> Callable[[Env], None]:
    return text(name, TRAIN_CONFIG + extra)


# -- checks of accepted commands ---------------------------------------------------------------
def same_depth(first: str, second: str) -> Callable[[Env, Result | None], None]:
    """`second` repeats `first`: depth.npy, metrics.json, every object mesh and the labels byte-identical."""
    def check(env: Env, result: Result | None = None) -> None:
        a, b = env.root / first, env.root / second
        _out_is(out=lambda e: b)(env)
        assert (a / "depth.npy").read_bytes() == (b / "depth.npy").read_bytes()
        ma, mb = (json.loads((f / "metrics.json").read_text()) for f in (a, b))
        assert ma["metrics"] == mb["metrics"] and ma["object_list"] == mb["object_list"]
        objects = sorted(p.name for p in (a / "objects").glob("*.ply"))
        assert objects and objects == sorted(p.name for p in (b / "objects").glob("*.ply"))
        for name in objects + ["../labels.png", "../gt_labels.png", "../gt.npy", "../sparse.csv"]:
            assert (a / "objects" / name).read_bytes() == (b / "objects" / name).read_bytes(), name
    return check


def stderr_is_empty(env: Env, result: Result | None = None) -> None:
    assert result is not None and result.stderr == "", result.stderr
    _out_is(out=lambda e: e.root / "q")(env)


def stdout_lists_files(env: Env, result: Result | None = None) -> None:
    assert result is not None and str(env.root / "v" / "depth.png") in result.stdout.splitlines(), result.stdout


def sampled(count: int, folder: str = "b") -> Callable[[Env, Result | None], None]:
    def check(env: Env, result: Result | None = None) -> None:
        summary = json.loads((env.root / folder / "summary.json").read_text())
        sampling = summary["sampling"]
        assert sampling["sampler"] == "random" and sampling["samples"] == count, sampling
        for frame in ("0000", "0001"):
            assert json.loads((env.root / folder / frame / "metrics.json").read_text())["samples"] == count
    return check


def inside_dataset(env: Env, result: Result | None = None) -> None:
    from cases import tree_hash

    from depthkit.io.manifest import read_manifest

    assert (read_manifest(env.root / "ds" / "results") or {}).get("complete") is True
    for frame in ("0000", "0001"):
        _out_is(out=lambda e, f=frame: e.root / "ds" / "results" / f)(env)
    dataset = {k: v for k, v in tree_hash(env.root / "ds").items() if not k.startswith("results")}
    assert dataset == tree_hash(env.inp / "data"), "the dataset changed"


def fewer_keypoints(env: Env, result: Result | None = None) -> None:
    _out_is(out=lambda e: e.root / "kp")(env)
    m = json.loads((env.root / "kp" / "metrics.json").read_text())
    drawn = sum(1 for line in (env.root / "kp" / "sparse.csv").read_text().splitlines()[1:] if line)
    assert 0 < m["samples"] == drawn < 150 and m["sampling"]["samples"] == 150, (m["samples"], drawn)
    assert f"only {drawn} FAST corners" in result.stderr


def replaced(folder: str) -> Callable[[Env, Result | None], None]:
    """The run in `folder` was trained again from scratch: its checkpoints are new files."""
    def check(env: Env, result: Result | None = None) -> None:
        checkpoints_in(folder)(env, result)
        # the checkpoint is a new file; metrics.csv is rewritten too, but a deterministic one-epoch run may write
        # the very same bytes (its seconds are rounded), so only its presence is checked (checkpoints_in)
        assert result is not None and f"{folder}/last.pt" in result.changed, result.changed
    return check


def checkpoints_in(folder: str) -> Callable[[Env, Result | None], None]:
    def check(env: Env, result: Result | None = None) -> None:
        assert (env.root / folder / "last.pt").is_file() and (env.root / folder / "metrics.csv").is_file()
        assert not (env.inp / "runs").exists(), "out_dir resolved against the config's folder"
    return check


def gmd_defaults(env: Env, result: Result | None = None) -> None:
    import yaml

    _out_is(out=lambda e: e.root / "g")(env)
    stages = yaml.safe_load((env.root / "g" / "pipeline.yaml").read_text())["stages"]
    deform = next(s for s in stages if s["stage"] == "deform")
    assert deform["plugin"] == "gmd" and deform["params"]["iterations"] == 10, deform  # gmd's default, not smd's 2


def no_check(env: Env, result: Result | None = None) -> None:
    return None


P = "@p.yaml"
SEGMENT_ONLY = "- {stage: segment, plugin: felzenszwalb}\n"
CLI_CASES: list[Case] = [
    # defect 3: train replaced a previous run silently
    Case("train-previous-run", train_run(), 2, "holds a previous training run",
         what="train into a folder with a run (no --resume)"),
    # defect 7: an explicit --sparse was ignored with --sampler
    Case("sparse-and-sampler", R(gt="@gt.png", sampler="random"), 2, "both set the sparse input",
         what="--sparse with --sampler random"),
    Case("sparse-and-samples", R(gt="@gt.png", samples="50"), 2, "both set the sparse input",
         what="--sparse with --samples (random)"),
    # defect 8: a JPEG label image was accepted
    Case("labels-jpeg", R(pipeline="@mesh.yaml", labels="@l.jpg"), 1, "must be a PNG", jpeg_labels, "labels as a JPEG"),
    # defect 9: validate passed what run always refuses
    Case("validate-no-depth", lambda e: ["validate", e.p("p.yaml")], 2, "no stage produces a depth map",
         text("p.yaml", SEGMENT_ONLY), "validate: no depth-producing stage"),
    Case("run-no-depth", R(pipeline=P), 2, "no stage produces a depth map", text("p.yaml", SEGMENT_ONLY),
         "run: no depth-producing stage"),
    Case("validate-file-no-path", lambda e: ["validate", e.p("p.yaml")], 2, "'path' is required",
         text("p.yaml", "- {stage: predict, plugin: file}\n"), "validate: predict.file without path"),
    Case("validate-file-scale", lambda e: ["validate", e.p("p.yaml")], 2, "parameter 'scale'",
         text("p.yaml", "- {stage: predict, plugin: file, params: {path: gt.png, scale: metres}}\n"),
         "validate: predict.file scale 'metres'"),
    Case("validate-canny-order", lambda e: ["validate", e.p("p.yaml")], 2, "must not exceed",
         text("p.yaml", "- {stage: edge, plugin: rgb-canny, params: {low: 0.9, high: 0.2}}\n"
                        + "- {stage: predict, plugin: linear}\n"),
         "validate: rgb-canny low > high"),
    Case("validate-label-names", lambda e: ["validate", e.p("p.yaml"), "--with", "labels"], 2, "must be text",
         text("p.yaml",
              "- {stage: segment, plugin: labels, params: {names: {1: [a]}}}\n- {stage: predict, plugin: linear}\n"),
         "validate: label name {1: [a]}"),
    Case("labels-names-list", R(pipeline=P, labels="@labels.png"), 2, "must be text",
         text("p.yaml",
              "- {stage: segment, plugin: labels, params: {names: {1: [a]}}}\n- {stage: predict, plugin: linear}\n"),
         "run: label name {1: [a]}"),
    # defect 11: keypoints returned fewer samples than asked, silently
    Case("keypoints-too-many", R(rgb="@kp.png", sparse=None, gt="@gt.png", sampler="keypoints", samples="100000"), 1,
         "valid pixels", textured_rgb, "--sampler keypoints --samples 100000"),
    # defect 12: misleading messages
    Case("tum-no-depth-txt",
         lambda e: ["batch", e.p("linear.yaml"), "--dataset", e.p("tum"), "--samples", "20", "--out",
                    str(e.root / "b")], 1, "depth.txt is missing", half_tum, "TUM folder without depth.txt"),
    Case("cli-max-pixels-1", lambda e: run_args(e) + ["--max-pixels", "1"], 2, "--max-pixels", what="--max-pixels 1"),
    Case("rgb-symlink-loop", R(rgb="@loop.png"), 1, "symbolic link loop", symlink_loop, "RGB path a symlink loop"),
    Case("train-lr-nan", lambda e: ["train", e.p("tnan.yaml"), "--out", str(e.root / "runs" / "n")], 2,
         "lr must be a finite", config("tnan.yaml", "lr: .nan\n"), "train: lr .nan", cwd=""),
    # found by a sweep of the training keys: int()'s ValueError, and OpenCV's out-of-memory error
    Case("train-seed-word",
         lambda e: ["train", e.p("t.yaml"), "--set", "seed=abc", "--out", str(e.root / "runs" / "s")], 2,
         "seed must be an integer", None, "train --set seed=abc", cwd=""),
    Case("train-crop-huge", lambda e: ["train", e.p("t.yaml"), "--set", "crop=[99999,99999]", "--out",
                                       str(e.root / "runs" / "c")], 2, "each 8..4096", None, "train: crop 99999×99999",
         cwd=""),
    Case("k-o3d-no-width", R(intrinsics="@bad.json"), 1, "missing field(s) width",
         text("bad.json", json.dumps({"height": H, "intrinsic_matrix": [40, 0, 0, 0, 40, 0, 23.5, 17.5, 1]})),
         "Open3D intrinsics without width"),
    Case("json-no-depth", R(sparse="@bad.json"), 1, "has no depth", text("bad.json", '[{"u": 209, "v": 0}]'),
         "JSON point without depth"),
    Case("view-save-readonly", lambda e: ["view", str(e.out), "--no-window", "--save", str(e.root / "ro" / "p.png")], 2,
         "cannot write in", readonly_parent, "view --save into a read-only folder", teardown=undo_readonly),
    Case("png-scale-1e9", lambda e: run_args(e) + ["--depth-png-scale", "1e9"], 2, "--depth-png-scale 1000",
         what="--depth-png-scale 1e9"),
    Case("gt-scale-word", R(gt="@gt.png", gt_scale="metres"), 2, "--gt-scale", what="--gt-scale metres"),
    Case("k-fx-1e300", R(intrinsics="@bad.json"), 1, "sane range", text("bad.json", k_json(fx=1e300)),
         "intrinsics fx 1e300"),
    # usability
    Case("view-batch-root", lambda e: ["view", str(e.root / "b"), "--no-window"], 2, "view a frame",
         what="view on a batch run folder"),
    Case("out-inside-dataset-foreign",
         lambda e: ["batch", e.p("linear.yaml"), "--dataset", e.p("data"), "--samples", "20",
                    "--out", e.p("data/rgb"), "--overwrite"], 2, "even --overwrite",
         what="batch --out the dataset's rgb/ --overwrite"),
]

CLI_GOOD_CASES: list[tuple[Case, Callable[[Env, Result | None], None]]] = [
    # defect 3
    (Case("ok-train-overwrite", lambda e: train_run()(e) + ["--overwrite"], 0, "", None,
          "train --overwrite on a previous run"),
     replaced("runs/t")),
    # defect 6: an output folder's pipeline.yaml re-runs, with the same depth
    (Case("ok-rerun-pipeline-yaml",
          lambda e: ["run", str(e.root / "first" / "pipeline.yaml"), "--out", str(e.root / "second")], 0, "", None,
          "run OUT/pipeline.yaml (labels + gt)", prelude=mesh_run("first")), same_depth("first", "second")),
    # defect 11: fewer corners than asked: one warning line, the count recorded
    (Case("ok-keypoints-fewer",
          R(rgb="@kp.png", sparse=None, gt="@gt.png", sampler="keypoints", samples="150", out="@../kp"), 0,
          "corners have valid depth", textured_rgb, "--sampler keypoints --samples 150 (few corners)"),
     fewer_keypoints),
    # usability
    (Case("ok-quiet-after", lambda e: run_args(e, out=str(e.root / "q")) + ["-q"], 0, "", None,
          "-q after the subcommand"),
     stderr_is_empty),
    (Case("ok-verbose-after", lambda e: run_args(e, out=str(e.root / "v")) + ["-v"], 0, "", None,
          "-v after the subcommand"),
     stdout_lists_files),
    (Case("ok-batch-default-samples",
          lambda e: ["batch", e.p("linear.yaml"), "--dataset", e.p("data"), "--limit", "2", "--no-meshes",
                     "--out", str(e.root / "b2")], 0, "no sparse input of its own", None,
          "batch on a dataset without sparse input, no --samples"), sampled(200, "b2")),
    (Case("ok-out-inside-dataset",
          lambda e: ["batch", e.p("linear.yaml"), "--dataset", str(e.root / "ds"), "--samples", "20",
                     "--limit", "2", "--no-meshes", "--out", str(e.root / "ds" / "results")], 0, "",
          second_dataset, "batch --out inside the dataset folder"), inside_dataset),
    (Case("ok-train-resume-finished", lambda e: train_run()(e) + ["--resume"], 0, "already trained all 1 epoch", None,
          "train --resume on a finished run", unchanged=True), no_check),
    (Case("ok-set-deform-swap", lambda e: run_args(e, e.p("mesh.yaml"), out=str(e.root / "g"), labels=e.p("labels.png"))
          + ["--set", "deform=gmd"], 0, "", None, "--set deform=gmd on smd with iterations 2"), gmd_defaults),
    (Case("ok-train-relative-out", lambda e: ["train", e.p("trel.yaml")], 0, "",
          config("trel.yaml", "out_dir: runs/rel\n"), "train: out_dir relative to the current folder", cwd=""),
     checkpoints_in("runs/rel")),
]


# -- the Python API, in a subprocess -------------------------------------------------------------
#: (id, what, statement using IN (the case's in/ folder) and ROOT, expected text of the UsageError)
API_CASES: list[tuple[str, str, str, str]] = [
    ("api-mistyped-keyword", "complete(..., max_sidee=5)",
     "depthkit.complete(IN + '/rgb.png', IN + '/sparse.csv', IN + '/k.json', pipeline=IN + '/linear.yaml', "
     "max_sidee=5)",
     "unknown keyword argument 'max_sidee'"),
    ("api-rgb-none", "complete(None, ...)", "depthkit.complete(None, IN + '/sparse.csv', IN + '/k.json')",
     "rgb: required"),
    ("api-save-inputs-folder", "Completion.save(the inputs' folder)",
     "depthkit.complete(IN + '/rgb.png', IN + '/sparse.csv', IN + '/k.json', pipeline=IN + '/linear.yaml').save(IN)",
     "would replace the folder holding the input"),
    ("api-save-inputs-overwrite", "Completion.save(the inputs' folder, overwrite=True)",
     "depthkit.complete(IN + '/rgb.png', IN + '/sparse.csv', IN + '/k.json', pipeline=IN + '/linear.yaml')"
     ".save(IN, overwrite=True)",
     "would replace the folder holding the input"),
    ("api-save-foreign", "Completion.save(a folder of photos)",
     "depthkit.complete(IN + '/rgb.png', IN + '/sparse.csv', IN + '/k.json', pipeline=IN + '/linear.yaml')"
     ".save(ROOT + '/photos')",
     "pass overwrite=True"),
]


def run_api(statement: str, env: Env, python: str = sys.executable, timeout: float = 60) -> Result:
    """Run `statement` in `python`; a raised error prints `ErrorClass: message` on stdout and exits 3."""
    import time

    from cases import tree_hash

    foreign_out(env)
    code = (f"import sys, depthkit\nIN, ROOT = {str(env.inp)!r}, {str(env.root)!r}\ntry:\n    {statement}\n"
            "except Exception as err:\n    print(f'{type(err).__name__}: {err}'); sys.exit(3)\nprint('no error')\n")
    before = tree_hash(env.root)
    t0 = time.perf_counter()
    done = subprocess.run([python, "-c", code], capture_output=True, env=child_env(), timeout=timeout, cwd=env.root)
    after = tree_hash(env.root)
    changed = sorted(k for k in set(before) | set(after) if before.get(k) != after.get(k))
    return Result(done.returncode, done.stderr.decode("utf-8", "replace"), done.stdout.decode("utf-8", "replace"),
                  changed, time.perf_counter() - t0)


def describe_api(r: Result) -> str:
    """A table cell: what the call raised (class and message, shortened) and what changed on disk."""
    said = r.stdout.strip().splitlines()[-1] if r.stdout.strip() else f"exit {r.code}"
    said = said if len(said) <= 110 else said[:107] + "..."
    return said.replace("|", "\\|") + (f"; {len(r.changed)} path(s) changed on disk" if r.changed else "")
