"""Hostile inputs around fusion, point maps and finished run folders, in process (CliRunner): one line each.

Each case was a defect before: an output folder that swallowed an input it was given, an option silently
ignored, a corrupt mesh that crashed Open3D (SIGSEGV), a tampered folder shown as "nothing to show".
"""
from __future__ import annotations

import hashlib
from pathlib import Path

import pytest
from cli_result import one_line
from click.testing import CliRunner
from tiny_inputs import write_sequence

from depthkit.cli.main import main


@pytest.fixture(scope="module")
def seq(tmp_path_factory) -> Path:
    """A 3-frame TUM sequence with ground-truth poses, and map.ply (its world points) beside it."""
    import open3d as o3d

    root = tmp_path_factory.mktemp("hostile-fuse")
    s, xyz = write_sequence(root)
    o3d.io.write_point_cloud(str(root / "map.ply"), o3d.geometry.PointCloud(o3d.utility.Vector3dVector(xyz)))
    (root / "linear.yaml").write_text("stages:\n  - {stage: predict, plugin: linear}\n")
    return s


def refused(args, code: int, *needles: str) -> str:
    return one_line(CliRunner().invoke(main, ["-q", *[str(a) for a in args]]), code, *needles)


def digest(folder: Path) -> dict[str, str]:
    return {str(p.relative_to(folder)): hashlib.sha1(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*")) if p.is_file()}


@pytest.mark.parametrize("command", ["fuse", "batch"])
@pytest.mark.parametrize("where", ["map", "map-trajectory", "scale-trajectory"])
def test_an_out_holding_a_map_or_trajectory_is_refused(seq, tmp_path, command, where):
    """--out over the folder of --sparse-map, of the map's --poses or of --scale-from poses FILE: these were replaced
    with the run's outputs (with --overwrite, or when depthkit had written the folder), deleting the user's input."""
    out = tmp_path / "out"
    out.mkdir()
    given = out / ("map.ply" if where == "map" else "trajectory.txt")
    source = seq.parent / "map.ply" if where == "map" else seq / "groundtruth.txt"
    given.write_bytes(source.read_bytes())
    before = digest(out)
    args = [command, seq.parent / "linear.yaml", "--dataset", seq, "--sampler", "dataset",
            "--sparse-map", given if where == "map" else seq.parent / "map.ply", "--overwrite", "--out", out]
    if where == "map-trajectory":
        args += ["--poses", given]
    if where == "scale-trajectory":
        args += ["--scale-from", "poses", given]
    refused(args, 2, f"--out {out}: would replace the folder holding the input {given}")
    assert digest(out) == before


def test_contradicting_and_impossible_fusion_options(seq, tmp_path):
    fuse = ["fuse", seq.parent / "linear.yaml", "--dataset", seq, "--out", tmp_path / "out"]
    refused([*fuse, "--no-loop-closure"], 2, "--no-loop-closure: for --poses estimate only")  # was ignored
    refused([*fuse, "--depth-max", "1e-9"], 2, "--depth-max 1e-09: less than one --voxel")
    refused([*fuse, "--max-blocks", str(10**13)], 2, f"--max-blocks {10**13}: a budget of", "GiB of memory")
    model = tmp_path / "model"
    model.mkdir()
    refused([*fuse, "--poses", model], 2, f"--poses {model}: is a folder")
    assert not (tmp_path / "out").exists()


def _mesh_ply(path: Path, faces: str, vertex: str = "0 0 2") -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\n"
                    f"element face 1\nproperty list uchar int vertex_indices\nend_header\n{vertex}\n1 0 2\n0 1 2\n"
                    f"3 {faces}\n")


def test_view_of_a_corrupt_or_tampered_folder_is_one_line(tmp_path):
    from depthkit.io.manifest import write_manifest

    run = tmp_path / "run"
    _mesh_ply(run / "objects" / "object_1.ply", "0 1 99999999")  # Open3D reads it, then segfaulted drawing it
    refused(["view", run, "--no-window", "--save", tmp_path / "a.png"], 1,
            "object_1.ply: face 0 names vertex 99999999, but the mesh has vertices 0..2")
    _mesh_ply(run / "objects" / "object_1.ply", "0 1 2", vertex="nan 0 2")
    refused(["view", run, "--no-window", "--save", tmp_path / "a.png"], 1, "1 of 3 vertices hold NaN")
    fused = tmp_path / "fused"
    _mesh_ply(fused / "scene.ply", "0 1 2")
    write_manifest(fused, "fuse")
    (fused / "scene.ply").unlink()  # was "no mesh, point cloud or depth map to show", exit 0
    refused(["view", fused, "--no-window", "--save", tmp_path / "b.png"], 1,
            f"{fused / 'scene.ply'}: listed in {fused / 'manifest.json'} but missing now")
    (fused / "scene.ply").mkdir()
    refused(["view", fused, "--no-window", "--save", tmp_path / "b.png"], 1, "but a folder now")
    (fused / "scene.ply").rmdir()
    _mesh_ply(fused / "scene.ply", "0 1 2")
    (fused / "preview.png").mkdir()  # was printed as the preview, exit 0
    refused(["view", fused, "--no-window"], 2, f"{fused / 'preview.png'}: is not a file")
    assert not (tmp_path / "a.png").exists() and not (tmp_path / "b.png").exists()
