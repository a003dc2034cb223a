"""NYU-style and generic frame folders (depthkit.datasets.folder) on the real data and on tiny synthetic folders."""
from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from depthkit.camera import Intrinsics
from depthkit.datasets import open_dataset
from depthkit.datasets.folder import NYU40_CLASSES
from depthkit.errors import DataError


def _meta(folder):
    return json.loads((folder / "intrinsics.json").read_text())


def test_nyu_ma_protocol_size_and_intrinsics(nyu_dir):
    ds = open_dataset(nyu_dir)
    assert ds.kind == "folder" and len(ds) == len(list((nyu_dir / "rgb").iterdir()))
    s = ds[0]
    assert s.rgb.shape == (228, 304, 3) and s.rgb.dtype == np.uint8
    assert s.gt.shape == (228, 304) and s.gt.dtype == np.float32
    assert s.intrinsics == Intrinsics.from_dict(_meta(nyu_dir)["ma_et_al_eval"])


def test_nyu_ma_crop_takes_the_published_pixels(nyu_dir):
    """Output pixel (r, c) is input pixel (2(r+6)+1, 2(c+8)+1): nearest ×0.5 then rows 6..233, cols 8..311."""
    raw = open_dataset(nyu_dir, protocol="none")[0]
    ma = open_dataset(nyu_dir)[0]
    assert raw.rgb.shape == (480, 640, 3)
    assert np.array_equal(ma.gt, raw.gt[13:469:2, 17:625:2])
    assert np.array_equal(ma.rgb, raw.rgb[13:469:2, 17:625:2])
    assert np.array_equal(ma.gt_labels, raw.gt_labels[13:469:2, 17:625:2])


def test_nyu_depth_is_millimetres(nyu_dir):
    s = open_dataset(nyu_dir, protocol="none", limit=1)[0]
    png = cv2.imread(str(nyu_dir / "depth" / f"{s.name}.png"), cv2.IMREAD_UNCHANGED)
    assert np.allclose(s.gt, png / 1000.0, atol=1e-6)


def test_to_frame_draws_exactly_n_valid_samples(nyu_dir):
    s = open_dataset(nyu_dir)[0]
    frame = s.to_frame(200, 0)
    hit = frame.sparse > 0
    assert hit.sum() == 200
    assert np.all(s.gt[hit] > 0) and np.array_equal(frame.sparse[hit], s.gt[hit])
    assert frame.gt is not None and np.array_equal(frame.gt, s.gt)
    assert np.array_equal(frame.gt_labels, s.gt_labels)
    assert frame.aux["gt_label_names"] == s.label_names and frame.name == s.name


def test_same_seed_same_samples_different_frames_differ(nyu_dir):
    ds = open_dataset(nyu_dir, limit=2)
    a1, a2 = ds[0].to_frame(200, 0).sparse, ds[0].to_frame(200, 0).sparse
    assert np.array_equal(a1, a2)
    assert not np.array_equal(a1 > 0, ds[0].to_frame(200, 1).sparse > 0)
    assert not np.array_equal(a1 > 0, ds[1].to_frame(200, 0).sparse > 0)


def test_label13_int32_with_names(nyu_dir):
    s = open_dataset(nyu_dir)[0]
    assert s.gt_labels.dtype == np.int32 and s.gt_labels.shape == s.gt.shape
    classes = _meta(nyu_dir)["label13"]["classes"]
    assert s.label_names == {int(k): v for k, v in classes.items()}
    assert set(np.unique(s.gt_labels)) <= {0} | set(s.label_names)


def test_limit_and_laziness(nyu_dir):
    ds = open_dataset(nyu_dir, limit=3)
    assert len(ds) == 3 and ds.names == sorted(ds.names)
    assert [s.name for s in ds] == ds.names
    assert ds[-1].name == ds.names[2] and len(ds[1:]) == 2
    with pytest.raises(IndexError):
        ds[3]


