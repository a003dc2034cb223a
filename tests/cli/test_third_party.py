"""A third-party plugin, found through the `depthkit.plugins` entry-point group, replaces a built-in."""
from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np

from depthkit.io.images import read_depth

PLUGIN_SOURCE = '''
"""A throwaway third-party predict plugin: every pixel gets the median of the samples."""
import numpy as np
from depthkit.plugin import Param, Plugin
from depthkit.registry import register


@register("predict")
class MedianFill(Plugin):
    """Constant depth: the median of the sparse samples (plus an offset)."""
    name = "median-fill"
    requires = ("sparse",)
    provides = ("depth_pred",)
    params = (Param("offset", float, 0.0, "metres added to the median"),)

    def run(self, frame):
        z = frame.sparse[frame.sparse > 0]
        frame.set_depth_pred(np.full(frame.shape, float(np.median(z)) + self["offset"], np.float32))
'''


def install_fake_distribution(site: Path, dist: str, module: str, source: str, entry_name: str) -> None:
    """Install a package the way pip would leave it: module + `<dist>.dist-info` with entry_points.txt."""
    (site / f"{module}.py").write_text(source)
    info = site / f"{dist}-0.0.1.dist-info"
    info.mkdir(parents=True)
    (info / "METADATA").write_text(f"Metadata-Version: 2.1\nName: {dist}\nVersion: 0.0.1\n")
    (info / "entry_points.txt").write_text(f"[depthkit.plugins]\n{entry_name} = {module}\n")
    (info / "RECORD").write_text("")


def _depthkit(args: list[str], site: Path, cwd: Path) -> subprocess.CompletedProcess:
    env = dict(os.environ)
    env["PYTHONPATH"] = str(site) + os.pathsep + env.get("PYTHONPATH", "")
    return subprocess.run([sys.executable, "-m", "depthkit.cli.main", *args], capture_output=True, text=True, env=env,
                          cwd=cwd, timeout=300)


def test_entry_point_plugin_replaces_builtin(tmp_path: Path, plane_frame, linear_pipeline) -> None:
    site = tmp_path / "site"
    site.mkdir()
    install_fake_distribution(site, "depthkit_median_fill", "depthkit_median_fill", PLUGIN_SOURCE, "median-fill")
    listed = _depthkit(["plugins", "list", "predict.*"], site, tmp_path)
    assert listed.returncode == 0, listed.stderr
    assert "predict.median-fill" in listed.stdout and "predict.linear" in listed.stdout

    out = tmp_path / "out"
    args = ["run", str(linear_pipeline), "--rgb", str(plane_frame["rgb"]), "--sparse", str(plane_frame["sparse"]),
            "--intrinsics", str(plane_frame["intrinsics"]), "--set", "predict=median-fill", "--set",
            "predict.offset=0.5", "--out", str(out), "--no-meshes"]
    result = _depthkit(args, site, tmp_path)
    assert result.returncode == 0, result.stderr
    depth = np.load(out / "depth.npy")
    lines = plane_frame["sparse"].read_text().splitlines()[1:]
    median = float(np.median([float(line.split(",")[2]) for line in lines]))
    assert np.allclose(depth, median + 0.5, atol=1e-5)
    assert np.allclose(read_depth(out / "depth.png"), median + 0.5, atol=1e-3)


def test_broken_third_party_plugin_is_reported_and_others_work(tmp_path: Path, plane_frame, linear_pipeline) -> None:
    site = tmp_path / "site"
    site.mkdir()
    install_fake_distribution(site, "depthkit_broken", "depthkit_broken", "raise ImportError('needs libfoo')\n",
                              "broken")
    listed = _depthkit(["plugins", "list"], site, tmp_path)
    assert listed.returncode == 0
    assert "broken" in listed.stderr and "needs libfoo" in listed.stderr
    assert "predict.linear" in listed.stdout
    out = tmp_path / "out"
    result = _depthkit(["run", str(linear_pipeline), "--rgb", str(plane_frame["rgb"]), "--sparse",
                        str(plane_frame["sparse"]), "--intrinsics", str(plane_frame["intrinsics"]), "--out", str(out),
                        "--no-meshes"], site, tmp_path)
    assert result.returncode == 0, result.stderr
    assert (out / "depth.png").is_file()
    unknown = _depthkit(["run", str(linear_pipeline), "--set", "predict=median-fil", "--rgb", str(plane_frame["rgb"]),
                         "--sparse", str(plane_frame["sparse"]), "--intrinsics", str(plane_frame["intrinsics"]),
                         "--out", str(tmp_path / "o2")], site, tmp_path)
    assert unknown.returncode == 2
    assert "unknown predict plugin 'median-fil'" in unknown.stderr and "linear" in unknown.stderr
    assert not (tmp_path / "o2").exists()


KEYBOARD_INTERRUPT_IN_RUN = PLUGIN_SOURCE.replace('z = frame.sparse[frame.sparse > 0]', 'raise KeyboardInterrupt')


def test_a_plugin_raising_keyboard_interrupt_is_no_ctrl_c(tmp_path: Path, plane_frame, linear_pipeline) -> None:
    """`raise KeyboardInterrupt` in a plugin's import or run read as a Ctrl-C (exit 130, 'interrupted by SIGINT')."""
    site = tmp_path / "site"
    site.mkdir()
    install_fake_distribution(site, "depthkit_ki", "depthkit_ki", "raise KeyboardInterrupt\n", "ki")
    install_fake_distribution(site, "depthkit_ki_run", "depthkit_ki_run", KEYBOARD_INTERRUPT_IN_RUN, "median-fill")
    out = tmp_path / "out"
    inputs = ["--rgb", str(plane_frame["rgb"]), "--sparse", str(plane_frame["sparse"]),
              "--intrinsics", str(plane_frame["intrinsics"])]
    result = _depthkit(["run", str(linear_pipeline), *inputs, "--set", "predict=median-fill", "--out", str(out),
                        "--no-meshes", "--quiet"], site, tmp_path)
    lines = result.stderr.splitlines()
    assert result.returncode == 1 and not out.exists(), result.stderr
    assert "module ki (depthkit_ki) failed to import: it raised KeyboardInterrupt, though no Ctrl-C came" in lines[0]
    assert lines[1] == ("depthkit: error: predict.median-fill (depthkit_ki_run): run failed (KeyboardInterrupt, though "
                        "no Ctrl-C came); the plugin is not part of depthkit: report it to its authors")
