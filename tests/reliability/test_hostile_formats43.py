"""Hostile and unusual input file formats (round 43): depth, sparse samples, ground truth and labels given to `run`,
`batch` and `depthkit.complete`. Each case was a defect before (the docstring of each test says how); a refusal is
one line naming the file or option, no --out left and the inputs unchanged.

- a 1-, 2- or 4-bit grey label PNG (a mask, a few classes): libpng widens it to 8 bits by scaling, so ids 1, 2 of
  a 4-bit PNG were read as objects 17, 34 (and 1 of a 1-bit mask as 255), its `names` and labels.json silently
  lost, in `run --labels`, a dataset's labels/ and `depthkit.complete`; the stored ids are read now;
- `--sparse-scale` / `--gt-scale` (and `sparse_scale=` / `gt_scale=` of `depthkit.complete`) beside a float .npy
  or a CSV/JSON point list, whose values are metres: ignored without a word (a .npy of centimetres with
  `--sparse-scale 100` was read as 150 m, exit 0); refused, exit 2, naming the option and the file;
- a file whose name says another format than its bytes: a .npy named .png, a depth PNG named .npy ("not a readable
  .npy array (ValueError)"), a JSON point list named .txt or .csv ("header must be u,v,depth, got '[[1,2,…'"), a
  CSV point list named .tsv, .png or without a suffix, a `sp.csv` link to a .npy: each refused with a line that
  named another problem; each is read as what its bytes are now, as an RGB image already was;
- an empty .npy: "not a readable .npy array (EOFError)"; it says the file is empty, as for a PNG;
- a frame folder's sparse/0000.txt point lists (as `run --sparse` reads .txt): "has no sparse file for frame
  '0000'"; labels/0000.npy (what depthkit writes for ids above 65535): skipped, so `segment.labels` said "give
  --labels", an option batch does not have; both are read now;
- a frame folder whose rgb/ holds .tif images: "depth/0000.png: has no matching RGB file", blaming the depth file;
  the line now names rgb/0000.tif and that a .tif is not read there;
- `evaluate --dataset MODEL --gt DIR --gt-scale S` where DIR holds float .npy metres: the scale ignored, exit 0;
  refused as the same usage error;
- `depthkit.complete(gt=<all zeros>)`: taken, with no metrics and no word (`run --gt` refuses it); refused now;
- `depthkit.complete(gt="gt.png", gt_scale="kitti")` of millimetres: silently 3.9× off, every metric meaningless
  (`run` warns that the scales disagree and which would agree); the same one warning line, in keyword names;
- a frame folder whose sparse/ PNGs are stored at another scale than its depth_scale (5000 beside 1000): `batch
  --sampler dataset` exit 0 with an MAE of 7.7 m and no word; one warning line per frame where its samples are used;
- a point list whose header names a fourth column (`u,v,depth,conf`): the header was taken and then every row
  refused ("line 2 must hold three numbers"); refused at the header, naming the column to drop. A header separated
  by spaces, tabs or semicolons (`u v depth`) says so, as a row of numbers so separated already did; a pandas
  `to_csv` index column (`,u,v,depth`) was "line 1 has an empty cell; it must hold three numbers"; it is named;
- a JSON point list's other keys (`{"points": [...], "units": "mm"}`, a point's `conf`) were ignored without a word:
  one warning line names them; a point of both `depth` and `z` was read at its depth, and is refused;
- a point list (or N×3 array) of 8 or more points all within u, v = 0..1 (normalised coordinates): averaged into
  the 4 top-left pixels, exit 0 with a warning about duplicates; refused, saying how pixels are written;
- points half-way between two pixels (10.5, 11.5, 12.5, 13.5) were rounded half-to-even to 10, 12, 12, 14 (two
  merged, two pixels empty); each goes to the pixel above it now (11, 12, 13, 14).
"""
from __future__ import annotations

import json
import logging
import struct
import zlib
from pathlib import Path

import numpy as np
import pytest
from cli_frames import digest, invoke, refused
from cli_result import one_line
from tiny_inputs import write_gradient_frames

