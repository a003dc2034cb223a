"""`depthkit sfm` for real (pycolmap, CPU) on six small TUM frames, then the model as a dataset: registers,
completes, fuses."""
from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

pytest.importorskip("pycolmap")

from depthkit.cli.main import main  # noqa: E402
from depthkit.datasets import open_dataset  # noqa: E402
from depthkit.errors import DataError  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
DATA = Path(os.environ.get("DEPTHKIT_DATA") or REPO.parent / "shared" / "data").absolute()  # as tests/conftest.py

LINEAR = "- {stage: predict, plugin: linear}\n"


def invoke(args):
    return CliRunner().invoke(main, [str(a) for a in args], catch_exceptions=False)


@pytest.fixture(scope="module")
def small_frames(tmp_path_factory):
    """A frame folder (rgb/, depth/ .npy metres, intrinsics.json, frames.csv) of 6 TUM frames at 320×240."""
    import cv2

    from depthkit.datasets.tum import open_tum
    from depthkit.io.images import write_png

    if not (DATA / "rgbd_dataset_freiburg1_rpy").is_dir():
        pytest.skip(f"real data folder {DATA / 'rgbd_dataset_freiburg1_rpy'} is absent (set DEPTHKIT_DATA)")
    tum = open_tum(DATA / "rgbd_dataset_freiburg1_rpy")
    root = tmp_path_factory.mktemp("frames")
    (root / "rgb").mkdir()
    (root / "depth").mkdir()
    names = []
    for i in range(60, 78, 3):
        s = tum[i]
        name = f"f{i:03d}"
        write_png(root / "rgb" / f"{name}.png", cv2.resize(s.rgb, (320, 240), interpolation=cv2.INTER_AREA))
        np.save(root / "depth" / f"{name}.npy", cv2.resize(s.gt, (320, 240), interpolation=cv2.INTER_NEAREST))
        names.append(name)
    k = tum[0].intrinsics
    (root / "intrinsics.json").write_text(json.dumps({"fx": k.fx / 2, "fy": k.fy / 2, "cx": (k.cx + 0.5) / 2 - 0.5,
                                                      "cy": (k.cy + 0.5) / 2 - 0.5, "width": 320, "height": 240,
                                                      "depth_scale": 5000.0}))
    (root / "frames.csv").write_text("frame,scene\n" + "".join(f"{n},rpy\n" for n in names))
    return root


@pytest.fixture(scope="module")
def model(small_frames, tmp_path_factory):
    out = tmp_path_factory.mktemp("sfm") / "model"
    r = invoke(["sfm", small_frames, "--out", out])
    assert r.exit_code == 0, r.output
    assert "registered 6/6 images" in r.stdout
    return out


def test_sfm_writes_colmaps_layout(model):
    assert (model / "sparse" / "0" / "cameras.bin").is_file() and (model / "database.db").is_file()
    assert sorted(p.name for p in (model / "images").iterdir())[0] == "f060.png"
    assert (model / "images" / "f060.png").is_symlink() and (model / "depth" / "f060.npy").is_symlink()
    state = json.loads((model / "depthkit-sfm.json").read_text())
    assert state["phase"] == "done"
    assert state["report"]["registered"] == 6 and state["report"]["matcher"] == "exhaustive"
    assert set(state["seconds"]) == {"prepare", "extract", "match", "map"}
    ds = open_dataset(model)
    assert len(ds) == 6 and ds[0].intrinsics.fx == pytest.approx(517.3 / 2)
    assert np.count_nonzero(ds[0].sparse) > 30


def test_the_same_images_give_the_same_model_bit_for_bit(model, small_frames, tmp_path):
    """Extraction on one thread numbers the images in input order (on two, in the order the threads finished them,
    and the matches and the model changed from run to run); matching and mapping on every core stay reproducible."""
    import sqlite3

    again = tmp_path / "again"
    r = invoke(["-q", "sfm", small_frames, "--out", again])
    assert r.exit_code == 0, r.output

    def tables(folder: Path) -> list:
        db = sqlite3.connect(folder / "database.db")
        try:
            return [db.execute(f"SELECT * FROM {t} ORDER BY 1").fetchall()
                    for t in ("images", "keypoints", "matches", "two_view_geometries")]
        finally:
            db.close()

    first, second = tables(model), tables(again)
    assert [row[1] for row in first[0]] == sorted(row[1] for row in first[0])  # ids in name order
    for t in range(4):
        assert first[t] == second[t], t
    for name in ("cameras.bin", "images.bin", "points3D.bin"):
        assert (again / "sparse" / "0" / name).read_bytes() == (model / "sparse" / "0" / name).read_bytes(), name


