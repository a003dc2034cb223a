"""The runner, fuse and JSON cases of issue 23 (Ray address probe, fused objects, --jobs cap,
--on-error stop, strict JSON), through the real command line as in `cases.py`.

Three kinds, all in the issue's "before -> now" table (`python tests/reliability/cases.py`):
- `BAD_CASES`: refused inputs, checked like `cases.CASES` (exit code, one stderr line, nothing
  changed on disk); a case may start a server first (`Listener`) and stop it in its teardown;
- `GOOD_CASES`: accepted runs with a check of their output, like `cases.GOOD_CASES`;
- `SCENARIOS`: several commands whose results are compared (the same fuse on three backends, a
  stopped run's folder, the Python API): each returns a one-line verdict and whether it passed.

The data are small and synthetic (built once per process, then copied into each case's `in/`):
`in/frames/`, an NYU-style frame folder of tilted planes (48x36, 4 frames, frame 0002 broken in
`in/broken/`), and `in/seq/`, a sequence of the demo room with its object labels and exact poses
(2 frames at 640x480, `depthkit.samplegen.render_orbit`).
"""
from __future__ import annotations

import atexit
import json
import os
import shutil
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from cases import NONUTF8, Case, Env, H, W, child_env, tree_hash

_CACHE: dict[str, Path] = {}


# -- data ------------------------------------------------------------------------------------------
def write_frames(folder: Path, n: int = 4, broken: tuple[int, ...] = ()) -> Path:
    """A frame folder (rgb/, depth/ in mm, intrinsics.json) of `n` tilted planes; `broken` frames' RGB is garbage."""
    from depthkit.io.images import write_depth_png, write_png

    (folder / "rgb").mkdir(parents=True)
    (folder / "depth").mkdir()
    v, u = np.mgrid[0:H, 0:W]
    for i in range(n):
        name = f"{i:04d}.png"
        gt = (1.5 + 0.2 * i + 0.01 * u + 0.005 * v).astype(np.float32)
        rgb = np.stack([(u * 5 + 40 * i) % 256, (v * 7) % 256, np.full_like(u, 90)], axis=-1).astype(np.uint8)
        if i in broken:
            (folder / "rgb" / name).write_bytes(b"not a png" * 10)
        else:
            write_png(folder / "rgb" / name, rgb)
        write_depth_png(folder / "depth" / name, gt)
    (folder / "intrinsics.json").write_text(json.dumps({"fx": 40.0, "fy": 40.0, "cx": W / 2 - 0.5, "cy": H / 2 - 0.5,
                                                        "width": W, "height": H, "depth_scale": 1000.0}))
    return folder


def write_sequence(folder: Path, n: int = 2, width: int = 640, height: int = 480, span_deg: float = 80.0) -> Path:
    """A sequence of the demo room as a frame folder: rgb/, depth/ (mm), labels/ (the room's objects) with
    labels.json, intrinsics.json, and its exact camera-to-world poses in `poses.txt` (TUM format, in frame order).

    Two 640x480 views 80° apart: enough labelled surface (about 110,000 fine label voxels at 1 cm) that
    the fused label maps outgrow their first allocation (65,536 voxels) and are rehashed, which is where
    the fused objects used to change from run to run.
    """
    from depthkit.io.images import write_depth_png, write_png
    from depthkit.poses import Trajectory, write_tum
    from depthkit.samplegen import OBJECTS, render_orbit

    frames = render_orbit(n_frames=n, width=width, height=height, span_deg=span_deg)
    for sub in ("rgb", "depth", "labels"):
        (folder / sub).mkdir(parents=True, exist_ok=True)
    for i, f in enumerate(frames):
        write_png(folder / "rgb" / f"{i:04d}.png", f["rgb"])
        write_depth_png(folder / "depth" / f"{i:04d}.png", f["depth"], 1000.0)
        write_png(folder / "labels" / f"{i:04d}.png", f["labels"].astype(np.uint16))
    (folder / "labels.json").write_text(json.dumps({str(i): name for i, name, _ in OBJECTS}))
    (folder / "intrinsics.json").write_text(json.dumps({**frames[0]["intrinsics"].to_dict(), "depth_scale": 1000.0}))
    write_tum(folder / "poses.txt", Trajectory(np.array([f["pose"] for f in frames]), np.arange(n, dtype=float)))
    return folder


