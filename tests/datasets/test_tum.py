"""Native TUM RGB-D sequences (depthkit.datasets.tum): the real freiburg1_rpy excerpt and broken copies."""
from __future__ import annotations

import shutil

import cv2
import numpy as np
import pytest

from depthkit.camera import Intrinsics
from depthkit.datasets import open_dataset
from depthkit.datasets.base import detect_layout
from depthkit.errors import DataError, UsageError
from depthkit.poses import read_tum


def test_real_sequence_loads_with_published_intrinsics_and_poses(tum_dir):
    ds = open_dataset(tum_dir)
    assert detect_layout(tum_dir) == "tum" and ds.kind == "tum" and len(ds) == 100
    assert ds.names[0] == "1305031229.528748" and ds.timestamps == sorted(ds.timestamps)
    s = ds[0]
    assert s.intrinsics == Intrinsics(517.3, 516.5, 318.6, 255.3, 640, 480)  # freiburg1
    png = cv2.imread(str(tum_dir / "depth" / "1305031229.528784.png"), cv2.IMREAD_UNCHANGED)
    assert np.allclose(s.gt, png / 5000.0, atol=1e-6)
    gt = read_tum(tum_dir / "groundtruth.txt")
    k = int(np.argmin(np.abs(gt.timestamps - s.timestamp)))
    assert abs(gt.timestamps[k] - s.timestamp) < 0.005 and np.allclose(s.pose, gt.poses[k])
    assert all(p is not None for p in ds.poses)
    frame = s.to_frame(200, seed=0)
    assert np.array_equal(frame.aux["pose"], s.pose) and frame.aux["timestamp"] == s.timestamp


def _copy(tum_dir, tmp_path, name="rgbd_dataset_freiburg1_rpy", frames=3):
    out = tmp_path / name
    (out / "rgb").mkdir(parents=True)
    (out / "depth").mkdir()
    for lst in ("rgb.txt", "depth.txt"):
        lines = (tum_dir / lst).read_text().splitlines()
        head = [ln for ln in lines if ln.startswith("#")]
        body = [ln for ln in lines if not ln.startswith("#")][:frames]
        (out / lst).write_text("\n".join(head + body) + "\n")
        for ln in body:
            rel = ln.split()[1]
            shutil.copy(tum_dir / rel, out / rel)
    return out


def test_camera_from_header_or_override(tum_dir, nyu_dir, tmp_path):
    seq = _copy(tum_dir, tmp_path, name="my_sequence")  # the name says nothing; the rgb.txt header says freiburg1
    assert open_dataset(seq)[0].intrinsics.fx == 517.3 and open_dataset(seq).poses == [None] * 3
    k = Intrinsics(525.0, 525.0, 319.5, 239.5, 640, 480)
    assert open_dataset(seq, intrinsics=k)[0].intrinsics == k
    for lst in ("rgb.txt", "depth.txt"):
        p = seq / lst
        p.write_text("\n".join(ln for ln in p.read_text().splitlines() if not ln.startswith("#")) + "\n")
    with pytest.raises(DataError, match="rgb.txt: cannot tell the TUM camera"):
        open_dataset(seq)
    with pytest.raises(UsageError, match="only used for TUM"):
        open_dataset(nyu_dir, intrinsics=k)


def test_camera_from_the_folder_a_symbolic_link_points_to(tum_dir, tmp_path):
    seq = _copy(tum_dir, tmp_path)
    for lst in ("rgb.txt", "depth.txt"):  # no header: only the folder's own name says freiburg1
        p = seq / lst
        p.write_text("\n".join(ln for ln in p.read_text().splitlines() if not ln.startswith("#")) + "\n")
    (tmp_path / "short").symlink_to(seq.name)
    assert open_dataset(tmp_path / "short")[0].intrinsics.fx == 517.3