def test_rerun_refused_and_resume_is_a_no_op(model, small_frames):
    r = invoke(["sfm", small_frames, "--out", model])
    assert r.exit_code == 2 and "already holds a finished SfM model" in r.stderr
    r = invoke(["sfm", small_frames, "--out", model, "--resume"])
    assert r.exit_code == 0 and "registered 6/6" in r.stdout


def test_resume_continues_after_the_last_finished_phase(model, small_frames, tmp_path):
    import shutil

    copy = tmp_path / "model"
    shutil.copytree(model, copy, symlinks=True)
    state = json.loads((copy / "depthkit-sfm.json").read_text())
    state["phase"] = "match"  # as a run stopped while mapping leaves it
    state.pop("report")
    shutil.rmtree(copy / "sparse")
    (copy / "depthkit-sfm.json").write_text(json.dumps(state))
    r = invoke(["sfm", small_frames, "--out", copy])
    assert r.exit_code == 2 and "half-written sfm run (last finished phase: match)" in r.stderr
    r = invoke(["sfm", small_frames, "--out", copy, "--resume"])
    assert r.exit_code == 0, r.output
    assert "extract" not in r.stderr and "map: incremental mapping" in r.stderr
    assert (copy / "sparse" / "0" / "points3D.bin").is_file()
    assert json.loads((copy / "depthkit-sfm.json").read_text())["phase"] == "done"


def test_a_folder_another_sfm_is_writing_is_refused_even_with_resume_or_overwrite(model, small_frames, tmp_path):
    import shutil

    copy = tmp_path / "model"
    shutil.copytree(model, copy, symlinks=True)
    state = json.loads((copy / "depthkit-sfm.json").read_text())
    state["phase"] = "extract"
    state.pop("report")
    writer = subprocess.Popen(["sleep", "60"])  # a live process in the writer's place
    try:
        state["pid"] = writer.pid
        (copy / "depthkit-sfm.json").write_text(json.dumps(state))
        for flag in ("--resume", "--overwrite"):
            r = invoke(["sfm", small_frames, "--out", copy, flag])
            assert r.exit_code == 1 and f"another depthkit sfm (pid {writer.pid}) is writing" in r.stderr, r.stderr
        assert (copy / "database.db").is_file()  # untouched
    finally:
        writer.kill()
        writer.wait()
    r = invoke(["sfm", small_frames, "--out", copy])  # the writer is gone: an ordinary half-written run
    assert r.exit_code == 2 and "half-written sfm run (last finished phase: extract)" in r.stderr


def test_evaluate_and_fuse_from_the_model(model, tmp_path):
    (tmp_path / "linear.yaml").write_text(LINEAR)
    r = invoke(["-q", "evaluate", tmp_path / "linear.yaml", "--dataset", model, "--sampler", "dataset", "--scale-from",
                "gt", "--out", tmp_path / "ev"])
    assert r.exit_code == 0, r.output
    summary = json.loads((tmp_path / "ev" / "summary.json").read_text())
    assert summary["dataset"]["kind"] == "colmap" and summary["dataset"]["scale"]["mode"] == "gt"
    assert 1e-3 < summary["dataset"]["scale"]["factor"] < 1e3 and summary["frames"] == 6 and summary["mae"] < 1.0
    record = json.loads(next((tmp_path / "ev" / "frames").glob("*/record.json")).read_text())
    assert record["scale"]["mode"] == "gt"
    factor = summary["dataset"]["scale"]["factor"]
    r = invoke(["-q", "fuse", tmp_path / "linear.yaml", "--dataset", model, "--sampler", "dataset", "--poses",
                "dataset", "--scale", factor, "--voxel", "0.03", "--min-views", "1", "--out", tmp_path / "fused"])
    assert r.exit_code == 0, r.output
    metrics = json.loads((tmp_path / "fused" / "metrics.json").read_text())
    assert metrics["frames"]["fused"] == 6 and metrics["scene"]["triangles"] > 1000
    assert metrics["config"]["scale"] == {"mode": "given", "factor": factor}
    assert (tmp_path / "fused" / "trajectory.txt").is_file() and (tmp_path / "fused" / "scene.ply").is_file()


