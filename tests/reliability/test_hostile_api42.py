"""Hostile segmentation/sampling parameters, resumed runs and the Python API (round 42): each case was a defect
before (the docstring of each test says how), through the command line in process (CliRunner) or the Python API;
a refusal is one line naming the parameter, option or argument, no --out left and the inputs unchanged.

- `segment.slic` `n_segments=10**9` (or more superpixels than the image has room for): exit 0 with one object per
  pixel, no mesh and `objects: 0`; refused at validate above 1,000,000, and clamped at run to one superpixel per
  4 pixels of the image, with one warning line naming the image size and the count used;
- `--sampler keypoints` on a flat image: "sampling: no FAST corner of the image has valid depth", naming neither
  the sampler nor the RGB file, and no way out; `run` now names the RGB file, every command the sampler and what
  to use instead (batch/evaluate name the frame in their report, as before);
- `--resume` into a run folder whose manifest.json was deleted: "folder holds files depthkit did not write" (of
  the run's own reports), or, with its frame folders only, every frame run again without a word (skipped 0);
  refused in one line saying the manifest is gone and how to run it afresh, the folder unchanged;
- `predict.guided` `smooth: true` or `adapt: true` with `shrink: false` (and `shrink: true` with `exact: false`):
  taken, the map the same as without them (both work only inside shrink's cross-validation, shrink only on the
  exact correction); their default is now null, "on wherever it applies" (the same maps), and an explicit true
  where it cannot apply is refused at validate, at run and by the plugin called on its own;
- `depthkit.complete` with an integer H×W `sparse` or `gt` map (a uint16 sensor map, millimetres): read as whole
  metres, 600 mm as 600 m under max_depth, with no word (an integer .npy file is refused until its scale is
  given, and sparse_scale is refused for arrays); refused, naming the argument, the dtype and the fix. Integer
  N×3 point arrays (whole pixel u, v) are still taken;
- a one-frame batch whose frame fails: "no frame succeeded: all 1 frames failed (0000), all at load: ..."; it
  says "the only frame failed (0000), at load: ...";
- `Completion.save(simplify=...)` simplified the result's own frame: a second save simplified the simplified meshes
  (159 → 79 → 41 faces) and `result.meshes` no longer matched `result.frame`; `simplify=5` was an AttributeError,
  `{"ratio": "0.5"}` a TypeError, `{"ratio": 0}`, `{"bogus": 1}`, `{"target_faces": 1.5}` and simplify with
  meshes=False were ignored; `point_clouds="no"` and `preview=2` were true. Each is one UsageError now, and save
  leaves the result as it was;
- `depthkit.fuse(..., jobs=2)` (and any multi-worker run) from `python -`: "--jobs: a worker process died while
  starting (exit code None)"; the worker could not re-import the main module '<stdin>' and its OSError was taken
  for "the driver went away", so it ended without a word. The line now says why and what to do;
- `depthkit.fuse(seed=-1)`, `sampling={"bogus": 1}` or `sampling={"detector": "orb"}` (random sampler): every frame
  was skipped one by one, then "DataError: fuse: no frame could be fused (3 skipped: ...)"; `progress="no"` was
  true (progress bars printed). Each is one UsageError before any work now;
- `depthkit.complete(..., "room")` without `labels`: the line told the Python caller to "give --labels (or 'labels'
  in the pipeline's inputs)"; it says "pass labels= (a label map or PNG path)";
- `depthkit.fuse` / `evaluate` `protected="…/pipe.yaml"` (one path as text) was iterated one character at a time,
  so the file was not protected; one path is a list of one now, and anything but paths is one UsageError;
- `Frame(sparse=<uint16 map>)` (or `gt=`) built by hand read 600 mm as 600 m, as `complete()` did; refused;
- `segment.labels` `names: {99999999999: x}`: a class id no int32 label image holds was taken; refused.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from cli_frames import digest, invoke, refused
from cli_result import one_line
from click.testing import CliRunner
from tiny_inputs import write_gradient_frames, write_sequence

from depthkit.cli.main import main
from depthkit.io.images import write_png

ROOM = Path(__file__).resolve().parents[2] / "samples" / "room.yaml"


# -- (1) more superpixels than pixels ------------------------------------------------------------------------------
def test_slic_n_segments_beyond_any_image_is_refused_at_validate(tmp_path):
    """Was exit 0 (validate and run): 10**9 superpixels gave 76,800 one-pixel objects and no mesh."""
    line = one_line(CliRunner().invoke(main, ["-q", "validate", str(ROOM), "--set", "segment=slic", "--set",
                                              "segment.n_segments=1000000000"]), 2)
    assert "segment.slic: parameter 'n_segments' must be ≤ 1000000, got 1000000000" in line


def test_slic_n_segments_beyond_the_image_is_clamped_with_one_warning(caplog):
    """Was `log.segments` = 768 of a 32x24 image (every pixel its own object) without a word; now at most one
    superpixel per 4 pixels, said in one warning line (the default 300 on a small image included)."""
    import logging

    from api_frame import LIN, RGB, SP, K

    import depthkit

    stages = [{"stage": "segment", "plugin": "slic", "params": {"n_segments": 100000}}, *LIN]
    with caplog.at_level(logging.WARNING, logger="depthkit"):
        result = depthkit.complete(RGB, SP, K, pipeline=stages)
    lines = [r.getMessage() for r in caplog.records if r.levelno >= logging.WARNING]
    assert lines == ["frame: segment.slic: n_segments=100000 asks for superpixels of under 4 pixels in the 32x24 "
                     "image; using 192"], lines
    assert 1 < result.frame.log["segments"] <= 192 + 20 and np.all(np.isfinite(result.depth))
    caplog.clear()
    with caplog.at_level(logging.WARNING, logger="depthkit"):  # at the limit: as asked, no line
        depthkit.complete(RGB, SP, K, pipeline=[{**stages[0], "params": {"n_segments": 192}}, *LIN])
    assert not [r for r in caplog.records if r.levelno >= logging.WARNING]


# -- (2) keypoints on a flat image ---------------------------------------------------------------------------------
def test_keypoints_on_a_flat_image_name_the_file_the_sampler_and_a_way_out(tmp_path):
    """`run` said "sampling: no FAST corner of the image has valid depth" (no file, no option, no remedy)."""
    ds = write_gradient_frames(tmp_path / "ds", 1)
    rgb = ds / "rgb" / "0000.png"
    write_png(rgb, np.full((36, 48, 3), 128, np.uint8))
    refused(tmp_path, ds, 1, ["run", tmp_path / "linear.yaml", "--rgb", rgb, "--gt", ds / "depth" / "0000.png",
                              "--intrinsics", ds / "intrinsics.json", "--sampler", "keypoints", "--out",
                              tmp_path / "out"],
            f"depthkit: error: {rgb}: --sampler keypoints: no FAST corner of the image has valid depth (a flat or "
            "smoothly shaded image has none); draw the samples with --sampler random or lidar instead")


@pytest.mark.parametrize("command", ["batch", "evaluate"])
def test_keypoints_on_one_flat_frame_of_a_dataset_fail_that_frame_with_the_same_reason(tmp_path, command):
    """The report's reason was the bare "sampling: no FAST corner ..."; the other frames still run."""
    import csv

    ds = write_gradient_frames(tmp_path / "ds", 2)
    write_png(ds / "rgb" / "0001.png", np.full((36, 48, 3), 128, np.uint8))
    rng = np.random.default_rng(0)
    write_png(ds / "rgb" / "0000.png", rng.integers(0, 256, (36, 48, 3), dtype=np.uint8))  # texture: corners
    before, out = digest(ds), tmp_path / "out"
    extra = ["--no-meshes"] if command == "batch" else []
    result = invoke(tmp_path, command, tmp_path / "linear.yaml", "--dataset", ds, "--sampler", "keypoints",
                    "--samples", "20", *extra, "--out", out)
    one_line(result, 1, "1 of 2 frames failed (0001)", f"see {out / 'failures.csv'}")
    with open(out / "failures.csv") as fh:
        rows = list(csv.DictReader(fh))
    assert [(r["frame"], r["stage"]) for r in rows] == [("0001", "load")]
    assert rows[0]["reason"].startswith("--sampler keypoints: no FAST corner of the image has valid depth")
    assert "--sampler random or lidar" in rows[0]["reason"] and digest(ds) == before


