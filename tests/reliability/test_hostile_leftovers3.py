"""Leftovers of the reliability rounds, third part: `sfm` on a frame folder without frames.csv, `view` of a named
pipe, hidden files in a COLMAP model's images/, undecodable path bytes on the progress and summary lines, a
`--min-views` that can never be met, and a TUM side file that is a named pipe a writer holds open."""
from __future__ import annotations

import importlib.util
import logging
import os
from pathlib import Path

import pytest
from cli_result import depthkit, one_line, refused
from click.testing import CliRunner
from colmap_frame import write_two_image_model
from tiny_inputs import write_gradient_frames, write_sequence

from depthkit.cli.main import main
from depthkit.errors import DataError

LATIN = os.fsdecode(b"caf\xe9")  # a name that is not UTF-8 (legal on Linux)
#: `depthkit sfm` needs the optional pycolmap (the `colmap` extra) before it reads its input.
needs_pycolmap = pytest.mark.skipif(importlib.util.find_spec("pycolmap") is None, reason="pycolmap not installed")


def cli(*args: str | Path):
    return CliRunner().invoke(main, [str(a) for a in args])


# -- 1. sfm on a frame folder without frames.csv ------------------------------------------------------------------
def test_sfm_reads_a_frame_folder_without_frames_csv_from_rgb_in_name_order(tmp_path):
    """`rgb/` + `depth/` + intrinsics.json (what `batch` reads): "needs at least 2 images, found 0" before."""
    from depthkit.sfm import list_source

    ds = write_gradient_frames(tmp_path / "ds", 3)
    (ds / "rgb" / "._0001.png").write_bytes(b"\x00\x05\x16\x07 AppleDouble")
    source = list_source(ds)
    assert source.kind == "frames" and [i.name for i in source.images] == ["0000.png", "0001.png", "0002.png"]
    assert [Path(i.depth).name for i in source.images if i.depth] == ["0000.png", "0001.png", "0002.png"]
    assert source.camera == "PINHOLE:40.0,40.0,23.5,17.5" and source.depth_scale == 1000.0
    assert [i.name for i in list_source(ds, every=2).images] == ["0000.png", "0002.png"]


def test_sfm_reads_rgb_alone_when_the_top_level_holds_no_image(tmp_path):
    from depthkit.sfm import list_source

    ds = write_gradient_frames(tmp_path / "ds", 2)
    for p in (ds / "depth").iterdir():
        p.unlink()
    (ds / "depth").rmdir()
    assert [i.name for i in list_source(ds).images] == ["0000.png", "0001.png"]


@needs_pycolmap
def test_sfm_on_a_frame_folder_counts_its_frames_and_scene_needs_frames_csv(tmp_path):
    ds = write_gradient_frames(tmp_path / "ds", 3)
    out = tmp_path / "out"
    refused(depthkit("sfm", ds, "--limit", "1", "--out", out), 1, "sfm needs at least 2 images, found 1")
    one_line(cli("sfm", ds, "--scene", "kitchen", "--out", out), 2, f"--scene: {ds} has no frames.csv")
    assert not out.exists()


# -- 2. view of a named pipe ------------------------------------------------------------------------------------
def test_view_names_a_named_pipe_and_a_broken_link(tmp_path):
    fifo = tmp_path / "scene.ply"
    os.mkfifo(fifo)
    one_line(cli("view", fifo), 2, f"{fifo}: is a named pipe (FIFO), not a folder or a file")
    link = tmp_path / "out"
    link.symlink_to(tmp_path / "gone")
    one_line(cli("view", link), 2, f"{link}: is a broken symbolic link (to {tmp_path / 'gone'}")
    one_line(cli("view", tmp_path / "nope"), 2, f"{tmp_path / 'nope'}: not found")


