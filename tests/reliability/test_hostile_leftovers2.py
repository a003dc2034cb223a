"""Leftovers of the reliability rounds, second part: frame names that one file system takes for one, the progress
line on narrow terminals, and intrinsics keys depthkit does not know."""
from __future__ import annotations

import json
import unicodedata
from pathlib import Path

import pytest
from cases import tree_hash
from cli_result import one_line
from click.testing import CliRunner
from tiny_inputs import write_gradient_frames

import depthkit.io.namefold as namefold
from depthkit.cli.main import main

NFC, NFD = unicodedata.normalize("NFC", "caf\u00e9"), unicodedata.normalize("NFD", "caf\u00e9")


# -- 1. frame names that differ only in case (or in Unicode normalisation) -------------------------------------
def named_frames(root: Path, *stems: str) -> Path:
    """A frame folder (rgb/, depth/, intrinsics.json) of len(stems) 48x36 frames named `stems`."""
    ds = write_gradient_frames(root / "ds", len(stems))
    for i, stem in enumerate(stems):
        for sub in ("rgb", "depth"):
            (ds / sub / f"{i:04d}.png").rename(ds / sub / f"{stem}.png")
    (root / "p.yaml").write_text("- {stage: predict, plugin: linear}\n")
    return ds


def batch(root: Path, *extra: str, command: str = "batch"):
    args = [command, str(root / "p.yaml"), "--dataset", str(root / "ds"), "--samples", "20", "--out",
            str(root / "out"), *extra]
    return CliRunner().invoke(main, args + (["--no-meshes"] if command == "batch" else []), catch_exceptions=False)


@pytest.fixture
def insensitive(monkeypatch):
    """--out's file system as macOS ships it: the probe's answer (this CI file system is case-sensitive)."""
    monkeypatch.setattr(namefold, "fs_folding", lambda where: namefold.Folding(case=True, normalisation=True))


@pytest.mark.parametrize("command, extra", [("batch", ()), ("evaluate", ()), ("batch", ("--jobs", "2"))])
def test_names_differing_in_case_are_refused_up_front_on_a_case_insensitive_out(tmp_path, insensitive, command,
                                                                                extra):
    ds = named_frames(tmp_path, "Kitchen", "kitchen")
    before = tree_hash(ds)
    line = one_line(batch(tmp_path, *extra, command=command), 1, f"{ds / 'rgb' / 'Kitchen.png'} and "
                    f"{ds / 'rgb' / 'kitchen.png'}: the frame names 'Kitchen' and 'kitchen' differ only in case",
                    f"--out {tmp_path / 'out'} is on a case-insensitive file system", "rename one of them")
    assert "normalisation" not in line
    assert not (tmp_path / "out").exists() and tree_hash(ds) == before


def test_names_spelled_nfc_and_nfd_are_refused_where_the_file_system_ignores_normalisation(tmp_path, insensitive):
    named_frames(tmp_path, NFC, NFD)
    one_line(batch(tmp_path), 1, "differ only in their Unicode normalisation (NFC / NFD)")
    assert not (tmp_path / "out").exists()


def test_on_this_case_sensitive_file_system_both_frames_run_into_their_own_folders(tmp_path):
    """The real probe: ext4 keeps Kitchen/ and kitchen/ (and both café spellings) apart, so they run as before."""
    named_frames(tmp_path, "Kitchen", "kitchen", NFC, NFD)
    result = batch(tmp_path)
    assert result.exit_code == 0, result.output
    rows = (tmp_path / "out" / "per_frame.csv").read_text().splitlines()[1:]
    assert sorted(r.split(",")[0] for r in rows) == sorted(["Kitchen", "kitchen", NFC, NFD])
    for name in ("Kitchen", "kitchen", NFC, NFD):
        assert json.loads((tmp_path / "out" / name / "metrics.json").read_text())["frame"] == name
    assert not [p for p in tmp_path.iterdir() if "probe" in p.name]


@pytest.mark.parametrize("stem", ["my kitchen", "con", "aux.old", "-rf", "#1 50%"])
def test_names_with_spaces_dots_dashes_and_windows_device_words_run(tmp_path, stem):
    named_frames(tmp_path, stem)
    result = batch(tmp_path)
    assert result.exit_code == 0, result.output
    assert json.loads((tmp_path / "out" / stem / "metrics.json").read_text())["frame"] == stem