# -- (3) --resume after manifest.json was deleted ------------------------------------------------------------------
@pytest.mark.parametrize("command", ["batch", "evaluate"])
@pytest.mark.parametrize("reports", [True, False])
def test_resume_without_the_run_manifest_says_it_is_gone(tmp_path, command, reports):
    """Was "folder holds files depthkit did not write (failures.csv and 4 more)" with the reports, and exit 0 with
    every frame run again (nothing skipped) with the frame folders alone."""
    ds = write_gradient_frames(tmp_path / "ds", 2)
    out = tmp_path / "out"
    common = [command, tmp_path / "linear.yaml", "--dataset", ds, "--samples", "30", "--out", out,
              *(["--no-meshes"] if command == "batch" else [])]
    assert invoke(tmp_path, *common, "--limit", "1").exit_code == 0
    (out / "manifest.json").unlink()
    if not reports:
        for p in out.iterdir():
            if p.is_file():
                p.unlink()
    before = digest(out)
    again = "again without --resume with --overwrite" if reports else "again without --resume to"
    one_line(invoke(tmp_path, *common, "--resume"), 2,
             f"depthkit: error: --resume: --out {out} holds no manifest.json (deleted?), so there is no run to "
             f"continue", again)
    assert digest(out) == before


# -- (4) predict.guided switches that cannot apply -----------------------------------------------------------------
@pytest.mark.parametrize("command", ["validate", "run"])
@pytest.mark.parametrize(("sets", "needle"), [
    (["predict.shrink=false", "predict.smooth=true"], "parameter 'smooth' (true) applies with shrink (and exact: "
     "true) only; leave smooth out (it is on wherever it applies), or set smooth: false"),
    (["predict.shrink=false", "predict.adapt=true"], "parameter 'adapt' (true) applies with shrink"),
    (["predict.exact=false", "predict.adapt=true"], "parameter 'adapt' (true) applies with shrink"),
    (["predict.exact=false", "predict.shrink=true"], "parameter 'shrink' (true) applies with exact: true only"),
])
def test_a_guided_switch_that_cannot_apply_is_refused(tmp_path, command, sets, needle):
    """Was exit 0: adapt/smooth run only inside shrink's cross-validation, which shrink: false skips."""
    args = ["-q", command, str(ROOM), *[a for s in sets for a in ("--set", s)]]
    if command == "run":
        args += ["--out", str(tmp_path / "out")]
    one_line(CliRunner().invoke(main, args), 2, f"predict.guided: {needle}")
    assert not (tmp_path / "out").exists()