# -- 3. hidden files in a COLMAP model's images/ -------------------------------------------------------------------
def test_hidden_and_appledouble_files_in_colmap_images_are_not_unregistered_images(tmp_path, caplog):
    from depthkit.datasets import open_dataset

    write_two_image_model(tmp_path)
    images = tmp_path / "images"
    (images / "._f0.png").write_bytes(b"\x00\x05\x16\x07 AppleDouble")
    (images / ".DS_Store").write_bytes(b"\x00\x00\x00\x01Bud1")
    (images / ".thumbnails").mkdir()
    (images / ".thumbnails" / "f0.png").write_bytes(b"a thumbnail")
    with caplog.at_level(logging.WARNING, logger="depthkit"):
        ds = open_dataset(tmp_path)
    assert ds.meta["unregistered"] == [] and len(ds) == 2
    assert not [r for r in caplog.records if "not registered" in r.getMessage()]
    (images / "extra.png").write_bytes((images / "f0.png").read_bytes())
    assert open_dataset(tmp_path).meta["unregistered"] == ["extra.png"]


# -- 4. undecodable path bytes on the progress and summary lines --------------------------------------------------
def test_a_frame_name_that_is_not_utf8_has_a_sample_seed():
    """The frame "caf\\xe9" failed at load ("UnicodeEncodeError: … surrogates not allowed" in failures.csv): its
    seed is now the crc32 of its file name's bytes (a UTF-8 name's seed is as before)."""
    from depthkit.datasets.base import sample_seed

    assert sample_seed(0, LATIN) == sample_seed(0, LATIN) != sample_seed(0, "cafe")
    assert sample_seed(0, "café") == 477753201  # the value before: a UTF-8 name keeps its samples


def test_progress_lines_show_a_frame_name_s_bytes_as_the_error_lines_do():
    from depthkit.progress import encodable

    assert encodable(f"batch: 1/1  {LATIN}") == "batch: 1/1  caf\\xe9"


def test_summary_warning_and_progress_lines_show_undecodable_bytes_as_xnn(tmp_path):
    """"depthkit: wrote …/caf\\udce9/summary.json" (and the progress lines, the warnings): now caf\\xe9 everywhere."""
    root = tmp_path / LATIN
    ds = write_gradient_frames(root / "ds", 2)
    for sub in ("rgb", "depth"):
        (ds / sub / "0001.png").rename(ds / sub / f"{LATIN}.png")
    (root / "p.yaml").write_text("- {stage: predict, plugin: linear}\n")
    done = depthkit("evaluate", root / "p.yaml", "--dataset", ds, "--samples", "20", "--out", root / "ev")
    assert done.returncode == 0, done.stderr
    assert "\\udc" not in done.stderr and "depthkit: wrote " + str(tmp_path) + "/caf\\xe9/ev/summary.json" \
        in done.stderr, done.stderr
    assert "  caf\\xe9\n" in done.stderr, done.stderr  # the progress line of the frame named caf\xe9
    seq, _ = write_sequence(root)
    gt = seq / "groundtruth.txt"
    gt.write_text("\n".join(gt.read_text().splitlines()[:2]) + "\n")  # the third frame has no pose
    (root / "linear.yaml").write_text("- {stage: predict, plugin: linear}\n")
    done = depthkit("fuse", root / "linear.yaml", "--dataset", seq, "--out", root / "f")
    assert done.returncode == 0, done.stderr
    assert "\\udc" not in done.stderr, done.stderr
    assert f"{tmp_path}/caf\\xe9/seq/groundtruth.txt: 1 of 3 frames have no ground-truth pose" in done.stderr
    assert f"depthkit: wrote {tmp_path}/caf\\xe9/f/scene.ply" in done.stderr, done.stderr