def test_broken_rgb_txt_names_file_and_line(tum_dir, tmp_path):
    seq = _copy(tum_dir, tmp_path)
    lines = (seq / "rgb.txt").read_text().splitlines()
    lines[4] = "1305031229.628753"  # filename missing
    (seq / "rgb.txt").write_text("\n".join(lines) + "\n")
    with pytest.raises(DataError, match=r"rgb\.txt:5: expected 'timestamp filename'"):
        open_dataset(seq)
    lines[4] = "1305031229.628753 rgb/nothere.png"
    (seq / "rgb.txt").write_text("\n".join(lines) + "\n")
    with pytest.raises(DataError, match=r"nothere\.png: listed in .*rgb\.txt:5 but not found"):
        open_dataset(seq)


def test_unassociable_timestamps(tum_dir, tmp_path):
    seq = _copy(tum_dir, tmp_path)
    lines = (seq / "depth.txt").read_text().splitlines()
    shifted = [ln if ln.startswith("#") else f"{float(ln.split()[0]) + 5:.6f} {ln.split()[1]}" for ln in lines]
    (seq / "depth.txt").write_text("\n".join(shifted) + "\n")
    with pytest.raises(DataError, match=r"depth\.txt: no depth time stamp lies within 20 ms"):
        open_dataset(seq)
    seq2 = _copy(tum_dir, tmp_path / "b")
    (seq2 / "groundtruth.txt").write_text("# gt\n1.0 0 0 0 0 0 0 1\n2.0 0 0 0 0 0 0 1\n")
    with pytest.raises(DataError, match=r"groundtruth\.txt: no pose lies within 20 ms"):
        open_dataset(seq2)


def test_byte_order_marks_and_unsorted_lists(tum_dir, tmp_path):
    seq = _copy(tum_dir, tmp_path)
    expected = open_dataset(seq).names
    for lst in ("rgb.txt", "depth.txt"):  # an editor's BOM, and the frame lines written in reverse
        lines = (seq / lst).read_text().splitlines()
        head, body = [ln for ln in lines if ln.startswith("#")], [ln for ln in lines if not ln.startswith("#")]
        (seq / lst).write_bytes(b"\xef\xbb\xbf" + "\n".join(head + body[::-1]).encode() + b"\n")
    (seq / "groundtruth.txt").write_bytes(b"\xef\xbb\xbf" + (tum_dir / "groundtruth.txt").read_bytes())
    ds = open_dataset(seq)
    assert ds.names == expected and ds.timestamps == sorted(ds.timestamps)  # time order, whatever the list order
    assert open_dataset(seq, limit=1).names == expected[:1] and all(p is not None for p in ds.poses)
    with pytest.raises(UsageError, match="protocol 'ma'"):  # an option that does not fit the dataset: exit 2
        open_dataset(seq, protocol="ma")


def test_two_frames_with_one_time_stamp_and_files_outside_the_folder(tum_dir, tmp_path):
    seq = _copy(tum_dir, tmp_path)
    rgb = [ln for ln in (seq / "rgb.txt").read_text().splitlines() if not ln.startswith("#")]
    depth = [ln for ln in (seq / "depth.txt").read_text().splitlines() if not ln.startswith("#")]
    stamp, name = rgb[-1].split()
    shutil.copy(seq / name, seq / "rgb" / "copy.png")
    (seq / "rgb.txt").write_text("\n".join(rgb + [f"{stamp} rgb/copy.png"]) + "\n")
    (seq / "depth.txt").write_text("\n".join(depth + [f"{float(depth[-1].split()[0]) + 0.001:.6f} "
                                                      f"{depth[-1].split()[1]}"])
                                   + "\n")
    with pytest.raises(DataError, match=rf"rgb\.txt: time stamp {stamp} is listed twice, with .* and copy\.png"):
        open_dataset(seq)
    (tmp_path / "elsewhere").mkdir()
    shutil.copy(seq / name, tmp_path / "elsewhere" / "x.png")
    (seq / "rgb.txt").write_text("\n".join(rgb[:-1] + [f"{stamp} ../elsewhere/x.png"]) + "\n")
    ds = open_dataset(seq)  # read as listed, but its folder is an input too (not to be replaced by --out)
    assert ds.outside_files() == [(tmp_path / "elsewhere" / "x.png").resolve()]
    (seq / "rgb.txt").write_text("\n".join(rgb[:-1] + [f"{stamp} {name.replace('/', chr(92))}"]) + "\n")
    assert open_dataset(seq).files(len(rgb) - 1)[0] == seq / name  # a list written on Windows: rgb\\x.png


