"""The same command twice gives byte-identical folders; only timings.json (seconds) may differ."""
from __future__ import annotations

import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor

import pytest
from cases import child_env, tree_hash

pytestmark = pytest.mark.slow


def test_run_twice_is_byte_identical_but_for_timings(tmp_path, samples_dir) -> None:
    def run(name: str) -> dict[str, str]:
        out = tmp_path / name
        done = subprocess.run([sys.executable, "-m", "depthkit.cli.main", "-q", "run", str(samples_dir / "room.yaml"),
                               "--out", str(out)], capture_output=True, text=True, env=child_env())
        assert done.returncode == 0, done.stderr
        return tree_hash(out)

    with ThreadPoolExecutor(2) as pool:  # two separate processes, side by side: the same bytes all the same
        a, b = pool.map(run, ("a", "b"))
    assert set(a) == set(b) and "manifest.json" in a and "timings.json" in a and any(p.endswith(".ply") for p in a)
    differ = sorted(p for p in a if a[p] != b[p])
    assert differ == ["timings.json"]