def test_a_frame_name_of_251_bytes_runs_into_its_folder(tmp_path):
    """A file name of 255 bytes (251 + ".png"): the frame's folder and its hidden assembly folder still fit."""
    stem = "é" * 125 + "k"  # 251 bytes in UTF-8
    named_frames(tmp_path, stem)
    for command in ("batch", "evaluate"):
        result = batch(tmp_path, "--overwrite", command=command)
        assert result.exit_code == 0, result.output
    assert (tmp_path / "out" / "frames" / stem / "record.json").is_file()


def test_hidden_files_beside_the_frames_are_not_frames(tmp_path):
    """macOS's AppleDouble `._Kitchen.png` (and any dot file) in rgb/ and depth/ is not read as a frame."""
    ds = named_frames(tmp_path, "Kitchen")
    for sub in ("rgb", "depth"):
        (ds / sub / "._Kitchen.png").write_bytes(b"\x00\x05\x16\x07 not an image")
    result = batch(tmp_path)
    assert result.exit_code == 0, result.output
    assert [r.split(",")[0] for r in (tmp_path / "out" / "per_frame.csv").read_text().splitlines()[1:]] == ["Kitchen"]


# -- 2. the progress line on narrow terminals ---------------------------------------------------------------------
BARS = ("from depthkit.progress import RunProgress, Progress\n"
        "import os\n"
        "b = RunProgress(3, 'batch')\n"
        "for n in ('Kitchen', 'a-very-long-frame-name-' * 4, '厨房厨房厨房厨房厨房厨房厨房厨房'):\n"
        "    b._last = -1.0\n"  # every step is drawn (the 0.1 s throttle aside)
        "    b.step('done', n)\n"
        "p = Progress(2, 'epoch 1/2', unit='it')\n"
        "p.step(loss=0.5)\n"
        "os.environ['COLUMNS'] = os.environ.get('RESIZE', os.environ.get('COLUMNS', ''))\n"
        "p.step(loss=0.25)\n")


def on_terminal(columns: int, code: str = BARS, **env: str) -> str:
    """What `code` writes on stderr when stderr is a real pseudo-terminal `columns` wide (stdout a pipe)."""
    import fcntl
    import os
    import pty
    import struct
    import subprocess
    import sys
    import termios

    master, slave = pty.openpty()
    fcntl.ioctl(slave, termios.TIOCSWINSZ, struct.pack("HHHH", 24, columns, 0, 0))
    child_env = {k: v for k, v in os.environ.items() if k not in ("COLUMNS", "TERM", "NO_COLOR")} | env
    proc = subprocess.Popen([sys.executable, "-c", code], stderr=slave, stdout=subprocess.DEVNULL, env=child_env)
    os.close(slave)
    out = b""
    while True:
        try:
            chunk = os.read(master, 4096)
        except OSError:  # EIO: the child closed its end
            break
        if not chunk:
            break
        out += chunk
    os.close(master)
    assert proc.wait(timeout=60) == 0
    return out.decode()


def redraws(text: str) -> list[str]:
    """Each drawn line of a terminal's output, escape sequences and line ends taken off."""
    return [part.replace("\x1b[K", "").rstrip("\r\n") for part in text.replace("\r\n", "\r").split("\r") if part]


def cells(line: str) -> int:
    return sum(2 if unicodedata.east_asian_width(c) in ("W", "F") else 1 for c in line)


@pytest.mark.parametrize("columns, env", [(20, {}), (33, {}), (200, {"COLUMNS": "25"}), (24, {"COLUMNS": "abc"}),
                                          (24, {"COLUMNS": "0"}), (0, {})])  # 0: a console that tells no size
def test_every_redraw_fits_the_terminal_width(columns, env):
    width = int(env["COLUMNS"]) if env.get("COLUMNS", "").isdigit() and int(env["COLUMNS"]) else columns or 80
    lines = redraws(on_terminal(columns, **env))
    assert len(lines) == 5 and all(0 < cells(line) < width for line in lines), lines
    assert lines[0].startswith("batch: ") and "1/3" in lines[0] and "3/3" in lines[2]  # the count always shows