def test_train_folder_scenes_and_crop(nyu_train_dir):
    ds = open_dataset(nyu_train_dir)
    scenes = set(ds.scenes)
    assert None not in scenes and len(scenes) >= 2
    first = ds.scenes[0]
    sub = ds.by_scene([first])
    assert 0 < len(sub) < len(ds) and set(sub.scenes) == {first}
    s = ds[0]
    assert s.scene == first and s.rgb.shape == (228, 304, 3)
    assert s.intrinsics == Intrinsics.from_dict(_meta(nyu_train_dir)["ma_et_al_crop"])
    raw = open_dataset(nyu_train_dir, protocol="none", limit=1)[0]
    assert raw.rgb.shape == (240, 320, 3) and np.array_equal(s.gt, raw.gt[6:234, 8:312])


def test_rawdepth_per_frame_intrinsics_and_label40(nyu_dir):
    root = nyu_dir.parent / "nyu_depth_v2_rawdepth"
    if not root.is_dir():
        pytest.skip(f"{root} is absent")
    ds = open_dataset(root)
    crop = ds[ds.index("gupta_demo_crop")]  # 560x425: not a Ma-protocol size, left as stored
    assert crop.rgb.shape == (425, 560, 3)
    assert crop.intrinsics == Intrinsics.from_dict(_meta(root)["frames"]["gupta_demo_crop"])
    labelled = ds[ds.index("mtrefinenet_000464")]
    raw = open_dataset(root, protocol="none")[ds.index("mtrefinenet_000464")]
    png = cv2.imread(str(root / "label40" / "mtrefinenet_000464.png"), cv2.IMREAD_UNCHANGED).astype(np.int64)
    assert np.array_equal(raw.gt_labels, np.where(png == 255, 0, png + 1))
    assert labelled.gt_labels.shape == (228, 304) and labelled.label_names[1] == NYU40_CLASSES[0]
    assert ds[0].gt_labels is None or ds[0].name == "mtrefinenet_000464"


def test_tum_scale_5000_left_as_is(nyu_dir):
    root = nyu_dir.parent / "tum_rgbd"
    if not root.is_dir():
        pytest.skip(f"{root} is absent")
    s = open_dataset(root)[0]
    assert s.rgb.shape == (480, 640, 3)  # not NYU: the Ma transform is not applied under "auto"
    png = cv2.imread(str(root / "depth" / f"{s.name}.png"), cv2.IMREAD_UNCHANGED)
    assert np.allclose(s.gt, png / 5000.0, atol=1e-6)
    assert s.intrinsics == Intrinsics.from_dict(_meta(root)["frames"][s.name])


# -- generic folders ------------------------------------------------------------
def _generic(tmp_path, stems_rgb=("a", "b"), stems_depth=("a", "b"), w=40, h=30):
    (tmp_path / "rgb").mkdir()
    (tmp_path / "depth").mkdir()
    rng = np.random.default_rng(0)
    for i, s in enumerate(stems_rgb):
        cv2.imwrite(str(tmp_path / "rgb" / f"{s}.{'jpg' if i % 2 else 'png'}"),
                    rng.integers(0, 255, (h, w, 3), dtype=np.uint8))
    for s in stems_depth:
        cv2.imwrite(str(tmp_path / "depth" / f"{s}.png"), rng.integers(500, 3000, (h, w)).astype(np.uint16))
    k = {"fx": 30.0, "fy": 30.0, "cx": w / 2, "cy": h / 2, "width": w, "height": h, "depth_scale": 1000.0}
    (tmp_path / "intrinsics.json").write_text(json.dumps(k))
    return tmp_path


def test_generic_folder_png_and_jpg(tmp_path):
    ds = open_dataset(_generic(tmp_path))
    assert ds.names == ["a", "b"]
    b = ds[1]
    assert b.rgb.shape == (30, 40, 3) and b.gt_labels is None and b.scene is None
    assert b.gt.min() >= 0.5 and b.gt.max() < 3.0
    assert b.to_frame(50, 0).sparse.astype(bool).sum() == 50


def test_unmatched_files_name_the_first_one(tmp_path):
    _generic(tmp_path, stems_rgb=("a", "b", "c"), stems_depth=("a", "b"))
    with pytest.raises(DataError) as err:
        open_dataset(tmp_path)
    msg = str(err.value)
    assert "c.png" in msg and "\n" not in msg


