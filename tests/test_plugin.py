"""Plugin warm-up: the heavy modules a plugin imports on first use load at a worker's start-up instead."""
from __future__ import annotations

import importlib
import subprocess
import sys
from pathlib import Path

from depthkit.registry import list_plugins

NYU_YAML = Path(__file__).resolve().parents[1] / "samples" / "nyu.yaml"


def test_every_built_in_plugins_lazy_imports_exist() -> None:
    plugins = list_plugins()
    assert any(p.lazy_imports for p in plugins)
    for cls in plugins:
        for module in cls.lazy_imports:
            importlib.import_module(module)  # a typo here would only show as a slow first frame


def test_frame_worker_warms_its_plugins_before_the_first_frame(nyu_dir) -> None:
    """In a fresh process: after FrameWorker() Open3D, scikit-image and scipy's interpolators are imported
    and the compiled kernels loaded (2 frames: multi-frame mode); the frames then run as usual."""
    code = f"""
import sys
from depthkit.datasets import open_dataset
from depthkit.pipeline import Pipeline
from depthkit.runner.spec import RunSpec
from depthkit.runner.worker import FrameWorker
ds = open_dataset({str(nyu_dir)!r}, protocol="auto", limit=2)
stages = Pipeline.from_file({str(NYU_YAML)!r}).resolved_data() + [
    {{"stage": "project", "plugin": "pinhole"}}, {{"stage": "triangulate", "plugin": "grid"}},
    {{"stage": "deform", "plugin": "smd"}}, {{"stage": "rasterize", "plugin": "raycast"}}]
w = FrameWorker(RunSpec(dataset=ds, pipeline=stages, sampling={{"samples": 200, "seed": 0}}), None)
print(all(m in sys.modules for m in ("open3d", "skimage.segmentation", "scipy.interpolate", "depthkit.kernels_numba")))
print(w.process(0).status, w.process(1).status)
"""
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, timeout=300)
    assert out.stdout.split() == ["True", "done", "done"], out.stdout + out.stderr
