"""Frame names one file system keeps apart and another takes for one (`depthkit.io.namefold`)."""
from __future__ import annotations

import os
import unicodedata

import pytest

from depthkit.errors import DataError
from depthkit.io.namefold import Folding, check_frame_names, fold_key, fs_folding, may_clash, name_clash

NFC, NFD = unicodedata.normalize("NFC", "caf\u00e9"), unicodedata.normalize("NFD", "caf\u00e9")
INSENSITIVE = Folding(case=True, normalisation=True)  # macOS APFS / HFS+ as they ship


def test_the_probe_reads_this_case_sensitive_file_system_and_leaves_nothing(tmp_path):
    """The CI file system (ext4) keeps both cases and both spellings apart; the probe files are gone after."""
    assert fs_folding(tmp_path) == Folding(case=False, normalisation=False)
    assert fs_folding(tmp_path / "not" / "made" / "yet") == Folding()  # probed in the nearest existing folder
    assert os.listdir(tmp_path) == []


def test_a_folder_where_no_probe_can_be_made_counts_as_sensitive(tmp_path):
    (tmp_path / "file").write_text("x")
    assert fs_folding(tmp_path / "file" / "out") == Folding()  # its nearest existing "folder" is a file


@pytest.mark.parametrize("names, folding, pair", [
    (["Kitchen", "hall", "kitchen"], Folding(case=True), (0, 2)),
    (["Kitchen", "kitchen"], Folding(), None),
    (["KITCHEN", "kitchen"], Folding(normalisation=True), None),
    ([NFC, NFD], Folding(normalisation=True), (0, 1)),
    ([NFC, NFD], Folding(case=True), None),  # Windows: case-insensitive, but two spellings are two names
    ([NFC.upper(), NFD], INSENSITIVE, (0, 1)),  # CAFÉ (precomposed) and café (decomposed) on macOS
    (["scene/Frame", "Scene/frame"], Folding(case=True), (0, 1)),  # sub-folders of a frame name fold too
    (["a", "b", "a"], INSENSITIVE, None),  # one name twice is check_unique_names's refusal, not this one's
])
def test_the_decision_given_how_the_file_system_compares_names(names, folding, pair):
    assert name_clash(names, folding) == pair


def test_fold_key_and_the_cheap_pre_check():
    assert fold_key("Kitchen", Folding()) == "Kitchen" and fold_key("Kitchen", Folding(case=True)) == "kitchen"
    assert fold_key(NFD, Folding(normalisation=True)) == NFC
    assert may_clash(["Kitchen", "kitchen"]) and may_clash([NFC, NFD])
    assert not may_clash(["0001", "0002", "0001"])


def test_on_a_sensitive_file_system_names_differing_in_case_pass(tmp_path):
    check_frame_names(["Kitchen", "kitchen", NFC, NFD], tmp_path / "out", lambda i: f"f{i}")
    assert os.listdir(tmp_path) == []


def test_on_an_insensitive_file_system_the_first_clash_is_one_error_naming_both_inputs(tmp_path, monkeypatch):
    import depthkit.io.namefold as namefold

    monkeypatch.setattr(namefold, "fs_folding", lambda where: INSENSITIVE)
    with pytest.raises(DataError, match=r"^rgb/1\.png and rgb/2\.png: the frame names 'Hall' and 'hall' differ only "
                                        r"in case, and --out .*out is on a case-insensitive file system"):
        check_frame_names(["a", "Hall", "hall", NFC, NFD], tmp_path / "out", lambda i: f"rgb/{i}.png")
