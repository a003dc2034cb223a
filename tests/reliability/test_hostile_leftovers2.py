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