# -- 5. a --min-views that can never be met -------------------------------------------------------------------------
@pytest.fixture(scope="module")
def seq(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("leftovers3-fuse")
    s, _ = write_sequence(root)
    (root / "linear.yaml").write_text("- {stage: predict, plugin: linear}\n")
    return s


def fuse(seq: Path, out: Path, *extra: str):
    return cli("fuse", seq.parent / "linear.yaml", "--dataset", seq, *extra, "--out", out)


def min_views_warnings(caplog) -> list[str]:
    return [r.getMessage() for r in caplog.records if "--min-views" in r.getMessage()]


def test_min_views_above_the_fused_frames_is_one_warning(seq, tmp_path, caplog):
    """--min-views 4 on 3 frames fused them as --min-views 3 (capped by the frames fused) without a word."""
    r = fuse(seq, tmp_path / "out", "--min-views", "4")
    assert r.exit_code == 0, r.output
    assert r.stdout.startswith("fused 3 frames") and "0 triangles" not in r.stdout
    warned = min_views_warnings(caplog)
    assert len(warned) == 1 and "\n" not in warned[0], warned
    assert warned[0].startswith("--min-views 4 is more than the 3 fused frames, so it can never be met")
    assert "--min-views 3 or less" in warned[0]


def test_min_views_the_fused_frames_can_meet_and_the_default_on_one_frame_are_quiet(seq, tmp_path, caplog):
    assert fuse(seq, tmp_path / "a", "--min-views", "3").exit_code == 0
    assert fuse(seq, tmp_path / "b", "--every", "5").exit_code == 0  # one frame, the default 2: capped quietly
    assert min_views_warnings(caplog) == []


# -- 6. a TUM side file that is a named pipe a writer holds open -----------------------------------------------
@pytest.fixture
def held_fifo():
    """`make(path)`: a named pipe at `path` that this process holds open for writing (a reader would wait)."""
    fds: list[int] = []

    def make(path: Path) -> Path:
        path.unlink(missing_ok=True)
        os.mkfifo(path)
        fds.append(os.open(path, os.O_RDWR | os.O_NONBLOCK))
        return path

    yield make
    for fd in fds:
        os.close(fd)


@pytest.mark.parametrize("command", ["batch", "fuse", pytest.param("sfm", marks=needs_pycolmap)])
def test_a_held_groundtruth_fifo_is_refused_before_it_is_opened(tmp_path, held_fifo, command):
    """`batch`/`fuse` waited for the writer of a FIFO groundtruth.txt to finish (for ever, if it never did)."""
    seq, _ = write_sequence(tmp_path)
    gt = held_fifo(seq / "groundtruth.txt")
    (tmp_path / "p.yaml").write_text("- {stage: predict, plugin: linear}\n")
    args = {"batch": ["batch", tmp_path / "p.yaml", "--dataset", seq, "--samples", "20", "--no-meshes"],
            "fuse": ["fuse", tmp_path / "p.yaml", "--dataset", seq], "sfm": ["sfm", seq]}[command]
    done = depthkit(*args, "--out", tmp_path / "out", timeout=60)
    refused(done, 1, f"{gt}: is a named pipe (FIFO), not a regular file; expected the TUM sequence's ground-truth "
                     "trajectory as a text file")
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("name", ["rgb.txt", "depth.txt", "associations.txt", "groundtruth.txt"])
def test_every_tum_side_file_that_is_a_pipe_is_refused_by_the_reader_itself(tmp_path, name):
    """`open_tum` and `sfm`'s `list_source` check before they open (not only `detect_layout`): a FIFO rgb.txt
    left sfm reading the sequence as a plain image folder ("found 0")."""
    from depthkit.datasets.tum import open_tum
    from depthkit.sfm import list_source

    seq, _ = write_sequence(tmp_path)
    (seq / name).unlink(missing_ok=True)
    os.mkfifo(seq / name)
    for reader in (open_tum, list_source):
        with pytest.raises(DataError, match=f"{name}: is a named pipe \\(FIFO\\), not a regular file; expected the "
                                            "TUM sequence's"):
            reader(seq)


def test_a_side_file_that_is_a_folder_keeps_its_own_message(tmp_path):
    """The check names only pipes, sockets and devices: a folder groundtruth.txt is read_text's line, as before."""
    seq, _ = write_sequence(tmp_path)
    (seq / "groundtruth.txt").unlink()
    (seq / "groundtruth.txt").mkdir()
    from depthkit.datasets.tum import open_tum

    with pytest.raises(DataError, match="trajectory path is a folder, not a file"):
        open_tum(seq)