@pytest.mark.usefixtures("sigint_default")
@pytest.mark.parametrize("sig", ["SIGTERM", "SIGINT"])
def test_a_signal_mid_phase_stops_colmap_and_says_what_stays(small_frames, tmp_path, sig):
    """Importing pycolmap installs glog's handlers (a stack trace, death by the signal): depthkit's own are put
    back, so the line, the exit code and the half-written folder are as for any other command."""
    import signal
    import time

    out = tmp_path / "m"
    proc = subprocess.Popen([sys.executable, "-m", "depthkit.cli.main", "sfm", str(small_frames), "--out", str(out)],
                            stderr=subprocess.PIPE, text=True, start_new_session=True)
    seen = []
    for line in proc.stderr:  # wait for the extraction child
        seen.append(line)
        if line.startswith("sfm: extract:"):
            break
    children: list[str] = []
    deadline = time.monotonic() + 30
    while time.monotonic() < deadline and not any("depthkit.colmap_process" in c for c in children):
        kids = Path(f"/proc/{proc.pid}/task/{proc.pid}/children").read_text().split()
        children = [Path(f"/proc/{k}/cmdline").read_bytes().decode(errors="replace") for k in kids
                    if Path(f"/proc/{k}/cmdline").exists()]
        time.sleep(0.05)
    colmap = [int(k) for k in Path(f"/proc/{proc.pid}/task/{proc.pid}/children").read_text().split()
              if "depthkit.colmap_process" in Path(f"/proc/{k}/cmdline").read_bytes().decode(errors="replace")]
    assert colmap, seen
    number = getattr(signal, sig)
    if sig == "SIGINT":
        os.killpg(proc.pid, number)  # Ctrl-C reaches the whole process group
    else:
        proc.send_signal(number)
    err = proc.communicate(timeout=60)[1]
    assert proc.returncode == 128 + number, err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1 and f"interrupted by {sig}" in lines[0], err
    assert "half-written (last finished phase: prepare); rerun with --resume" in lines[0]
    time.sleep(0.5)
    assert not Path(f"/proc/{colmap[0]}").exists() or "Z" in Path(f"/proc/{colmap[0]}/stat").read_text().split()[2]


def test_images_colmap_cannot_use_are_named_before_it_runs(small_frames, tmp_path):
    """A garbage file (COLMAP skips it without a word), a 1×1 image (its SIFT ends the process), a --camera whose
    principal point lies outside the images: one line each, nothing written."""
    import shutil

    for name, data in [("garbage", b"not a png"), ("tiny", None)]:
        folder = tmp_path / name
        shutil.copytree(small_frames / "rgb", folder)
        bad = folder / "zz.png"
        if data is None:
            from depthkit.io.images import write_png

            write_png(bad, np.zeros((1, 1, 3), np.uint8))
        else:
            bad.write_bytes(data)
        r = invoke(["sfm", folder, "--out", tmp_path / f"m_{name}"])
        assert r.exit_code == 1 and "sfm: 1 of 7 images cannot be used" in r.stderr and str(bad) in r.stderr, r.stderr
        assert len(r.stderr.strip().splitlines()) == 1 and not (tmp_path / f"m_{name}").exists()
    r = invoke(["sfm", small_frames / "rgb", "--camera", "PINHOLE:258,258,500,120", "--out", tmp_path / "m_pp"])
    assert r.exit_code == 2 and "principal point (500, 120) lies outside the 320x240 images" in r.stderr, r.stderr
    assert not (tmp_path / "m_pp").exists()