def _associations_only(tum_dir, tmp_path, depth_first=False):
    """A sequence copy whose rgb.txt/depth.txt are replaced by associate.py's output (as ORB-SLAM takes)."""
    from depthkit.datasets.tum import read_list
    from depthkit.poses import associate

    seq = _copy(tum_dir, tmp_path, frames=4)
    shutil.copy(tum_dir / "groundtruth.txt", seq / "groundtruth.txt")
    rgb_t, rgb_n, rgb_f, _ = read_list(seq / "rgb.txt")
    d_t, d_n, d_f, _ = read_list(seq / "depth.txt")
    rows = [(f"{rgb_n[i]} rgb/{rgb_f[i].name}", f"{d_n[j]} depth/{d_f[j].name}") for i, j in associate(rgb_t, d_t)]
    (seq / "associations.txt").write_text("".join(f"{b} {a}\n" if depth_first else f"{a} {b}\n"
                                                  for a, b in rows[::-1]))
    return seq


@pytest.mark.parametrize("depth_first", [False, True])
def test_an_associations_list_alone_reads_as_the_native_lists(tum_dir, tmp_path, depth_first):
    native = _copy(tum_dir, tmp_path / "native", frames=4)
    shutil.copy(tum_dir / "groundtruth.txt", native / "groundtruth.txt")
    seq = _associations_only(tum_dir, tmp_path, depth_first)
    (seq / "rgb.txt").unlink()
    (seq / "depth.txt").unlink()
    ds, ref = open_dataset(seq), open_dataset(native)
    assert detect_layout(seq) == "tum" and ds.names == ref.names and ds.timestamps == sorted(ds.timestamps)
    assert [f.name for f in ds.files(2)] == [f.name for f in ref.files(2)]
    a, b = ds[2], ref[2]
    assert np.array_equal(a.gt, b.gt) and np.array_equal(a.rgb, b.rgb) and np.allclose(a.pose, b.pose)
    assert a.intrinsics.fx == 517.3  # freiburg1 from the folder name


def test_an_associations_line_repeated_as_it_is_counts_once(tum_dir, tmp_path):
    """Was "depth file ... is already paired on line 2", where rgb.txt and depth.txt take a repeated line once."""
    seq = _associations_only(tum_dir, tmp_path)
    for lst in ("rgb.txt", "depth.txt"):
        (seq / lst).unlink()
    names = open_dataset(seq).names
    lines = (seq / "associations.txt").read_text().splitlines()
    (seq / "associations.txt").write_text("\n".join([*lines, lines[-1]]) + "\n")
    assert open_dataset(seq).names == names


def test_a_broken_associations_list_names_the_file_and_line(tum_dir, tmp_path):
    seq = _associations_only(tum_dir, tmp_path)
    for lst in ("rgb.txt", "depth.txt"):
        (seq / lst).unlink()
    lines = (seq / "associations.txt").read_text().splitlines()
    (seq / "associations.txt").write_text("\n".join(lines[:2] + [" ".join(lines[2].split()[:2])] + lines[3:]) + "\n")
    with pytest.raises(DataError, match=r"associations\.txt:3: expected 'rgb_timestamp rgb_file depth_timestamp"):
        open_dataset(seq)
    twice = lines[:2] + [" ".join(lines[2].split()[:3] + [lines[1].split()[3]])] + lines[3:]
    (seq / "associations.txt").write_text("\n".join(twice) + "\n")
    with pytest.raises(DataError, match=r"associations\.txt:3: depth file .* already paired on line 2"):
        open_dataset(seq)
    (seq / "associations.txt").write_text("# nothing\n")
    with pytest.raises(DataError, match="lists no frames"):
        open_dataset(seq)