def test_guided_switches_off_or_left_out_run_and_give_the_maps_they_gave():
    """shrink: false alone (the common use) still runs; the defaults give the maps smooth/adapt: true gave."""
    from api_frame import RGB, SP, K

    import depthkit
    from depthkit.errors import UsageError
    from depthkit.registry import get

    guided = [{"stage": "predict", "plugin": "guided"}]
    default = depthkit.complete(RGB, SP, K, pipeline=guided).depth
    on = depthkit.complete(RGB, SP, K, pipeline=guided, predict={"shrink": True, "smooth": True, "adapt": True})
    assert np.array_equal(default, on.depth)
    off = depthkit.complete(RGB, SP, K, pipeline=guided, predict={"shrink": False})
    assert np.array_equal(off.depth, depthkit.complete(RGB, SP, K, pipeline=guided, predict={
        "shrink": False, "smooth": False, "adapt": False}).depth)
    with pytest.raises(UsageError, match="parameter 'adapt' \\(true\\) applies with shrink"):
        get("predict", "guided")(shrink=False, adapt=True)(on.frame)  # the plugin on its own refuses it too


# -- (5) integer depth maps given to the Python API ----------------------------------------------------------------
@pytest.mark.parametrize("arg", ["sparse", "gt"])
@pytest.mark.parametrize("dtype", [np.uint16, np.int32])
def test_complete_refuses_an_integer_depth_map_with_no_unit(arg, dtype):
    """Was taken: `sparse` of 600..840 (millimetres at 0.3 m scale) gave a map of 600..840 m, exit 0."""
    from api_frame import GT, LIN, RGB, SP, K

    import depthkit
    from depthkit.errors import DataError

    given = ((SP if arg == "sparse" else GT) * 300).astype(dtype)
    kept = given.copy()
    kw = {"sparse": SP, "gt": None, arg: given}
    with pytest.raises(DataError) as err:
        depthkit.complete(RGB, kw["sparse"], K, LIN, gt=kw["gt"])
    assert str(err.value) == (f"{arg}: an H×W map of integers ({np.dtype(dtype)}) has no unit, and array values are "
                              f"read as metres; pass it as float metres (e.g. {arg} / 1000.0 for millimetres), or "
                              f"its depth PNG file with {arg}_scale")
    assert np.array_equal(given, kept)


