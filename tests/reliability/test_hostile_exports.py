"""Hostile output folders for `depthkit view` and extreme values for the writers: each refusal is one line
naming the file, each accepted run writes a correct preview. The folders are written by hand (what
`depthkit run` writes, then broken), so no pipeline runs here."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from depthkit.cli.main import main
from depthkit.errors import DataError
from depthkit.io.images import write_png
from depthkit.io.manifest import read_manifest, write_manifest
from depthkit.viewer import folder_geometries, folder_summary

W, H = 24, 18


def depth_folder(folder: Path, depth: np.ndarray | None = None, kind: str = "run") -> Path:
    """A depth-map output folder as `depthkit run` writes it: depth.npy, rgb.png, intrinsics.json, manifest.json."""
    folder.mkdir(parents=True)
    v, u = np.mgrid[0:H, 0:W]
    np.save(folder / "depth.npy", (2.0 + 0.01 * u + 0.0 * v).astype(np.float32) if depth is None else depth)
    write_png(folder / "rgb.png", np.stack([u * 9, v * 12, np.full_like(u, 90)], axis=-1).astype(np.uint8))
    (folder / "intrinsics.json").write_text(json.dumps({"fx": 20.0, "fy": 20.0, "cx": 11.5, "cy": 8.5,
                                                        "width": W, "height": H}))
    write_manifest(folder, kind)
    return folder


PLY = ("ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\n"
       "element face {faces}\nproperty list uchar int vertex_indices\nend_header\n0 0 1\n1 0 1\n0 1 1\n3 0 1 2\n")


def mesh_folder(folder: Path, faces: int = 1) -> Path:
    """A mesh output folder: objects/object_1.ply (one triangle, or a header that claims `faces`)."""
    depth_folder(folder)
    (folder / "objects").mkdir()
    (folder / "objects" / "object_1.ply").write_text(PLY.format(faces=faces))
    write_manifest(folder, "run")
    return folder


def view(*args: str):
    return CliRunner().invoke(main, ["view", "--no-window", *args])


def one_line(result, code: int, needle: str) -> None:
    assert result.exit_code == code, result.output
    assert needle in result.stderr and result.stderr.count("\n") == 1, result.stderr
    assert "internal error" not in result.stderr


def test_a_ply_that_promises_more_faces_than_it_holds_is_refused(tmp_path) -> None:
    """Refused from its header, before Open3D reads it (RPly stopped at the end of the file and Open3D kept the faces
    it had read, with two warnings; a binary one of 1e9 vertices allocated 22 GB first)."""
    out = mesh_folder(tmp_path / "out", faces=10**9)
    with pytest.raises(DataError, match=r"object_1\.ply: truncated or malformed PLY: its header declares 1000000000 "
                                        r"'face' elements"):
        folder_geometries(out)
    one_line(view(str(out)), 1, "truncated or malformed PLY")
    assert not (out / "preview.png").exists()


def test_a_depth_map_of_zeros_is_nothing_to_draw(tmp_path) -> None:
    out = depth_folder(tmp_path / "out", np.zeros((H, W), np.float32))
    one_line(view(str(out)), 1, "depth.npy: holds no depth (every pixel is 0)")
    assert not (out / "preview.png").exists()


@pytest.mark.parametrize("name", ["intrinsics.json", "rgb.png", "trajectory.txt"])
def test_a_folder_in_place_of_a_file_view_reads_is_named(tmp_path, name) -> None:
    """Was: intrinsics.json or rgb.png a folder -> exit 0, "nothing to show"; trajectory.txt a folder -> a
    preview from the wrong viewpoint (the fused world frame). The meshes themselves are fine."""
    ok = view(str(mesh_folder(tmp_path / "ok")))
    assert ok.exit_code == 0 and (tmp_path / "ok" / "preview.png").is_file(), ok.output
    out = depth_folder(tmp_path / "out") if name == "rgb.png" else mesh_folder(tmp_path / "out")
    if name == "trajectory.txt":  # a fused folder's (its meshes are in world coordinates)
        (out / name).mkdir()
    else:
        (out / name).unlink()
        (out / name).mkdir()
    one_line(view(str(out)), 1, f"{out / name}: ")
    assert not (out / "preview.png").exists()


def test_metrics_and_manifest_that_are_not_json_text_do_not_break_view(tmp_path) -> None:
    """A metrics.json nested 100000 deep or not UTF-8 was an internal error (RecursionError,
    UnicodeDecodeError); a manifest nested that deep was one in every command reading --out."""
    out = depth_folder(tmp_path / "out")
    (out / "metrics.json").write_bytes(b"\xff\xfe{")
    assert folder_summary(out) == str(out)
    (out / "metrics.json").write_text("[" * 100000 + "]" * 100000)
    assert folder_summary(out) == str(out)
    result = view(str(out))
    assert result.exit_code == 0, result.output
    assert (out / "preview.png").stat().st_size > 0
    (out / "manifest.json").write_text("[" * 100000 + "]" * 100000)
    assert read_manifest(out) is None


def test_view_names_an_evaluate_folder_and_never_points_at_a_frame_it_cannot_draw(tmp_path) -> None:
    """evaluate --save-images frames hold PNGs only: the root used to say "view a frame: .../frames/0000",
    and viewing that frame exited 0 with "no mesh, point cloud or depth map to show"."""
    root = tmp_path / "eval"
    frame = root / "frames" / "0000"
    frame.mkdir(parents=True)
    write_png(frame / "depth.png", np.full((H, W), 2000, np.uint16))
    write_manifest(frame, "frame", config={"task": "evaluate", "save_images": True})
    (root / "summary.json").write_text("{}")
    write_manifest(root, "evaluate")
    for folder in (root, frame):
        result = view(str(folder))
        one_line(result, 2, f"{folder}: is an evaluate folder")
        assert "view a frame" not in result.stderr
        assert not (folder / "preview.png").exists()


def test_depths_below_half_a_millimetre_never_make_an_empty_depth_png(tmp_path) -> None:
    """At the default scale (mm) depth.png would have held 0 = "no depth" at every pixel, silently."""
    from depthkit.camera import Intrinsics
    from depthkit.frame import Frame
    from depthkit.io.exports import check_scale_before_run

    sparse = np.zeros((H, W), np.float32)
    sparse[3, 4] = 0.0004
    frame = Frame(name="tiny", rgb=np.zeros((H, W, 3), np.uint8), sparse=sparse,
                  intrinsics=Intrinsics(20.0, 20.0, 11.5, 8.5, W, H))
    with pytest.raises(DataError, match=r"frame tiny: depth PNG scale 1000: depth.png would hold 0 .* pass "
                                        r"--depth-png-scale 1e\+07"):
        check_scale_before_run(frame)
    check_scale_before_run(frame, 1e7)  # 4000 steps: fits


def test_inverse_metrics_of_an_exact_sub_millimetre_prediction_are_zero() -> None:
    from depthkit.metrics import compute_metrics

    gt = np.full((4, 4), 0.0004)
    m = compute_metrics(gt.copy(), gt)
    assert m["irmse"] == 0.0 and m["imae"] == 0.0 and m["mae"] == 0.0


def test_every_writer_refuses_a_depth_png_of_zeros_and_batch_evaluate_say_so_first(tmp_path) -> None:
    """evaluate --save-images --depth-png-scale 1e-9 wrote frames/*/depth.png all 0 and exited 0; batch
    --depth-png-scale 1e9 ran every frame to fail each one: both are a usage line before any work now."""
    from types import SimpleNamespace

    from depthkit.errors import UsageError
    from depthkit.io.exports import check_fits, check_scale_for_dataset

    depth = np.full((H, W), 2.0)
    with pytest.raises(DataError, match=r"frame f: depth.png: every depth \(up to 2 m\) rounds to 0 = no depth"):
        check_fits(depth, 1e-9, "f")
    check_fits(depth, 1000.0, "f")
    sample = SimpleNamespace(sparse=None, gt=depth)
    with pytest.raises(UsageError, match=r"--depth-png-scale 1e-09: depth.png would hold 0"):
        check_scale_for_dataset(sample, 1e-9)
    with pytest.raises(UsageError, match=r"--depth-png-scale 1e\+09: .* even the nearest depth is 2 m"):
        check_scale_for_dataset(sample, 1e9)
    check_scale_for_dataset(sample, None)
    check_scale_for_dataset(sample, 256.0)


def test_an_out_name_no_file_system_takes_is_refused_before_the_run(tmp_path) -> None:
    """A 300-byte --out name ran the whole pipeline, then failed renaming its staging folder."""
    from depthkit.errors import UsageError
    from depthkit.io.outfolder import check_output_folder

    with pytest.raises(UsageError, match=r"--out .*: the name x{24}\.\.\. is 300 bytes; .* at most 255"):
        check_output_folder(tmp_path / ("x" * 300))
    with pytest.raises(UsageError, match=r"the path is \d+ bytes long; .* limit of 4096 bytes"):
        check_output_folder(tmp_path.joinpath(*["d" * 200] * 21))
    assert check_output_folder(tmp_path / ("y" * 255)) == tmp_path / ("y" * 255)


def test_a_too_long_out_name_is_one_usage_line_for_the_dataset_commands(tmp_path) -> None:
    """batch/evaluate/fuse stat --out before checking it: a 300-byte name was "File name too long" (no option)."""
    from depthkit.datasets.base import protected_inputs
    from depthkit.errors import UsageError

    with pytest.raises(UsageError, match=r"^--out .*: the name x{24}\.\.\. is 300 bytes"):
        protected_inputs(object(), tmp_path / ("x" * 300))
    result = view(str(depth_folder(tmp_path / "out")), "--save", str(tmp_path / ("p" * 300 + ".png")))
    one_line(result, 2, "--save ")


def test_view_draws_its_preview_again_at_a_new_size_or_when_it_is_no_png(tmp_path) -> None:
    """`view OUT --size 200x100` answered "preview already in OUT/preview.png" (the run's 400x300); a corrupt
    preview.png was "already there" too. One the manifest does not list is never drawn over."""
    from depthkit.io.image_header import header_size
    from depthkit.io.manifest import changed_files

    out = depth_folder(tmp_path / "out")
    assert view(str(out), "--size", "40x30").exit_code == 0
    assert header_size((out / "preview.png").read_bytes()) == (40, 30)
    assert view(str(out), "--size", "64x48").exit_code == 0
    assert header_size((out / "preview.png").read_bytes()) == (64, 48)
    (out / "preview.png").write_bytes(b"garbage")
    assert view(str(out)).exit_code == 0
    assert header_size((out / "preview.png").read_bytes()) == (400, 300) and changed_files(out) == []
    (out / "manifest.json").unlink()
    one_line(view(str(out), "--size", "40x30"), 2, "is 400x300, not the --size asked for")
    (out / "preview.png").write_bytes(b"mine")
    one_line(view(str(out)), 2, "is not a PNG image")
    assert (out / "preview.png").read_bytes() == b"mine"


def test_a_npy_header_that_promises_terabytes_is_refused_before_any_allocation(tmp_path) -> None:
    """np.load allocates what the header says before it reads: shape (9999999, 99999) was "out of memory"."""
    import io

    from depthkit.io.images import read_depth

    path = tmp_path / "depth.npy"
    np.save(path, np.ones((H, W), np.float32))
    data = path.read_bytes()
    path.write_bytes(data[:len(data) // 2])
    with pytest.raises(DataError, match=r"depth\.npy: a truncated or corrupt \.npy: its header says shape \(18, 24\)"):
        read_depth(path)
    header = io.BytesIO()
    np.lib.format.write_array_header_1_0(header, {"descr": "<f4", "fortran_order": False, "shape": (9999999, 99999)})
    path.write_bytes(header.getvalue() + data[-W * H * 4:])
    with pytest.raises(DataError, match=r"says shape \(9999999, 99999\) of float32 \(3,999,959,600,004 bytes\)"):
        read_depth(path)


def test_view_checks_the_size_of_rgb_png_in_its_header_before_decoding_it(tmp_path) -> None:
    """A 1.2 MB rgb.png of 20000x20000 took 17 s and 2.5 GB before "size does not match"."""
    out = depth_folder(tmp_path / "out")
    write_png(out / "rgb.png", np.zeros((300, 400, 3), np.uint8))
    one_line(view(str(out)), 1, "rgb.png: size 400x300 does not match depth.npy / intrinsics.json (24x18)")


def test_the_frame_view_suggests_is_quoted_for_the_shell(tmp_path) -> None:
    root = tmp_path / "batch"
    depth_folder(root / "a b", kind="frame")
    write_manifest(root, "batch")
    result = view(str(root))
    one_line(result, 2, f"view a frame: depthkit view '{root / 'a b'}'")


def test_an_out_through_a_broken_or_looping_link_says_so(tmp_path) -> None:
    """Was: "--out L/x: L is a file, not a folder" for a dangling or looping symbolic link L."""
    from depthkit.errors import UsageError
    from depthkit.io.outfolder import check_output_folder

    (tmp_path / "loop").symlink_to("loop")
    (tmp_path / "dang").symlink_to("nowhere")
    with pytest.raises(UsageError, match=r"loop is a symbolic link that loops, not a folder"):
        check_output_folder(tmp_path / "loop" / "x")
    with pytest.raises(UsageError, match=r"dang: exists and is not a folder \(a broken symbolic link, to nowhere\)"):
        check_output_folder(tmp_path / "dang")
    with pytest.raises(UsageError, match=r"dang is a broken symbolic link, to nowhere, not a folder"):
        check_output_folder(tmp_path / "dang" / "x")