def test_without_pycolmap_one_line_hint(small_frames, tmp_path):
    (tmp_path / "fake").mkdir()
    (tmp_path / "fake" / "pycolmap.py").write_text("raise ImportError('no pycolmap here')\n")
    env = {"PYTHONPATH": str(tmp_path / "fake"), "PATH": "/usr/bin:/bin"}
    done = subprocess.run([sys.executable, "-m", "depthkit.cli.main", "sfm", str(small_frames), "--out",
                           str(tmp_path / "m")], capture_output=True, text=True, env=env, timeout=120)
    assert done.returncode == 2
    lines = [ln for ln in done.stderr.splitlines() if ln.strip()]
    assert lines == ["depthkit: error: depthkit sfm needs pycolmap, which is not installed: pip install "
                     "'depthkit[colmap]'"]
    assert not (tmp_path / "m").exists()


def test_tum_source_brings_the_published_distortion(tmp_path):
    """fr1's images are not undistorted: `sfm` gives COLMAP its FULL_OPENCV calibration; fr3 (none) and an
    intrinsics.json stay PINHOLE. The k3 of 1.16 is over COLMAP's max_extra_param, which `_map` raises."""
    from depthkit.sfm import CameraSpec, list_source

    for name, want in (("rgbd_dataset_freiburg1_x", "FULL_OPENCV:517.3,516.5,318.6,255.3,0.2624,-0.9531,-0.0054,"
                                                    "0.0026,1.1633,0,0,0"),
                       ("rgbd_dataset_freiburg3_x", "PINHOLE:535.4,539.2,320.1,247.6")):
        root = tmp_path / name
        (root / "rgb").mkdir(parents=True)
        (root / "rgb.txt").write_text("# color\n1.0 rgb/1.0.png\n2.0 rgb/2.0.png\n")
        for t in ("1.0", "2.0"):
            (root / "rgb" / f"{t}.png").write_bytes(b"")  # listed files must exist; nothing is decoded
        assert list_source(root).camera == want
    spec = CameraSpec.parse(list_source(tmp_path / "rgbd_dataset_freiburg1_x").camera)
    assert spec.model == "FULL_OPENCV" and spec.params[2:4] == (319.1, 255.8) and spec.params[8] == 1.1633
    (tmp_path / "rgbd_dataset_freiburg1_x" / "intrinsics.json").write_text(
        '{"fx": 500, "fy": 500, "cx": 320, "cy": 240, "width": 640, "height": 480}')
    assert list_source(tmp_path / "rgbd_dataset_freiburg1_x").camera == "PINHOLE:500.0,500.0,320.0,240.0"


def test_tum_source_from_an_associations_list(tmp_path):
    """A TUM copy with only associate.py's output: `sfm` lists its RGB frames in time order, each with its depth."""
    from depthkit.sfm import list_source

    root = tmp_path / "rgbd_dataset_freiburg1_x"
    (root / "rgb").mkdir(parents=True)
    (root / "depth").mkdir()
    for t in ("1.0", "2.0", "3.0"):
        (root / "rgb" / f"{t}.png").write_bytes(b"")
        (root / "depth" / f"{t}1.png").write_bytes(b"")
    (root / "associations.txt").write_text("2.0 rgb/2.0.png 2.01 depth/2.01.png\n1.0 rgb/1.0.png 1.01 depth/1.01.png\n"
                                           "3.0 rgb/3.0.png 3.01 depth/3.01.png\n")
    source = list_source(root, every=2)
    assert source.kind == "tum" and [im.name for im in source.images] == ["1.0.png", "3.0.png"]
    assert [Path(im.depth).name for im in source.images] == ["1.01.png", "3.01.png"]
    assert source.camera.startswith("FULL_OPENCV:517.3")


def _photos(root, sizes):
    from depthkit.io.images import write_png

    root.mkdir()
    rng = np.random.default_rng(0)
    for i, (w, h) in enumerate(sizes):
        write_png(root / f"{i}.png", rng.integers(0, 255, (h, w, 3), dtype=np.uint8))
    return root


def test_a_damaged_state_file_is_one_line_and_overwrite_replaces_it(tmp_path):
    from depthkit.errors import UsageError
    from depthkit.sfm import STATE_FILE, _stored_report, check_out, list_source

    source = list_source(_photos(tmp_path / "p", [(64, 48)] * 3))
    out = tmp_path / "model"
    (out / "images").mkdir(parents=True)
    (out / STATE_FILE).write_text("{cut sho")
    with pytest.raises(UsageError, match=r"depthkit-sfm.json is not a readable sfm state \(damaged or edited\?\); "
                                         r"pass --overwrite"):
        check_out(out, source, {}, resume=True, overwrite=False)
    assert check_out(out, source, {}, resume=False, overwrite=True) == "prepare" and not any(out.iterdir())
    (out / STATE_FILE).write_text(json.dumps({"phase": "done", "config": {"a": 1}, "report": {"registered": 3}}))
    assert check_out(out, source, {"a": 1}, resume=True, overwrite=False) == "done"
    with pytest.raises(UsageError, match=r"--resume: .*depthkit-sfm.json marks the model finished but holds no "
                                         r"readable report"):
        _stored_report(out)  # was an internal KeyError