def test_complete_still_takes_integer_point_lists():
    """N×3 (u, v, depth) points of whole pixels and metres stay valid."""
    from api_frame import LIN, RGB, K

    import depthkit

    pts = np.array([[3, 3, 2], [20, 5, 3], [10, 18, 2], [30, 20, 3]])
    result = depthkit.complete(RGB, pts, K, LIN)
    assert result.depth[3, 3] == 2.0 and result.depth[5, 20] == 3.0


# -- (6) a one-frame batch that fails ------------------------------------------------------------------------------
def test_a_one_frame_batch_that_fails_says_the_only_frame(tmp_path):
    """Was "no frame succeeded: all 1 frames failed (0000), all at load: ..."."""
    ds = write_gradient_frames(tmp_path / "ds", 1)
    line = one_line(invoke(tmp_path, "batch", tmp_path / "linear.yaml", "--dataset", ds, "--sampler", "keypoints",
                           "--no-meshes", "--out", tmp_path / "out"), 1,
                    "depthkit: error: no frame succeeded: the only frame failed (0000), at load: --sampler keypoints:")
    assert "all 1 frames" not in line


# -- (7) Completion.save keywords ------------------------------------------------------------------------------------
MESHED = [{"stage": "segment", "plugin": "slic", "params": {"n_segments": 2}}, {"stage": "predict", "plugin": "linear"},
          {"type": "project.pinhole"}, {"stage": "triangulate", "plugin": "grid"},
          {"stage": "deform", "plugin": "smd", "params": {"iterations": 2}},
          {"stage": "rasterize", "plugin": "raycast"}]


def test_save_with_simplify_leaves_the_result_as_it_was(tmp_path):
    """A second save(simplify={"ratio": 0.5}) wrote meshes of a quarter of the faces: the first had replaced them."""
    import open3d as o3d
    from api_frame import RGB, SP, K

    import depthkit

    result = depthkit.complete(RGB, SP, K, pipeline=MESHED)
    faces = {oid: len(m.triangles) for oid, m in result.frame.meshes_deformed.items()}
    log = dict(result.frame.log)
    written = [result.save(tmp_path / name, simplify={"ratio": 0.5}) for name in ("a", "b")]
    assert {oid: len(m.triangles) for oid, m in result.frame.meshes_deformed.items()} == faces
    assert result.frame.log == log
    plys = [sorted(len(o3d.io.read_triangle_mesh(str(p)).triangles) for p in w if p.suffix == ".ply"
                   and p.parent.name == "objects") for w in written]
    assert plys[0] == plys[1] and plys[0] and sum(plys[0]) < sum(faces.values())