def test_a_wide_terminal_keeps_the_whole_line_and_the_full_bar():
    lines = redraws(on_terminal(300))
    assert lines[0].startswith("batch: [######--------------] 1/3  done 1, failed 0, skipped 0") and \
        lines[0].endswith("Kitchen")
    assert lines[1].endswith("a-very-long-frame-name-" * 4) and lines[2].endswith("厨房" * 8)


def test_a_terminal_narrowed_between_redraws_gets_the_narrower_line():
    lines = redraws(on_terminal(80, RESIZE="22"))
    assert cells(lines[3]) > 30 and 0 < cells(lines[4]) < 22, lines


def test_term_dumb_gets_no_escape_sequence_and_a_shorter_line_blanks_the_rest():
    text = on_terminal(130, TERM="dumb")
    assert "\x1b" not in text
    parts = text.replace("\r\n", "\r").split("\r")
    assert all(cells(p) < 130 for p in parts)
    assert any(p.endswith(" ") for p in parts)  # a shorter redraw after a longer one blanks what is left


def test_no_color_and_a_plain_terminal_get_no_colour():
    for env in ({"NO_COLOR": "1"}, {}):
        text = on_terminal(60, **env)
        assert "\x1b[" not in text.replace("\x1b[K", ""), text


def test_piped_stderr_gets_whole_lines_without_carriage_returns():
    import subprocess
    import sys

    done = subprocess.run([sys.executable, "-c", BARS], capture_output=True, text=True, timeout=60,
                          env={**__import__("os").environ, "COLUMNS": "20"})
    lines = done.stderr.splitlines()
    assert done.returncode == 0 and len(lines) == 5 and "\r" not in done.stderr and "\x1b" not in done.stderr
    assert lines[0].startswith("batch: [######--------------] 1/3") and lines[1].endswith("a-very-long-frame-name-" * 4)


# -- 3. intrinsics keys depthkit does not know ----------------------------------------------------------------------
K = {"fx": 40.0, "fy": 40.0, "cx": 23.5, "cy": 17.5, "width": 48, "height": 36}


def frame_run(tmp_path: Path, intrinsics: dict, caplog) -> tuple[object, list[str]]:
    """`depthkit run` on a 48x36 frame with `intrinsics` as k.json: (result, the depthkit warnings logged)."""
    import logging

    import numpy as np

    from depthkit.io.images import write_png

    write_png(tmp_path / "rgb.png", np.full((36, 48, 3), 90, np.uint8))
    (tmp_path / "s.csv").write_text("u,v,depth\n3,3,2\n40,30,2.5\n10,25,1.5\n")
    (tmp_path / "k.json").write_text(json.dumps(intrinsics))
    (tmp_path / "p.yaml").write_text("- {stage: predict, plugin: linear}\n")
    args = ["run", str(tmp_path / "p.yaml"), "--rgb", str(tmp_path / "rgb.png"), "--sparse", str(tmp_path / "s.csv"),
            "--intrinsics", str(tmp_path / "k.json"), "--out", str(tmp_path / "out")]
    with caplog.at_level(logging.WARNING, logger="depthkit"):
        result = CliRunner().invoke(main, args, catch_exceptions=False)
    return result, [r.getMessage() for r in caplog.records if "intrinsics key" in r.getMessage()]


@pytest.mark.parametrize("extra, named", [
    ({"widht": 640}, "'widht' (did you mean 'width'?)"),
    ({"distorsion": [0.1, 0.0, 0.0, 0.0, 0.0]}, "'distorsion' (did you mean 'distortion'?)"),
    ({"FX": 40.0}, "'FX' (did you mean 'fx'?)"),
    ({"ppx": 23.5, "serial": "0815"}, "keys 'ppx' (did you mean 'cx'?), 'serial'"),
])
def test_an_unknown_key_is_read_with_one_warning_naming_the_file_and_a_suggestion(tmp_path, caplog, extra, named):
    result, warnings = frame_run(tmp_path, {**K, **extra}, caplog)
    assert result.exit_code == 0, result.output
    assert warnings == [f"{tmp_path / 'k.json'}: ignoring the unknown intrinsics {'' if ',' in named else 'key '}"
                        f"{named}"], warnings
    assert (tmp_path / "out" / "depth.npy").is_file()


