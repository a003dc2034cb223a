"""Hostile datasets at the command line: a broken first frame, frames read from outside the dataset folder."""
from __future__ import annotations

import csv
import json

import numpy as np
from click.testing import CliRunner

from depthkit.cli.main import main
from depthkit.io.images import write_depth_png, write_png

W, H = 24, 18


def _folder(root, n=2):
    (root / "rgb").mkdir(parents=True)
    (root / "depth").mkdir()
    v, u = np.mgrid[0:H, 0:W]
    for i in range(n):
        write_png(root / "rgb" / f"{i:04d}.png", np.dstack([u * 9, v * 13, np.full_like(u, 60 * i)]).astype(np.uint8))
        write_depth_png(root / "depth" / f"{i:04d}.png", (2.0 + 0.02 * u + 0.01 * v).astype(np.float32))
    (root / "intrinsics.json").write_text(json.dumps({"fx": 20.0, "fy": 20.0, "cx": W / 2 - 0.5, "cy": H / 2 - 0.5,
                                                      "width": W, "height": H, "depth_scale": 1000}))
    return root


def _invoke(args):
    return CliRunner().invoke(main, ["-q", *map(str, args)], catch_exceptions=False)


def test_batch_records_a_broken_first_frame_and_goes_on(tmp_path):
    data = _folder(tmp_path / "data")
    write_png(data / "depth" / "0000.png", np.full((H, W), 7, np.uint8))  # 8-bit: not a depth PNG
    (tmp_path / "p.yaml").write_text("- {stage: predict, plugin: linear}\n")
    out = tmp_path / "out"
    result = _invoke(["batch", tmp_path / "p.yaml", "--dataset", data, "--out", out, "--no-meshes"])
    assert result.exit_code == 1 and "1 of 2 frames failed (0000)" in result.stderr, result.output
    with open(out / "failures.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert [r["frame"] for r in rows] == ["0000"] and "uint16" in rows[0]["reason"]
    assert (out / "0001" / "depth.png").is_file() and not (out / "0000").exists()


def test_out_may_not_replace_a_folder_a_tum_list_reads_from(tmp_path):
    seq = tmp_path / "seq"
    _folder(seq, n=1)
    (tmp_path / "mine").mkdir()  # the user's own folder, which rgb.txt reads a frame from
    (seq / "rgb" / "0000.png").rename(tmp_path / "mine" / "photo.png")
    (seq / "rgb.txt").write_text("# timestamp filename\n1.000000 ../mine/photo.png\n")
    (seq / "depth.txt").write_text("# timestamp filename\n1.001000 depth/0000.png\n")
    (tmp_path / "p.yaml").write_text("- {stage: predict, plugin: linear}\n")
    before = (tmp_path / "mine" / "photo.png").read_bytes()
    result = _invoke(["evaluate", tmp_path / "p.yaml", "--dataset", seq, "--out", tmp_path / "mine", "--overwrite"])
    lines = result.stderr.strip().splitlines()
    assert result.exit_code == 2 and len(lines) == 1 and "would replace the folder holding the input" in lines[0]
    assert (tmp_path / "mine" / "photo.png").read_bytes() == before and sorted((tmp_path / "mine").iterdir()) == [
        tmp_path / "mine" / "photo.png"]


def test_fuse_scene_says_which_scenes_there_are(tmp_path):
    data = _folder(tmp_path / "data", n=3)
    (tmp_path / "p.yaml").write_text("- {stage: predict, plugin: linear}\n")
    args = ["fuse", tmp_path / "p.yaml", "--dataset", data, "--out", tmp_path / "out", "--poses", "estimate",
            "--scene", "garage"]
    result = _invoke(args)
    assert result.exit_code == 2 and "gives its frames no scene (expected a frames.csv" in result.stderr
    (data / "frames.csv").write_bytes(b"\xef\xbb\xbfframe,scene\r\n0000,kitchen\r\n0001,bath\r\n")
    result = _invoke(args)
    assert result.exit_code == 2 and "no frames of scene 'garage' (its scenes: bath, kitchen)" in result.stderr
    assert not (tmp_path / "out").exists()