@pytest.mark.parametrize(("kw", "match"), [
    ({"simplify": 5}, "simplify: expected None or a dict of ratio, target_faces, min_component_faces, got int"),
    ({"simplify": {"ratio": "0.5"}}, "simplify: 'ratio' expected a fraction of the faces in (0, 1], got '0.5'"),
    ({"simplify": {"ratio": 0}}, "simplify: 'ratio' expected a fraction of the faces in (0, 1], got 0"),
    ({"simplify": {"bogus": 1}}, "simplify: unknown key 'bogus' (keys: ratio, target_faces, min_component_faces)"),
    ({"simplify": {"target_faces": 1.5}}, "simplify: 'target_faces' expected a whole number of faces in 1..2147483647"),
    ({"simplify": {"ratio": 0.5}, "meshes": False}, "simplify: shapes the exported meshes, and meshes=False writes"),
    ({"point_clouds": "no"}, "point_clouds: expected True or False, got 'no'"),
    ({"preview": 2}, "preview: expected True or False, got 2"),
])
def test_save_keywords_of_the_wrong_kind_are_one_usage_error(tmp_path, kw, match):
    """Were an AttributeError or TypeError from inside the writers, or taken (ignored, or "no" as true)."""
    from api_frame import RGB, SP, K

    import depthkit
    from depthkit.errors import UsageError

    result = depthkit.complete(RGB, SP, K, pipeline=MESHED)
    with pytest.raises(UsageError) as err:
        result.save(tmp_path / "out", **kw)
    assert str(err.value).startswith(match) and "\n" not in str(err.value)
    assert not (tmp_path / "out").exists()


# -- (8) workers started from `python -` ---------------------------------------------------------------------------
def test_workers_started_from_stdin_say_why_they_cannot_start(tmp_path):
    """Was "UsageError --jobs: a worker process died while starting (exit code None)"."""
    import subprocess
    import sys

    from cases import child_env

    seq, _ = write_sequence(tmp_path, 2)
    code = ("import depthkit\n"
            "try:\n"
            f"    depthkit.fuse([{{'stage': 'predict', 'plugin': 'linear'}}], {str(seq)!r}, jobs=2)\n"
            "except depthkit.UsageError as err:\n"
            "    print('UsageError:', err)\n")
    done = subprocess.run([sys.executable, "-"], input=code, capture_output=True, text=True, env=child_env(),
                          cwd=tmp_path, timeout=120)
    assert done.stdout.strip() == (f"UsageError: a worker could not start: it re-imports the main module "
                                   f"{tmp_path / '<stdin>'}, which is no file it can read (No such file or "
                                   "directory); run the code from a script file, or with one job"), done


# -- (9) depthkit.fuse sampling keywords ----------------------------------------------------------------------------
@pytest.mark.parametrize(("kw", "match"), [
    ({"seed": -1}, "seed: expected an integer ≥ 0, got -1"),
    ({"sampling": {"seed": -1}}, "seed: expected an integer ≥ 0, got -1"),
    ({"sampling": {"bogus": 1}}, "sampling: unknown keyword 'bogus' (Sample.to_frame takes samples, seed, sampler"),
    ({"sampling": {"detector": "orb"}}, "--sampler random: does not take --detector"),
    ({"progress": "no"}, "progress: expected True or False, got 'no'"),
])
def test_fuse_refuses_sampling_every_frame_would_refuse_before_any_work(tmp_path, kw, match):
    """Were a warning per frame ("fuse: frame ... skipped: completion failed in load: ...") and then a DataError."""
    import depthkit
    from depthkit.errors import UsageError

    seq, _ = write_sequence(tmp_path, 3)
    before = digest(seq)
    with pytest.raises(UsageError) as err:
        depthkit.fuse([{"stage": "predict", "plugin": "linear"}], seq, tmp_path / "out", **kw)
    assert str(err.value).startswith(match), str(err.value)
    assert not (tmp_path / "out").exists() and digest(seq) == before