def test_one_camera_for_images_of_several_sizes_is_refused(tmp_path):
    """Mapping registered nothing: COLMAP's shared camera fits one image size."""
    from depthkit.errors import UsageError
    from depthkit.sfm import CameraSpec, check_images, list_source

    source = list_source(_photos(tmp_path / "p", [(64, 48), (64, 48), (80, 60)]))
    with pytest.raises(UsageError, match=r"--camera: the images come in 2 sizes \(64x48, 80x60\); one camera"):
        check_images(source, CameraSpec.parse("PINHOLE:50,50,31.5,23.5"))
    assert check_images(source, None) == 80 * 60  # estimated: a camera per size


def test_a_frame_folders_lens_distortion_goes_to_colmap(tmp_path):
    """intrinsics.json's dist_coeffs were dropped: COLMAP got a PINHOLE camera for distorted images."""
    from depthkit.sfm import CameraSpec, list_source

    (tmp_path / "rgb").mkdir()
    for n in ("a", "b"):
        (tmp_path / "rgb" / f"{n}.png").write_bytes(b"")
    (tmp_path / "frames.csv").write_text("frame\na\nb\n")
    k = {"fx": 500, "fy": 500, "cx": 320, "cy": 240, "width": 640, "height": 480}
    (tmp_path / "intrinsics.json").write_text(json.dumps({**k, "dist_coeffs": [-0.2, 0.05, 0.001, 0, 0]}))
    spec = CameraSpec.parse(list_source(tmp_path).camera)
    assert spec.model == "FULL_OPENCV" and spec.params[4:] == (-0.2, 0.05, 0.001, 0, 0, 0, 0, 0)
    (tmp_path / "intrinsics.json").write_text(json.dumps({**k, "dist_coeffs": [0, 0, 0, 0]}))
    assert list_source(tmp_path).camera == "PINHOLE:500,500,320,240"
    (tmp_path / "intrinsics.json").write_text(json.dumps({**k, "dist_coeffs": [0.1] + [0] * 11 + [0.01, 0]}))
    with pytest.raises(DataError, match=r"intrinsics.json: field 'dist_coeffs' has thin-prism or tilt coefficients"):
        list_source(tmp_path)


def test_an_sfm_started_into_a_folder_another_run_has_claimed_is_refused_in_one_line(small_frames, tmp_path):
    """Two sfm runs started at once both passed the state file's pid check (neither had written it yet):
    the run now claims --out first, as batch/evaluate/fuse do, and the second is one line, exit 1."""
    out = tmp_path / "model"
    holder = subprocess.Popen([sys.executable, "-c", "import sys, time; from depthkit.io.outfolder import claim_folder;"
                               f"claim_folder({str(out)!r}, 'x'); print('held', flush=True); time.sleep(60)"],
                              stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout is not None and holder.stdout.readline().strip() == "held"
        r = invoke(["sfm", small_frames, "--out", out])
        assert r.exit_code == 1 and f"(pid {holder.pid}) is writing this folder" in r.stderr, r.stderr
        assert len(r.stderr.strip().splitlines()) == 1 and not out.exists()
    finally:
        holder.kill()
        holder.wait()


@pytest.mark.parametrize("threads", ["2", -1, True, 1.5])
def test_a_bad_thread_count_is_one_usage_error_before_any_write(small_frames, tmp_path, threads):
    from depthkit.errors import UsageError
    from depthkit.sfm import list_source, run_sfm

    with pytest.raises(UsageError, match="^threads: expected a whole number of threads"):
        run_sfm(list_source(small_frames), tmp_path / "m", threads=threads, progress=False)
    assert not (tmp_path / "m").exists() and list(tmp_path.iterdir()) == []