@pytest.mark.parametrize("data, needles", [
    ({**K, "width": None} | {"widht": 48}, ["field 'width' must be an integer"]),  # given, but null: as before
    ({k: v for k, v in K.items() if k != "width"} | {"widht": 48},
     ["missing field(s) width (expected fx, fy, cx, cy, width, height); did you mean 'width' for 'widht'?"]),
    ({k.upper(): v for k, v in K.items()}, ["missing field(s) fx, fy, cx, cy, width, height",
                                             "did you mean 'fx' for 'FX', 'fy' for 'FY'"]),
    ({"camera": K}, ["the object 'camera' holds fx, fy, cx, cy, width, height, but depthkit reads them at the top"]),
    ({**K, "fx": "40.0"}, ["field 'fx' must be a number, got '40.0' (a number in quotes: write it without them)"]),
    ({**K, "width": "48"}, ["field 'width' must be an integer, got '48' (a number in quotes"]),
    ({"K": [["40", 0, 23.5], [0, 40, 17.5], [0, 0, 1]], "width": 48, "height": 36},
     ["K[0][0] must be a finite number, got '40' (a number in quotes: write it without them)"]),
    ({"intrinsic_matrix": [40, 0, 0, 0, 40, 0, "23.5", 17.5, 1], "width": 48, "height": 36},
     ["intrinsic_matrix[6] must be a finite number, got '23.5' (a number in quotes"]),
    ({k: v for k, v in K.items() if k not in ("cx", "cy")} | {"ppx": 23.5, "ppy": 17.5},
     ["did you mean 'cx' for 'ppx', 'cy' for 'ppy'?"]),
    ({"K": [[40, 0, 23.5], [0, 40, 17.5], [0, 0, 1]], "Width": 48, "height": 36},
     ["missing field(s) width (a K camera matrix needs width and height beside it)",
      "; did you mean 'width' for 'Width'?"]),
])
def test_a_misspelled_required_key_stays_an_error_and_now_says_which_key_was_meant(tmp_path, caplog, data, needles):
    result, warnings = frame_run(tmp_path, data, caplog)
    one_line(result, 1, str(tmp_path / "k.json"), *needles)
    assert warnings == [] and not (tmp_path / "out").exists()


def test_the_shipped_and_published_intrinsics_files_read_without_a_warning(caplog):
    """samples/ and every intrinsics.json under the shared data (notes, crops, a second camera, the lens of the
    RGB camera, per-frame blocks with their source): all documented keys, none warned about."""
    import logging
    import os

    from depthkit.camera import Intrinsics
    from depthkit.datasets.layout import has_intrinsics, read_meta

    repo = Path(__file__).resolve().parents[2]
    # as tests/conftest.py's DATA: an empty DEPTHKIT_DATA is the default (it was '.', and the count below failed)
    data = Path(os.environ.get("DEPTHKIT_DATA") or repo.parent / "shared" / "data").absolute()
    files = sorted(repo.glob("samples/**/intrinsics.json")) + sorted(data.glob("*/intrinsics.json"))
    with caplog.at_level(logging.WARNING, logger="depthkit"):
        for path in files:
            meta = read_meta(path.parent)
            if has_intrinsics(meta):
                Intrinsics.from_json(path)
            for block in (meta.get("frames") or {}).values():
                Intrinsics.from_dict(block, str(path))
    assert [r.getMessage() for r in caplog.records] == []
    assert len(files) >= 1 + (5 if data.is_dir() else 0)


def test_open3d_and_depthkit_written_intrinsics_read_without_a_warning(tmp_path, caplog):
    import logging

    import numpy as np
    import open3d as o3d

    from depthkit.camera import Intrinsics

    k = Intrinsics(**K)
    params = o3d.camera.PinholeCameraParameters()
    params.intrinsic, params.extrinsic = k.to_open3d(), np.eye(4)
    o3d.io.write_pinhole_camera_parameters(str(tmp_path / "params.json"), params)
    o3d.io.write_pinhole_camera_intrinsic(str(tmp_path / "o3d.json"), k.to_open3d())
    result, warnings = frame_run(tmp_path, K, caplog)
    assert result.exit_code == 0 and warnings == []
    caplog.clear()
    with caplog.at_level(logging.WARNING, logger="depthkit"):
        for name in ("params.json", "o3d.json", "out/intrinsics.json"):
            assert Intrinsics.from_json(tmp_path / name) == k, name
    assert [r.getMessage() for r in caplog.records] == []