# -- (10) a stage's line in the API's words ------------------------------------------------------------------------
def test_complete_without_labels_for_segment_labels_names_the_keyword():
    """Was "segment.labels: needs a label image: give --labels (or 'labels' in the pipeline's inputs), or ..."."""
    from api_frame import RGB, SP, K

    import depthkit
    from depthkit.errors import UsageError

    with pytest.raises(UsageError) as err:
        depthkit.complete(RGB, SP, K, "room")
    assert str(err.value) == ("segment.labels: needs a label image: pass labels= (a label map or PNG path), or set "
                              "its 'path' parameter")


# -- (11) protected= as one path -------------------------------------------------------------------------------------
@pytest.mark.parametrize("call", ["fuse", "evaluate"])
def test_one_protected_path_given_as_text_is_protected(tmp_path, call):
    """Was a text iterated as one path per character ('/', 't', 'm', ...): a pipeline file inside --out, named by
    protected='…/out/pipe.yaml', was not protected, and --overwrite replaced the folder holding it."""
    import depthkit
    from depthkit.datasets import open_dataset
    from depthkit.errors import UsageError
    from depthkit.evaluation import evaluate
    from depthkit.pipeline import Pipeline

    seq, _ = write_sequence(tmp_path, 3)
    out = tmp_path / "out"
    out.mkdir()
    pipe = out / "pipe.yaml"
    pipe.write_text("- {stage: predict, plugin: linear}\n")
    before = digest(tmp_path)
    with pytest.raises(UsageError) as err:
        if call == "fuse":
            depthkit.fuse(str(pipe), seq, out, overwrite=True, protected=str(pipe))
        else:
            evaluate(Pipeline.from_file(pipe), open_dataset(seq), out_dir=out, overwrite=True, protected=str(pipe),
                     progress=False)
    assert "pipe.yaml" in str(err.value), str(err.value)
    assert digest(tmp_path) == before


@pytest.mark.parametrize("bad", [3, ["a.yaml", 3], {"a.yaml"}])
def test_protected_of_another_kind_is_one_usage_error(tmp_path, bad):
    """Were not checked: an int, a set or a list holding a number gave no UsageError before the run."""
    import depthkit
    from depthkit.errors import UsageError

    seq, _ = write_sequence(tmp_path, 3)
    with pytest.raises(UsageError, match="protected=: expected a path or a list of paths"):
        depthkit.fuse([{"stage": "predict", "plugin": "linear"}], seq, tmp_path / "out", protected=bad)
    assert not (tmp_path / "out").exists()


# -- (12) a Frame built by hand from an integer map ------------------------------------------------------------------
@pytest.mark.parametrize("field", ["sparse", "gt"])
def test_a_frame_of_an_integer_depth_map_is_refused(field):
    """Was a Frame whose 600 (a uint16 millimetre map) was 600 m, as complete() took it before (case 5)."""
    from api_frame import RGB, SP, K

    from depthkit.errors import DataError
    from depthkit.frame import Frame

    k = K
    maps = {"sparse": np.asarray(SP, np.float32), "gt": None}
    maps[field] = (np.asarray(SP) * 1000).astype(np.uint16)
    with pytest.raises(DataError, match=rf"^{field}: an H×W map of integers \(uint16\) has no unit"):
        Frame(rgb=RGB, intrinsics=k, **maps)
    maps[field] = maps[field] / 1000.0
    assert Frame(rgb=RGB, intrinsics=k, **maps).sparse.dtype == np.float32


# -- (13) a class name no label image can hold ----------------------------------------------------------------------
def test_a_class_id_above_int32_is_refused_at_validate(tmp_path):
    """`segment.labels` `names: {99999999999: x}` was taken: labels are int32, so the name could never be used."""
    line = one_line(CliRunner().invoke(main, ["-q", "validate", str(ROOM), "--set",
                                              "segment.names={99999999999: box}"]), 2)
    assert line.endswith("segment.labels: names: class id 99999999999 is above 2147483647, the largest label value "
                         "(labels are int32)"), line
    assert CliRunner().invoke(main, ["-q", "validate", str(ROOM), "--set", "segment.names={2147483647: box}"]) \
        .exit_code == 0