from depthkit.errors import DataError, UsageError
from depthkit.io.images import read_depth, read_labels, write_depth_png, write_png
from depthkit.io.points import read_sparse

W, H = 48, 36
V, U = np.mgrid[0:H, 0:W]
DEPTH = (1.5 + 0.01 * U + 0.005 * V).astype(np.float32)


def _png_chunk(kind: bytes, data: bytes) -> bytes:
    return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF)


def write_low_bit_grey_png(path: Path, ids: np.ndarray, bits: int) -> None:
    """A grey PNG of 1, 2 or 4 bits per pixel (OpenCV writes none) holding `ids` as stored values."""
    rows = b""
    for row in ids:
        packed = "".join(format(int(x), f"0{bits}b") for x in row)
        packed += "0" * (-len(packed) % 8)
        rows += b"\x00" + int(packed, 2).to_bytes(len(packed) // 8, "big")
    ihdr = struct.pack(">IIBBBBB", ids.shape[1], ids.shape[0], bits, 0, 0, 0, 0)
    path.write_bytes(b"\x89PNG\r\n\x1a\n" + _png_chunk(b"IHDR", ihdr) + _png_chunk(b"IDAT", zlib.compress(rows))
                     + _png_chunk(b"IEND", b""))


def write_frame(folder: Path) -> Path:
    """rgb.png, sparse.csv / sparse.npy / sparse.png (60 samples of DEPTH), gt.png, gt.npy, k.json in `folder`."""
    folder.mkdir(parents=True, exist_ok=True)
    write_png(folder / "rgb.png", np.stack([(U * 5) % 256, (V * 7) % 256, np.full_like(U, 90)], -1).astype(np.uint8))
    idx = np.random.default_rng(0).choice(W * H, 60, replace=False)
    sp = np.zeros_like(DEPTH)
    sp.flat[idx] = DEPTH.flat[idx]
    np.save(folder / "sparse.npy", sp)
    write_depth_png(folder / "sparse.png", sp)
    (folder / "sparse.csv").write_text("u,v,depth\n" + "".join(f"{i % W},{i // W},{DEPTH.flat[i]:.4f}\n"
                                                                for i in idx))
    write_depth_png(folder / "gt.png", DEPTH)
    np.save(folder / "gt.npy", DEPTH)
    (folder / "k.json").write_text(json.dumps({"fx": 40.0, "fy": 40.0, "cx": W / 2 - 0.5, "cy": H / 2 - 0.5,
                                               "width": W, "height": H}))
    return folder


def run_args(tmp_path: Path, inp: Path, *extra) -> list:
    return ["run", tmp_path / "linear.yaml", "--rgb", inp / "rgb.png", "--intrinsics", inp / "k.json", *extra,
            "--out", tmp_path / "out"]


# -- (1) 1/2/4-bit grey label PNGs -----------------------------------------------------------------------------------
@pytest.mark.parametrize("bits", [1, 2, 4])
def test_a_low_bit_grey_label_png_gives_its_stored_ids(tmp_path, bits):
    """Was ids × 255, × 85 or × 17 (libpng's widening to 8 bits)."""
    ids = np.where(U < W // 2, 1, (1 << bits) - 1).astype(np.uint8)
    ids[:4] = 0
    write_low_bit_grey_png(tmp_path / "l.png", ids, bits)
    assert np.array_equal(read_labels(tmp_path / "l.png"), ids.astype(np.int32))


def test_run_with_a_4_bit_label_png_keeps_the_names_of_its_ids(tmp_path):
    """Was labels.png of ids 17, 34 and an empty labels.json: the pipeline's names {1: left, 2: right} were lost."""
    inp = write_frame(tmp_path / "in")
    write_low_bit_grey_png(inp / "l.png", np.where(U < W // 2, 1, 2), 4)
    (tmp_path / "seg.yaml").write_text("- {stage: segment, plugin: labels, params: {names: {1: left, 2: right}}}\n"
                                       "- {stage: predict, plugin: linear}\n")
    args = run_args(tmp_path, inp, "--sparse", inp / "sparse.csv", "--labels", inp / "l.png", "--no-preview")
    args[1] = tmp_path / "seg.yaml"
    assert invoke(tmp_path, *args).exit_code == 0
    assert json.loads((tmp_path / "out" / "labels.json").read_text()) == {"1": "left", "2": "right"}


# -- (2) a depth scale beside a file that takes none -----------------------------------------------------------------
@pytest.mark.parametrize("option, role, name, what", [
    ("--sparse-scale", "--sparse", "cm.npy", "a float .npy, whose values are metres"),
    ("--sparse-scale", "--sparse", "sparse.csv", "a point list, whose depths are metres"),
    ("--gt-scale", "--gt", "gt.npy", "a float .npy, whose values are metres"),
])
def test_a_depth_scale_beside_a_file_of_metres_is_refused(tmp_path, option, role, name, what):
    """Was exit 0 with the scale ignored: 150 cm read as 150 m, or the CSV's metres as they were."""
    inp = write_frame(tmp_path / "in")
    np.save(inp / "cm.npy", np.load(inp / "sparse.npy") * 100)
    files = ["--sparse", inp / "sparse.csv"] if role == "--gt" else []
    refused(tmp_path, inp, 2, run_args(tmp_path, inp, *files, role, inp / name, option, "100"),
            f"depthkit: error: {option}: only applies to a depth PNG or an integer .npy; {inp / name} is {what} "
            f"(drop {option}, or save the depths in metres), got {option} 100")


def test_a_depth_scale_still_applies_to_a_png_and_an_integer_npy(tmp_path):
    inp = write_frame(tmp_path / "in")
    np.save(inp / "mm.npy", np.round(np.load(inp / "sparse.npy") * 1000).astype(np.uint16))
    for sparse in ("sparse.png", "mm.npy"):
        assert np.allclose(read_sparse(inp / sparse, (H, W), "mm"), np.load(inp / "sparse.npy"), atol=6e-4)
    assert invoke(tmp_path, *run_args(tmp_path, inp, "--sparse", inp / "mm.npy", "--sparse-scale", "mm",
                                      "--gt", inp / "gt.png", "--gt-scale", "1000", "--no-preview")).exit_code == 0


def test_complete_refuses_a_scale_beside_a_float_npy_file(tmp_path):
    import depthkit

    inp = write_frame(tmp_path / "in")
    np.save(inp / "cm.npy", np.load(inp / "sparse.npy") * 100)
    with pytest.raises(UsageError, match=r"^sparse_scale: only applies to a depth PNG or an integer \.npy; .*cm\.npy "
                                         r"is a float \.npy, whose values are metres \(drop sparse_scale, .*\), got "
                                         r"sparse_scale=100$"):
        depthkit.complete(str(inp / "rgb.png"), str(inp / "cm.npy"), str(inp / "k.json"),
                          [{"stage": "predict", "plugin": "linear"}], sparse_scale=100)


# -- (3) the format from the bytes, not the name ---------------------------------------------------------------------
def test_depth_files_named_as_another_format_are_read_as_what_they_are(tmp_path):
    """A .npy named .png was "not a readable sparse depth image", a PNG named .npy "not a readable .npy array"."""
    inp = write_frame(tmp_path / "in")
    want = np.load(inp / "sparse.npy")
    for source, name in (("sparse.npy", "npy.png"), ("sparse.png", "png.npy"), ("sparse.npy", "npy.PNG")):
        (inp / name).write_bytes((inp / source).read_bytes())
        assert np.allclose(read_sparse(inp / name, (H, W)), want, atol=6e-4), name
        assert np.allclose(read_depth(inp / name, what="ground-truth depth"), want, atol=6e-4), name
    write_png(inp / "labels.npy", np.where(U < 10, 3, 0).astype(np.uint16))  # a label PNG named .npy
    assert np.array_equal(read_labels(inp / "labels.npy"), np.where(U < 10, 3, 0))


def test_point_lists_named_as_another_format_are_read_as_points(tmp_path):
    """A JSON list named .txt / .csv was "header must be u,v,depth, got '[[1,2,1.5]…'"; a CSV named .tsv, .png or
    without a suffix "not a readable sparse depth image (expected a 16-bit PNG or .npy)"; a .csv link to a .npy
    "sparse point file is not UTF-8 text"."""
    inp = write_frame(tmp_path / "in")
    want = read_sparse(inp / "sparse.csv", (H, W))
    rows = [[int(u), int(v), float(want[v, u])] for v, u in zip(*np.nonzero(want), strict=True)]
    for name in ("list.txt", "list.csv"):
        (inp / name).write_text(json.dumps(rows))
    for name in ("points.tsv", "points.png", "points"):
        (inp / name).write_text((inp / "sparse.csv").read_text())
    (inp / "link.csv").symlink_to(inp / "sparse.npy")
    for name in ("list.txt", "list.csv", "points.tsv", "points.png", "points", "link.csv"):
        assert np.allclose(read_sparse(inp / name, (H, W)), want, atol=1e-6), name
    before = digest(inp)
    assert invoke(tmp_path, *run_args(tmp_path, inp, "--sparse", inp / "points", "--no-preview")).exit_code == 0
    assert digest(inp) == before


def test_binary_garbage_is_still_refused_as_no_image(tmp_path):
    inp = write_frame(tmp_path / "in")
    (inp / "junk.dat").write_bytes(bytes(range(256)) * 4)
    with pytest.raises(DataError, match=r"junk\.dat: not a readable sparse depth image"):
        read_sparse(inp / "junk.dat", (H, W))


def test_an_empty_npy_says_it_is_empty(tmp_path):
    """Was "not a readable .npy array (EOFError)"."""
    inp = write_frame(tmp_path / "in")
    (inp / "e.npy").write_bytes(b"")
    refused(tmp_path, inp, 1, run_args(tmp_path, inp, "--sparse", inp / "e.npy"),
            f"depthkit: error: {inp / 'e.npy'}: the sparse depth file is empty (expected a .npy array)")


# -- (4) a frame folder's sparse/*.txt and labels/*.npy ----------------------------------------------------------------
def test_a_frame_folder_reads_txt_point_lists_and_npy_labels(tmp_path):
    """sparse/0000.txt was "has no sparse file for frame '0000'"; labels/0000.npy was skipped ("give --labels")."""
    from depthkit.datasets import open_dataset

    ds = write_gradient_frames(tmp_path / "ds", 2)
    (ds / "sparse").mkdir()
    (ds / "labels").mkdir()
    for i in ("0000", "0001"):
        (ds / "sparse" / f"{i}.txt").write_text("u,v,depth\n3,3,1.6\n10,10,1.7\n20,20,1.8\n")
        np.save(ds / "labels" / f"{i}.npy", np.where(U < 24, 1, 70000).astype(np.int32))
    sample = open_dataset(ds)[0]
    assert np.count_nonzero(sample.sparse) == 3 and sample.sparse[10, 10] == pytest.approx(1.7)
    assert set(np.unique(sample.gt_labels)) == {1, 70000}


def test_a_frame_folder_of_tif_rgb_names_the_tif(tmp_path):
    """Was "depth/0000.png: has no matching RGB file with the same name", not a word of rgb/0000.tif."""
    ds = write_gradient_frames(tmp_path / "ds", 1)
    (ds / "rgb" / "0000.png").rename(ds / "rgb" / "0000.tif")
    refused(tmp_path, ds, 1, ["batch", tmp_path / "linear.yaml", "--dataset", ds, "--out", tmp_path / "out"],
            f"{ds / 'rgb' / '0000.tif'} has that name, but a .tif file is not read there")


# -- (5) depthkit.complete's ground truth ------------------------------------------------------------------------------
def test_complete_refuses_ground_truth_without_depth(tmp_path):
    """Was taken: a result without metrics, and no word (run --gt refuses it)."""
    import depthkit

    inp = write_frame(tmp_path / "in")
    np.save(inp / "zero.npy", np.zeros((H, W), np.float32))
    for gt, name in ((np.zeros((H, W), np.float32), "gt"), (str(inp / "zero.npy"), str(inp / "zero.npy"))):
        with pytest.raises(DataError, match=rf"^{name}: holds no ground-truth depth \(every value is 0"):
            depthkit.complete(str(inp / "rgb.png"), str(inp / "sparse.csv"), str(inp / "k.json"),
                              [{"stage": "predict", "plugin": "linear"}], gt=gt)


def test_complete_warns_when_the_ground_truth_scale_disagrees_with_the_samples(tmp_path, caplog):
    """Was silent: gt.png of millimetres read at kitti's 1/256 m, every metric 3.9× off."""
    import depthkit

    inp = write_frame(tmp_path / "in")
    with caplog.at_level(logging.WARNING, logger="depthkit"):
        result = depthkit.complete(str(inp / "rgb.png"), str(inp / "sparse.csv"), str(inp / "k.json"),
                                   [{"stage": "predict", "plugin": "linear"}], gt=str(inp / "gt.png"),
                                   gt_scale="kitti")
    lines = [r.getMessage() for r in caplog.records if "disagree" in r.getMessage()]
    assert len(lines) == 1 and "(check sparse_scale and gt_scale); gt_scale='nyu' (1000) would make them agree" \
        in lines[0] and lines[0].startswith(f"{inp / 'sparse.csv'} vs {inp / 'gt.png'}: ")
    assert result.frame.log["scale_disagreement"] == pytest.approx(3.906, abs=0.01)
    caplog.clear()
    with caplog.at_level(logging.WARNING, logger="depthkit"):  # the right scale: no line
        depthkit.complete(str(inp / "rgb.png"), np.load(inp / "sparse.npy"), str(inp / "k.json"),
                          [{"stage": "predict", "plugin": "linear"}], gt=str(inp / "gt.png"))
    assert not [r for r in caplog.records if "disagree" in r.getMessage()]


def test_run_still_refuses_ground_truth_without_depth(tmp_path):
    inp = write_frame(tmp_path / "in")
    np.save(inp / "zero.npy", np.zeros((H, W), np.float32))
    line = one_line(invoke(tmp_path, *run_args(tmp_path, inp, "--sparse", inp / "sparse.csv", "--gt",
                                               inp / "zero.npy")), 1)
    assert line.endswith("zero.npy: holds no ground-truth depth (every value is 0, which means 'no value')")


# -- (6) a frame folder's sparse/ at another scale than its depth/ ---------------------------------------------------
def test_a_frame_folders_sparse_pngs_at_another_scale_warn_where_they_are_used(tmp_path, caplog):
    """sparse/ PNGs stored at TUM's 5000 in a folder of depth_scale 1000: every sample read 5× too deep, batch
    exit 0 with an MAE of 7.7 m and no word (`run` warns for the same two files)."""
    from depthkit.datasets import open_dataset

    ds = write_gradient_frames(tmp_path / "ds", 1)
    (ds / "sparse").mkdir()
    sp = np.zeros((H, W), np.float32)
    sp[::4, ::4] = read_depth(ds / "depth" / "0000.png", 1000)[::4, ::4]
    write_depth_png(ds / "sparse" / "0000.png", sp, scale=5000)
    sample = open_dataset(ds)[0]
    with caplog.at_level(logging.WARNING, logger="depthkit"):
        sample.to_frame(samples=50)  # drawn from the ground truth: the sparse files are not used, no line
        assert not caplog.records
        sample.to_frame(sampler="dataset")
    lines = [r.getMessage() for r in caplog.records]
    assert len(lines) == 1 and lines[0].startswith(f"{ds / 'sparse' / '0000.png'} vs {ds / 'depth' / '0000.png'}: ")
    assert "the ground truth is 0.2× the samples (median); a sparse PNG is read at the depth_scale 1000 of " \
           f"{ds / 'intrinsics.json'}" in lines[0]
    write_depth_png(ds / "sparse" / "0000.png", sp, scale=1000)  # at the dataset's scale: no line
    caplog.clear()
    with caplog.at_level(logging.WARNING, logger="depthkit"):
        open_dataset(ds)[0].to_frame(sampler="dataset")
    assert not caplog.records


def test_an_nx3_npy_named_png_still_gets_the_point_list_hint(tmp_path):
    np.save(tmp_path / "pts.npy", np.array([[1.0, 2.0, 1.5]] * 5))
    (tmp_path / "pts.png").write_bytes((tmp_path / "pts.npy").read_bytes())
    with pytest.raises(DataError, match=r"pts\.png: sparse depth size 3x5 .* an N×3 \.npy of \(u, v, depth\) points"):
        read_sparse(tmp_path / "pts.png", (H, W))


# -- (7) a point list's header ---------------------------------------------------------------------------------------
@pytest.mark.parametrize("text, message", [
    ("u,v,depth,conf\n1,2,1.5,0.9\n", "line 1: the header names 4 columns, 'u,v,depth,conf'; a point list holds "
                                      "three, u,v,depth: drop 'conf'"),
    ("u v depth\n1 2 1.5\n", "header must be u,v,depth, got 'u v depth': its names are separated by spaces, and a "
                             "point list is comma-separated"),
    ("U\tV\tZ\n1\t2\t1.5\n", "header must be u,v,depth, got 'U\\tV\\tZ': its names are separated by tabs"),
    ("u;v;depth\n1;2;1.5\n", "header must be u,v,depth, got 'u;v;depth': its names are separated by semicolons"),
    (",u,v,depth\n0,1,2,1.5\n", "line 1: the header's first column has no name, a pandas index (write the file with "
                                "to_csv(index=False)); a point list holds three columns, u,v,depth"),
])
def test_a_point_list_header_of_other_columns_or_separators_says_so(tmp_path, text, message):
    """A header with a fourth column was taken and then every row refused ("line 2 must hold three numbers"); a
    header separated by spaces, tabs or semicolons was "header must be u,v,depth, got 'u v depth'", no more."""
    (tmp_path / "p.txt").write_text(text)
    with pytest.raises(DataError) as refusal:
        read_sparse(tmp_path / "p.txt", (H, W))
    assert str(refusal.value).startswith(f"{tmp_path / 'p.txt'}: {message}"), str(refusal.value)
    (tmp_path / "p.txt").write_text("u,v,depth,\n1,2,1.5\n")  # a trailing comma is no column
    assert read_sparse(tmp_path / "p.txt", (H, W))[2, 1] == pytest.approx(1.5)


# -- (8) a COLMAP model's ground truth of float .npy with --gt-scale -------------------------------------------------
def test_gt_scale_beside_a_colmap_ground_truth_of_float_npy_is_refused(tmp_path):
    """Was exit 0, --gt-scale ignored: every ground-truth file a float .npy of metres."""
    from colmap_frame import write_two_image_model

    model, gt = tmp_path / "data" / "model", tmp_path / "data" / "gt"
    model.mkdir(parents=True)
    gt.mkdir()
    write_two_image_model(model)
    for i in range(2):
        np.save(gt / f"f{i}.npy", np.full((H, W), 2.0, np.float32))
    refused(tmp_path, tmp_path / "data", 2, ["evaluate", tmp_path / "linear.yaml", "--dataset", model, "--gt", gt,
                                    "--gt-scale", "1000", "--out", tmp_path / "out"],
            f"depthkit: error: --gt-scale: only applies to depth PNGs or integer .npy; every ground-truth file in {gt} "
            "is a float .npy, whose values are metres (drop --gt-scale), got --gt-scale 1000")


# -- (9) the keys of a JSON point list that are not read --------------------------------------------------------------
def test_the_keys_a_json_point_list_holds_beside_its_points_are_named(tmp_path, caplog):
    """`{"points": [...], "units": "mm"}` or a point's "conf" were ignored without a word (600 mm read as 600 m);
    a point of both "depth" and "z" was read at its "depth"."""
    (tmp_path / "a.json").write_text(json.dumps({"points": [[1, 2, 1.5], [5, 5, 1.6]], "units": "mm"}))
    (tmp_path / "b.json").write_text(json.dumps([{"u": 1, "v": 2, "depth": 1.5, "conf": 0.3}]))
    (tmp_path / "c.json").write_text(json.dumps([{"u": 1, "v": 2, "depth": 1.5, "z": 0.3}]))
    with caplog.at_level(logging.WARNING, logger="depthkit"):
        assert read_sparse(tmp_path / "a.json", (H, W))[2, 1] == pytest.approx(1.5)
        assert read_sparse(tmp_path / "b.json", (H, W))[2, 1] == pytest.approx(1.5)
    assert [r.getMessage() for r in caplog.records] == [
        f"{tmp_path / 'a.json'}: ignoring the key 'units': a point list is read from u, v and depth (or z) alone, "
        "depths in metres",
        f"{tmp_path / 'b.json'}: ignoring the key 'conf' of a point: a point list is read from u, v and depth (or z) "
        "alone, depths in metres"]
    with pytest.raises(DataError, match=r"c\.json: point 1 has both 'depth' and 'z'; give one of them$"):
        read_sparse(tmp_path / "c.json", (H, W))
    caplog.clear()
    (tmp_path / "d.json").write_text(json.dumps({"points": [{"u": 1, "v": 2, "z": 1.5}]}))
    with caplog.at_level(logging.WARNING, logger="depthkit"):
        read_sparse(tmp_path / "d.json", (H, W))
    assert not caplog.records


# -- (10) normalised coordinates -------------------------------------------------------------------------------------
def test_a_point_list_of_normalised_coordinates_is_refused(tmp_path):
    """50 points of u, v in 0..1 were averaged into the 4 top-left pixels, exit 0 (a warning about duplicates)."""
    inp = write_frame(tmp_path / "in")
    uv = np.random.default_rng(1).random((50, 2))
    (inp / "n.csv").write_text("u,v,depth\n" + "".join(f"{a:.4f},{b:.4f},1.5\n" for a, b in uv))
    refused(tmp_path, inp, 1, run_args(tmp_path, inp, "--sparse", inp / "n.csv"),
            f"depthkit: error: {inp / 'n.csv'}: all 50 points lie within u, v = 0..1, normalised image coordinates? a "
            f"point list holds pixels (u = x × {W}, v = y × {H}; pixel centres are whole numbers)")
    (inp / "few.csv").write_text("u,v,depth\n0,0,1.5\n1,0,1.5\n0,1,1.6\n1,1,1.7\n")  # four corner pixels: taken
    assert np.count_nonzero(read_sparse(inp / "few.csv", (H, W))) == 4


# -- (11) points half-way between two pixels -------------------------------------------------------------------------
def test_points_half_way_between_pixels_go_one_way(tmp_path):
    """u = 10.5, 11.5, 12.5, 13.5 (pixel centres written + 0.5) went to pixels 10, 12, 12, 14 (half-to-even): two
    merged, 11 and 13 empty, with a warning about duplicates only; each goes to the pixel above it now."""
    (tmp_path / "h.csv").write_text("u,v,depth\n" + "".join(f"{u + 0.5},5,{1.5 + 0.1 * i}\n"
                                                            for i, u in enumerate(range(10, 14))))
    row = read_sparse(tmp_path / "h.csv", (H, W))[5]
    assert np.nonzero(row)[0].tolist() == [11, 12, 13, 14]
    assert np.allclose(row[11:15], [1.5, 1.6, 1.7, 1.8])
    (tmp_path / "b.csv").write_text(f"u,v,depth\n-0.5,-0.5,1.5\n{W - 0.5},{H - 0.5},1.6\n")  # both borders: inside
    edge = read_sparse(tmp_path / "b.csv", (H, W))
    assert edge[0, 0] == pytest.approx(1.5) and edge[H - 1, W - 1] == pytest.approx(1.6)