def test_a_dataset_intrinsics_json_warns_once_for_the_whole_run(tmp_path):
    """A typo at the top and in a per-frame block: one line when the dataset is opened, not one per frame (nor per
    worker)."""
    import os
    import subprocess
    import sys

    ds = named_frames(tmp_path, "0000", "0001")
    meta = json.loads((ds / "intrinsics.json").read_text())
    frame = {k: meta[k] for k in K} | {"fxx": 1}
    (ds / "intrinsics.json").write_text(json.dumps({**meta, "depht_unit": "mm", "frames": {"0001": frame}}))
    done = subprocess.run([sys.executable, "-m", "depthkit.cli.main", "batch", str(tmp_path / "p.yaml"), "--dataset",
                           str(ds), "--samples", "20", "--no-meshes", "--jobs", "2", "--out", str(tmp_path / "out")],
                          capture_output=True, text=True, timeout=120, env={**os.environ, "COLUMNS": "80"})
    assert done.returncode == 0, done.stderr
    warned = [line for line in done.stderr.splitlines() if "intrinsics key" in line]
    assert warned == [f"depthkit: {ds / 'intrinsics.json'}: ignoring the unknown intrinsics keys 'depht_unit' (did you "
                      f"mean 'depth_unit'?), 'frames.0001.fxx' (did you mean 'fx'?)"], done.stderr


# -- sweep: around the three ------------------------------------------------------------------------------------------
@pytest.mark.parametrize("depth_stem, how", [("kitchen", "in case"), (NFD, "in its Unicode normalisation (NFC / NFD)")])
def test_an_rgb_and_a_depth_file_named_alike_but_not_equal_are_named_in_the_refusal(tmp_path, depth_stem, how):
    ds = named_frames(tmp_path, "Kitchen" if how == "in case" else NFC)
    (next((ds / "depth").iterdir())).rename(ds / "depth" / f"{depth_stem}.png")
    one_line(batch(tmp_path), 1, "has no matching depth file with the same name",
             f"; {ds / 'depth' / (depth_stem + '.png')} differs from it only {how}: name both files alike")


@pytest.mark.parametrize("encoding", ["ascii:strict", "latin-1"])
def test_a_frame_name_stderr_cannot_encode_is_escaped_and_measured_as_written(encoding):
    """LANG=C-like stderr: a CJK frame name was a UnicodeEncodeError traceback under ascii:strict (the escapes
    the terminal gets are what the line is fitted by)."""
    import os
    import subprocess
    import sys

    lines = redraws(on_terminal(120, PYTHONIOENCODING=encoding))
    assert len(lines) == 5 and all(len(line) < 120 for line in lines) and "\\u53a8\\u623f" in lines[2], lines
    piped = subprocess.run([sys.executable, "-c", BARS], capture_output=True, timeout=60,
                           env={**os.environ, "PYTHONIOENCODING": encoding})
    assert piped.returncode == 0 and b"\\u53a8\\u623f" * 8 in piped.stderr, piped.stderr[-300:]


@pytest.mark.parametrize("data, warned", [
    ({**K, " fx": 40.0}, "key ' fx' (did you mean 'fx'?)"),
    ({"intrinsic": {**K, "hieght": 36}}, "key 'intrinsic.hieght' (did you mean 'height'?)"),
    ({**K, 7: "x"}, "key '7'"),
    ({**K, **{f"extra{i}": i for i in range(1000)}},
     "keys 'extra0', 'extra1', 'extra2', 'extra3', 'extra4' and 995 more"),
])
def test_odd_unknown_keys_are_named_in_one_short_line(caplog, data, warned):
    import logging

    from depthkit.camera import Intrinsics

    with caplog.at_level(logging.WARNING, logger="depthkit"):
        assert Intrinsics.from_dict(data, "k.json") == Intrinsics(**K)
    assert [r.getMessage() for r in caplog.records] == [f"k.json: ignoring the unknown intrinsics {warned}"]