def test_image_size_must_match_intrinsics(tmp_path):
    _generic(tmp_path)
    (tmp_path / "intrinsics.json").write_text(json.dumps({"fx": 30.0, "fy": 30.0, "cx": 10.0, "cy": 10.0, "width": 20,
                                                          "height": 20, "depth_scale": 1000}))
    ds = open_dataset(tmp_path)
    with pytest.raises(DataError, match="a.png"):
        ds[0]


def test_missing_intrinsics_json(tmp_path):
    _generic(tmp_path)
    (tmp_path / "intrinsics.json").unlink()
    with pytest.raises(DataError, match="intrinsics.json"):
        open_dataset(tmp_path)


@pytest.mark.parametrize("text", [
    b"\xef\xbb\xbfframe,scene\r\na,kitchen\r\nb,bath\r\n",  # a spreadsheet's BOM and CRLF
    b"frame, scene, note\na, kitchen, x\nb , bath\n",  # spaces around the cells, a short row
    b"frame\tscene\na\tkitchen\nb\tbath\n",  # tab-separated
    b"frame;scene\na;kitchen\nb;bath\n",  # semicolons, as a spreadsheet in many locales saves it
    b"frame,scene\na,kitchen\na,kitchen\nb,bath\n",  # a frame listed twice with the same scene
])
def test_frames_csv_scenes_from_odd_but_readable_files(tmp_path, text):
    _generic(tmp_path)
    (tmp_path / "frames.csv").write_bytes(text)
    assert open_dataset(tmp_path).scenes == ["kitchen", "bath"]


def test_odd_intrinsics_json(tmp_path):
    _generic(tmp_path)
    meta = tmp_path / "intrinsics.json"
    k = json.loads(meta.read_text())
    meta.write_bytes(b"\xef\xbb\xbf" + json.dumps(k).encode())  # a BOM is read past
    assert open_dataset(tmp_path)[0].intrinsics.fx == 30.0
    meta.write_text(json.dumps({**k, "depth_scale": 1}))  # millimetres read as metres: kilometres of depth
    with pytest.raises(DataError, match=r"depth/a\.png: depth \d+ m at pixel .* above 1000 m \(stored value / 1, the "
                                        r"depth_scale of .*intrinsics\.json"):
        open_dataset(tmp_path)[0]
    (tmp_path / "label13").mkdir()
    meta.write_text(json.dumps({**k, "label13": ["bed", "chair"]}))
    with pytest.raises(DataError, match=r"intrinsics\.json: label13 must be an object with 'classes'"):
        open_dataset(tmp_path)


@pytest.mark.parametrize("value", [[], 3, "304x228", [0, 0, 10, 10]])
def test_a_published_intrinsics_block_that_is_not_an_object_is_refused(tmp_path, value):
    _generic(tmp_path)
    meta = tmp_path / "intrinsics.json"
    k = json.loads(meta.read_text())
    meta.write_text(json.dumps({**k, "ma_et_al_eval": None}))  # null: as if absent
    assert open_dataset(tmp_path)[0].intrinsics.fx == 30.0
    meta.write_text(json.dumps({**k, "ma_et_al_eval": value}))  # was ignored silently
    with pytest.raises(DataError, match=r"intrinsics\.json: 'ma_et_al_eval' must be an object with fx"):
        open_dataset(tmp_path)


def test_frames_csv_frame_listed_with_two_scenes_is_refused(tmp_path):
    _generic(tmp_path)
    (tmp_path / "frames.csv").write_text("frame,scene\na,kitchen\nb,bath\na,office\n")
    with pytest.raises(DataError, match=r"frames\.csv: line 4: frame 'a' is listed again with another scene "
                                        r"\('kitchen', then 'office'\)"):
        open_dataset(tmp_path)