def cached(name: str) -> Path:
    """The data folder `name` ("frames", "broken" or "seq"), built once per process."""
    if name not in _CACHE:
        root = Path(tempfile.mkdtemp(prefix="depthkit-rel-data-"))
        atexit.register(shutil.rmtree, root, True)  # ignore_errors
        build = {"frames": lambda p: write_frames(p), "broken": lambda p: write_frames(p, broken=(2,)),
                 "seq": lambda p: write_sequence(p)}[name]
        _CACHE[name] = build(root / name)
    return _CACHE[name]


def data(*names: str, then: Callable[[Env], None] | None = None) -> Callable[[Env], None]:
    """A case setup: copy the named data folders into `in/` (then run `then`)."""
    def setup(env: Env) -> None:
        for name in names:
            shutil.copytree(cached(name), env.inp / name)
        if then is not None:
            then(env)
    return setup


# -- servers that are not Ray -------------------------------------------------------------------------
def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Listener:
    """A real server on a loopback port, started and stopped by a case: a web server or a silent TCP port."""

    running: dict[str, Listener] = {}

    @classmethod
    def stop_all(cls) -> None:
        """Stop every listener still running (a case whose teardown did not run)."""
        for key in list(cls.running):
            cls.running.pop(key).stop()

    def __init__(self, kind: str) -> None:
        self.kind = kind
        self.port = free_port()
        if kind == "http":
            self.proc = subprocess.Popen([sys.executable, "-m", "http.server", str(self.port), "--bind", "127.0.0.1"],
                                         stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
            self.sock = None
        else:  # accepts connections (the kernel completes the handshake) and never says a word
            self.proc = None
            self.sock = socket.socket()
            self.sock.bind(("127.0.0.1", self.port))
            self.sock.listen(64)
        deadline = time.monotonic() + 20
        while time.monotonic() < deadline:
            try:
                socket.create_connection(("127.0.0.1", self.port), timeout=1).close()
                break
            except OSError:
                time.sleep(0.05)

    @property
    def address(self) -> str:
        return f"127.0.0.1:{self.port}"

    def stop(self) -> None:
        if self.proc is not None:
            self.proc.terminate()
            self.proc.wait(timeout=10)
        if self.sock is not None:
            self.sock.close()


atexit.register(Listener.stop_all)


def listen(kind: str, then: Callable[[Env], None] | None = None) -> Callable[[Env], None]:
    def setup(env: Env) -> None:
        if then is not None:
            then(env)
        Listener.running[str(env.root)] = Listener(kind)
    return setup


def stop_listener(env: Env) -> None:
    server = Listener.running.pop(str(env.root), None)
    if server is not None:
        server.stop()


def ray_args(env: Env) -> list[str]:
    return ["evaluate", env.p("linear.yaml"), "--dataset", env.p("frames"), "--backend", "ray",
            "--ray-address", Listener.running[str(env.root)].address, "--out", str(env.root / "raybad")]


def fuse_args(*extra: str) -> Callable[[Env], list[str]]:
    return lambda env: ["fuse", env.p("linear.yaml"), "--dataset", env.p("seq"), "--poses", env.p("seq/poses.txt"),
                        "--voxel", "0.04", *extra, "--out", str(env.out)]


BAD_CASES: list[Case] = [
    Case("ray-address-http", ray_args, 1, "no Ray cluster there", listen("http", data("frames")),
         "--ray-address at a web server (python -m http.server)", teardown=stop_listener),
    Case("ray-address-silent", ray_args, 1, "no Ray cluster there", listen("tcp", data("frames")),
         "--ray-address at a TCP port that never answers", teardown=stop_listener),
    Case("fuse-voxel-tiny", fuse_args("--voxel", "1e-5"), 2, "--voxel", data("seq"), "fuse --voxel 1e-5"),
    Case("fuse-angle-0", fuse_args("--max-angle", "0"), 2, "--max-angle", data("seq"), "fuse --max-angle 0"),
    Case("fuse-angle-nan", fuse_args("--max-angle", "nan"), 2, "--max-angle", data("seq"), "fuse --max-angle nan"),
    Case("fuse-angle-200", fuse_args("--max-angle", "200"), 2, "--max-angle", data("seq"), "fuse --max-angle 200"),
    Case("fuse-empty-scene", lambda e: ["-q", *fuse_args("--depth-max", "0.05")(e)], 1, "fused scene is empty",
         data("seq"), "fuse that fuses no surface (-q, --depth-max 0.05)"),
]


# -- accepted runs ---------------------------------------------------------------------------------------
def strict_json_problems(root: Path) -> list[str]:
    """Every .json under `root` that a strict reader rejects (not UTF-8, NaN/Infinity, a lone surrogate)."""
    def no_constant(name: str) -> None:
        raise ValueError(f"bare {name}")

    def walk(value) -> None:
        if isinstance(value, str):
            value.encode("utf-8")  # a lone surrogate (a \\udcxx escape) raises
        elif isinstance(value, dict):
            for k, v in value.items():
                walk(k)
                walk(v)
        elif isinstance(value, list):
            for v in value:
                walk(v)

    bad = []
    for dirpath, _, filenames in os.walk(root):
        for name in filenames:
            if name.endswith(".json"):
                path = Path(dirpath) / name
                try:
                    walk(json.loads(path.read_bytes().decode("utf-8"), parse_constant=no_constant))
                except (ValueError, UnicodeError) as err:
                    bad.append(f"{os.path.relpath(path, root)}: {type(err).__name__}: {str(err)[:80]}")
    return sorted(bad)


def _complete(folder: Path) -> None:
    """`folder` is a complete run folder: every file its manifest lists (each frame folder's manifest
    too, and then that frame's files) as recorded, and every JSON in it strict."""
    from depthkit.io.manifest import MANIFEST, changed_files, file_entry, read_manifest

    man = read_manifest(folder)
    assert man is not None and man.get("complete", True), "no manifest, or the run is not complete"
    for rel, entry in man["files"].items():
        assert file_entry(folder / rel) == entry, rel
        if rel.endswith("/" + MANIFEST):
            assert changed_files(folder / rel[: -len(MANIFEST) - 1]) == [], rel
    assert strict_json_problems(folder) == [], strict_json_problems(folder)


def capped(expected_frames: int, folder: str = "capped", key: str = "jobs") -> Callable[[Env], None]:
    def check(env: Env) -> None:
        from depthkit.runner import cpu_count

        out = env.root / folder
        _complete(out)
        timings = json.loads((out / "timings.json").read_text())
        assert timings[key] == min(expected_frames, cpu_count()), timings[key]
    return check


def nonutf8_dataset(env: Env) -> None:
    shutil.copytree(cached("frames"), env.inp / NONUTF8)


def nonutf8_paths_round_trip(env: Env) -> None:
    """Strict JSON everywhere, and the non-UTF-8 paths read back (`depthkit.io.jsonio`) byte for byte."""
    from depthkit.io.jsonio import BYTES_PREFIX, loads
    from depthkit.io.manifest import read_manifest

    out = env.root / NONUTF8
    _complete(out)
    raw = json.loads((out / "summary.json").read_text())
    assert raw["dataset"]["path"].startswith(BYTES_PREFIX)
    assert os.fsencode(loads((out / "summary.json").read_text())["dataset"]["path"]) == os.fsencode(env.inp / NONUTF8)
    assert os.fsencode(read_manifest(out)["config"]["dataset"]) == os.fsencode(env.inp / NONUTF8)


def on_frames(command: str, *extra: str) -> Callable[[Env], list[str]]:
    return lambda e: [command, e.p("linear.yaml"), "--dataset", e.p("frames"), *extra, "--out", str(e.root / "capped")]


#: --jobs 12, not the issue's 100: the code before the cap starts every worker asked for (about 200 MiB each).
GOOD_CASES: list[tuple[Case, Callable[[Env], None]]] = [
    (Case("ok-jobs-capped-evaluate", on_frames("evaluate", "--jobs", "12"), 0, "--jobs 12: running", data("frames"),
          "evaluate --jobs 12 on 4 frames"), capped(4)),
    (Case("ok-jobs-capped-batch", on_frames("batch", "--samples", "20", "--jobs", "12"), 0, "--jobs 12: running",
          data("frames"), "batch --jobs 12 on 4 frames"), capped(4)),
    (Case("ok-json-nonutf8", lambda e: ["evaluate", e.p("linear.yaml"), "--dataset", str(e.inp / NONUTF8),
                                        "--out", str(e.root / NONUTF8)], 0, "", nonutf8_dataset,
          "evaluate: dataset and --out on non-UTF-8 paths (strict JSON)"), nonutf8_paths_round_trip),
]


# -- scenarios: several commands, one verdict ---------------------------------------------------------------
@dataclass
class Verdict:
    ok: bool
    text: str


@dataclass
class Scenario:
    id: str
    what: str
    run: Callable[[Path, str, float], Verdict]  # (a fresh folder, the interpreter, timeout per command)


def user_env() -> dict[str, str]:
    """The environment a user runs depthkit in: no thread counts pinned (Open3D then uses every core)."""
    env = child_env()
    for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        env.pop(var, None)
    return env


def depthkit_cmd(python: str, args: list[str], cwd: Path, timeout: float,
                 env: dict[str, str] | None = None) -> tuple[int | None, str, float]:
    t0 = time.perf_counter()
    try:
        done = subprocess.run([python, "-m", "depthkit.cli.main", *args], capture_output=True, cwd=cwd,
                              env=env or child_env(), timeout=timeout)
        return done.returncode, done.stderr.decode("utf-8", "replace"), time.perf_counter() - t0
    except subprocess.TimeoutExpired:
        return None, "", time.perf_counter() - t0


class RayHead:
    """A real one-node Ray cluster (GCS + raylet) on this machine, started by `ray.init` in a child process that
    prints its GCS address and shuts the cluster down when its stdin closes (so no `ray stop`, which would
    stop every Ray on the machine)."""

    SCRIPT = ("import sys, ray\nray.init(num_cpus=2, include_dashboard=False, log_to_driver=False, "
              "object_store_memory=80 * 1024 * 1024)\nprint(ray.get_runtime_context().gcs_address, flush=True)\n"
              "sys.stdin.read()\nray.shutdown()\n")

    def __init__(self, python: str = sys.executable) -> None:
        self.proc = subprocess.Popen([python, "-c", self.SCRIPT], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                     stderr=subprocess.DEVNULL, env=child_env(), text=True)

    def address(self, timeout: float = 120) -> str:
        import select

        ready, _, _ = select.select([self.proc.stdout], [], [], timeout)
        line = self.proc.stdout.readline().strip() if ready else ""
        if not line:
            raise RuntimeError("the local Ray head did not start")
        return line

    def stop(self) -> None:
        try:
            self.proc.stdin.close()
            self.proc.wait(timeout=60)
        except (OSError, subprocess.TimeoutExpired):
            self.proc.kill()
            self.proc.wait(timeout=10)


FUSE_ARGS = ["--voxel", "0.01", "--depth-max", "6", "--samples", "300"]
#: The sequence's own labels are the objects; nearest-sample fill is the cheapest completion.
FUSE_PIPELINE = "stages:\n  - {stage: segment, plugin: labels}\n  - {stage: predict, plugin: nearest}\n"


def fused_objects(folder: Path) -> dict[str, str]:
    """{objects/…ply and labels.json: sha256} plus metrics.json's object_list, as text."""
    files = {k: v for k, v in tree_hash(folder).items() if k.startswith("objects") or k == "labels.json"}
    metrics = json.loads((folder / "metrics.json").read_text())
    files["object_list"] = json.dumps(metrics["object_list"], sort_keys=True)
    return files


def fuse_determinism(root: Path, python: str, timeout: float) -> Verdict:
    """`depthkit fuse` of one sequence with --jobs 1, --jobs 2 and --backend ray (a running local cluster, reached
    by --ray-address), in a user's environment (Open3D on every core, as in the issue's reproduction)."""
    from concurrent.futures import ThreadPoolExecutor

    seq = root / "seq"
    if not seq.exists():
        shutil.copytree(cached("seq"), seq)
    (root / "objects.yaml").write_text(FUSE_PIPELINE)
    head = RayHead(python)
    try:
        def fuse(name: str, extra: list[str]) -> tuple[str, int | None, str]:
            if extra[:1] == ["ray"]:
                extra = ["--backend", "ray", "--ray-address", head.address()]
            code, err, _ = depthkit_cmd(python, ["-q", "fuse", str(root / "objects.yaml"), "--dataset", str(seq),
                                                 "--poses", str(seq / "poses.txt"), *FUSE_ARGS,
                                                 *extra, "--out", str(root / name)], root, timeout, user_env())
            return name, code, err

        runs = {"jobs1": ["--jobs", "1"], "jobs2": ["--jobs", "2"], "ray": ["ray"]}
        with ThreadPoolExecutor(2) as pool:
            done = list(pool.map(lambda kv: fuse(*kv), runs.items()))
    finally:
        head.stop()
    for name, code, err in done:
        if code != 0:
            return Verdict(False, f"{name}: exit {code}: {err.strip().splitlines()[-1][:120] if err.strip() else ''}")
    found = {name: fused_objects(root / name) for name in runs}
    ref = found["jobs1"]
    n = sum(1 for k in ref if k.endswith(".ply"))
    counts = {name: sum(1 for k in f if k.endswith(".ply")) for name, f in found.items()}
    differ = {name: sorted(k for k in set(f) | set(ref) if f.get(k) != ref.get(k)) for name, f in found.items()}
    if any(differ.values()) or n < 2:
        shown = "; ".join(f"{name}: {len(d)} differ ({counts[name]} objects)" for name, d in differ.items() if d)
        return Verdict(False, f"objects differ from --jobs 1 ({n} objects): {shown or 'fewer than 2 objects'}")
    return Verdict(True, f"{n} objects, objects/ and object_list byte-identical on --jobs 1, --jobs 2, --backend ray")


def stop_writes_reports(root: Path, python: str, timeout: float) -> Verdict:
    """`batch --on-error stop` on 4 frames whose third is broken: exit 1, and failures.csv + summary.json in --out."""
    shutil.copytree(cached("broken"), root / "broken")
    (root / "linear.yaml").write_text("stages:\n  - {stage: predict, plugin: linear}\n")
    out = root / "stopped"
    code, err, _ = depthkit_cmd(python, ["-q", "batch", str(root / "linear.yaml"), "--dataset", str(root / "broken"),
                                         "--samples", "20", "--on-error", "stop", "--out", str(out)], root, timeout)
    lines = [ln for ln in err.splitlines() if ln.strip()]
    have = [n for n in ("failures.csv", "summary.json", "per_frame.csv", "pipeline.yaml") if (out / n).is_file()]
    missing = [n for n in ("failures.csv", "summary.json") if n not in have]
    if code != 1 or len(lines) != 1 or missing:
        return Verdict(False, f"exit {code}, {len(lines)} stderr line(s); missing: {', '.join(missing) or 'none'}")
    failures = (out / "failures.csv").read_text().splitlines()
    summary = json.loads((out / "summary.json").read_text())
    from depthkit.io.manifest import read_manifest, unknown_files

    manifest = read_manifest(out)
    ok = (len(failures) == 2 and failures[1].startswith("0002,load,") and summary["failed"] == ["0002"]
          and manifest is not None and manifest.get("complete") is False and unknown_files(out) == [])
    return Verdict(ok, f"exit 1, one line; {', '.join(have)} written (failed: {summary.get('failed')}, "
                       f"manifest complete: {manifest.get('complete') if manifest else None})")


API_FUSE = """
import sys, depthkit
from depthkit.errors import UsageError
pipe = [{"stage": "predict", "plugin": "linear"}]
try:
    depthkit.fuse(pipe, sys.argv[1], poses=sys.argv[1] + "/poses.txt", jobs=0, voxel=0.04)
    print("jobs=0 accepted")
except UsageError as err:
    print(f"jobs=0 refused: {err}")
result = depthkit.fuse(pipe, sys.argv[1], poses=sys.argv[1] + "/poses.txt", jobs=1, voxel=0.04)
report = getattr(result, "report", None)
print("report:", sorted(report) if isinstance(report, dict) else type(report).__name__)
"""


def api_fuse(root: Path, python: str, timeout: float) -> Verdict:
    """The Python API: `depthkit.fuse(jobs=0)` is refused as the CLI refuses it; `FuseResult.report` exists."""
    shutil.copytree(cached("seq"), root / "seq")
    try:
        done = subprocess.run([python, "-c", API_FUSE, str(root / "seq")], capture_output=True, cwd=root,
                              env=child_env(), timeout=timeout, text=True)
    except subprocess.TimeoutExpired:
        return Verdict(False, f"still running after {timeout:.0f} s")
    lines = done.stdout.strip().splitlines()
    if done.returncode != 0 or len(lines) != 2:
        tail = done.stderr.strip().splitlines()[-1][:120] if done.stderr.strip() else ""
        return Verdict(False, f"{'; '.join(lines)} exit {done.returncode}: {tail}")
    ok = lines[0].startswith("jobs=0 refused: --jobs") and lines[1] == "report: ['metrics', 'timings']"
    return Verdict(ok, "; ".join(lines))


SCENARIOS: list[Scenario] = [
    Scenario("fuse-objects-reproducible", "fuse objects/ + object_list over --jobs 1, --jobs 2, --backend ray",
             fuse_determinism),
    Scenario("stop-writes-reports", "batch --on-error stop: failures.csv and summary.json", stop_writes_reports),
    Scenario("api-fuse", "depthkit.fuse(jobs=0) and FuseResult.report", api_fuse),
]