def test_a_typo_in_a_datasets_second_camera_is_warned_about_when_opened(tmp_path, caplog):
    import logging

    from depthkit.datasets import open_dataset

    ds = named_frames(tmp_path, "0000")
    meta = json.loads((ds / "intrinsics.json").read_text())
    (ds / "intrinsics.json").write_text(json.dumps({**meta, "ma_et_al_crop": {**K, "nots": "x"}}))
    with caplog.at_level(logging.WARNING, logger="depthkit"):
        assert open_dataset(ds)[0].name == "0000"
    assert [r.getMessage() for r in caplog.records] == [
        f"{ds / 'intrinsics.json'}: ignoring the unknown intrinsics key 'ma_et_al_crop.nots' (did you mean 'notes'?)"]


def sfm(args: list[str]):
    return CliRunner().invoke(main, ["sfm", *args], catch_exceptions=False)


def test_sfm_refuses_two_listed_images_of_one_file_name_before_colmap_runs(tmp_path):
    """A TUM list naming rgb/1.png and rgb2/1.png: the second link in OUT/images was skipped, so COLMAP saw only
    the first image."""
    from tiny_inputs import write_sequence

    seq, _ = write_sequence(tmp_path, 2)
    (seq / "rgb2").mkdir()
    stamps = [line.split()[0] for line in (seq / "rgb.txt").read_text().splitlines()]
    (seq / "rgb" / f"{stamps[1]}.png").rename(seq / "rgb2" / f"{stamps[0]}.png")
    (seq / "rgb.txt").write_text(f"{stamps[0]} rgb/{stamps[0]}.png\n{stamps[1]} rgb2/{stamps[0]}.png\n")
    one_line(sfm([str(seq), "--out", str(tmp_path / "model")]), 1, f"both would be the image '{stamps[0]}.png' in "
             f"{tmp_path / 'model' / 'images'} (COLMAP knows an image by its file name); rename one of them")
    assert not (tmp_path / "model").exists()


def test_sfm_refuses_images_differing_in_case_on_a_case_insensitive_out(tmp_path, insensitive):
    ds = named_frames(tmp_path, "Kitchen", "kitchen")
    one_line(sfm([str(ds / "rgb"), "--out", str(tmp_path / "model")]), 1,
             f"{ds / 'rgb' / 'Kitchen.png'} and {ds / 'rgb' / 'kitchen.png'}: the frame names 'Kitchen.png' and "
             f"'kitchen.png' differ only in case", "COLMAP would see only one of them")
    assert not (tmp_path / "model").exists()


def test_a_frames_csv_row_naming_a_frame_in_another_case_says_which_frame_it_meant(tmp_path, caplog):
    import logging

    from depthkit.datasets.layout import read_scenes

    ds = named_frames(tmp_path, "Kitchen", NFC)
    (ds / "frames.csv").write_text(f"frame,scene\nkitchen,a\n{NFD}.png,b\n")
    with caplog.at_level(logging.WARNING, logger="depthkit"):
        assert read_scenes(ds, ["Kitchen", NFC]) == {"kitchen": "a", NFD: "b"}
    assert [r.getMessage() for r in caplog.records] == [
        f"{ds / 'frames.csv'}: 2 listed frame(s) are not frames of this folder and are ignored; the first, 'kitchen' "
        "at line 2, matches no image by name (the frame 'Kitchen' differs from it only in case or NFC / NFD spelling)"]


def test_undecodable_names_that_differ_only_in_case_are_refused_in_one_readable_line(tmp_path, insensitive):
    import os

    lower, upper = os.fsdecode(b"k\xff"), os.fsdecode(b"K\xff")
    named_frames(tmp_path, upper, lower)
    line = one_line(batch(tmp_path), 1, "differ only in case")
    assert "\\xff" in line and not (tmp_path / "out").exists()


def test_an_api_dict_with_an_unknown_key_warns_like_a_file(caplog):
    import logging

    from depthkit.api import as_intrinsics
    from depthkit.camera import Intrinsics

    with caplog.at_level(logging.WARNING, logger="depthkit"):
        k = as_intrinsics({"fx": 40.0, "fy": 40.0, "cx": 23.5, "cy": 17.5, "widht": 48}, (48, 36))
    assert k == Intrinsics(**K)
    assert [r.getMessage() for r in caplog.records] == [
        "intrinsics: ignoring the unknown intrinsics key 'widht' (did you mean 'width'?)"]