def test_frames_csv_rows_naming_no_frame_of_the_folder_get_one_warning(tmp_path, caplog):
    import logging

    _generic(tmp_path)
    (tmp_path / "frames.csv").write_text("frame,scene\na,kitchen\nb,bath\n")
    with caplog.at_level(logging.WARNING, logger="depthkit"):
        open_dataset(tmp_path)
    assert [r for r in caplog.records if r.levelno >= logging.WARNING] == []  # every row names a frame: no word
    (tmp_path / "frames.csv").write_text("frame,scene\na,kitchen\nbb,bath\nzz,bath\n")  # a typo for b, and one more
    caplog.clear()
    with caplog.at_level(logging.WARNING, logger="depthkit"):
        ds = open_dataset(tmp_path)
    assert [s.scene for s in ds] == ["kitchen", None]  # b has no scene: its row named "bb"
    lines = [r.getMessage() for r in caplog.records if r.levelno >= logging.WARNING]
    assert len(lines) == 1 and lines[0].endswith("frames.csv: 2 listed frame(s) are not frames of this folder and are "
                                                 "ignored; the first, 'bb' at line 3, matches no image by name")


def test_an_unreadable_sparse_file_fails_its_frame_only_where_its_samples_are_used(tmp_path, caplog):
    import logging

    _generic(tmp_path)
    (tmp_path / "sparse").mkdir()
    (tmp_path / "sparse" / "a.csv").write_text("u,v,depth\n1,2,3,4\n")  # not three numbers
    (tmp_path / "sparse" / "b.csv").write_text("u,v,depth\n1,2,1.5\n")
    ds = open_dataset(tmp_path)
    a = ds[0]  # loads: the error waits for a use of the file
    with pytest.raises(DataError, match=r"sparse/a\.csv: line 2 must hold three numbers"):
        a.to_frame(sampler="dataset", samples=None)
    with caplog.at_level(logging.WARNING, logger="depthkit"):
        frame = a.to_frame(50, 0)  # random samples from gt: the frame goes on, and says why the file is not used
    assert int((frame.sparse > 0).sum()) == 50
    lines = [r.getMessage() for r in caplog.records if r.levelno == logging.WARNING]
    assert len(lines) == 1 and "a.csv" in lines[0] and "not needed: --sampler random" in lines[0]
    assert ds[1].to_frame(sampler="dataset", samples=None).sparse.astype(bool).sum() == 1


def test_frames_csv_frame_given_as_a_file_name(tmp_path):
    _generic(tmp_path)
    (tmp_path / "frames.csv").write_text("frame,scene\na.png,kitchen\nb.jpg,bath\n")
    assert open_dataset(tmp_path).scenes == ["kitchen", "bath"]


def test_a_lens_distortion_in_intrinsics_json_is_refused_in_one_line(tmp_path):
    _generic(tmp_path)
    meta = tmp_path / "intrinsics.json"
    k = json.loads(meta.read_text())
    meta.write_text(json.dumps({**k, "distortion_coefficients": [0, 0, 0, 0, 0]}))  # zeros: a pinhole camera
    assert open_dataset(tmp_path)[0].intrinsics.fx == 30.0
    meta.write_text(json.dumps({**k, "dist_coeffs": [-0.2, 0.05, 0, 0]}))
    with pytest.raises(DataError, match=r"intrinsics\.json: field 'dist_coeffs' gives lens distortion \(-0.2, 0.05, "
                                        r"0, 0\), but this input takes undistorted \(pinhole\) images only"):
        open_dataset(tmp_path)[0]


def test_a_frame_whose_header_states_another_size_is_refused_before_decoding(tmp_path):
    _generic(tmp_path)
    ok, png = cv2.imencode(".png", np.zeros((2, 2, 3), np.uint8))
    data = bytearray(png.tobytes())
    data[16:24] = (20000).to_bytes(4, "big") * 2  # IHDR says 20000x20000 (1.2 GB decoded); the CRC no longer fits
    (tmp_path / "rgb" / "a.png").write_bytes(bytes(data))
    with pytest.raises(DataError, match=r"rgb/a\.png: RGB image is 20000x20000 but the intrinsics are for 40x30"):
        open_dataset(tmp_path)[0]
