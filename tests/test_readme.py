"""Every command block of README.md runs, so a broken example fails CI.

How README blocks are treated (follow this when you add commands to the README):

- ```` ```bash ```` blocks: each command (a line, with `\\` continuations) runs in a subprocess, in a
  scratch folder that links to the repository's `samples/` and `benchmarks/`; `out/…` is written there.
  `depthkit` / `.venv/bin/depthkit` run this checkout's CLI, `.venv/bin/python` this interpreter.
  It must exit 0 within 5 minutes. Rewrites that keep the suite quick:
  - `depthkit evaluate|batch …` run at most 2 frames and `depthkit fuse …` at most 2 fused frames
    (`--limit` = 2 × `--every`): a missing `--limit` is added, a larger one lowered;
  - `benchmarks/*.py …` take 20-50 s even with `--limit 1`, so they run with `--help` only: the script
    must start and every `--option` of the README line must appear in its help;
  - `../shared/data` becomes `DEPTHKIT_DATA`; a command that needs it is skipped when it is absent;
  - `bash scripts/setup.sh` and `pytest` commands are not run here (`.ci/run` runs them).
- ```` ```python ```` blocks run with this interpreter; ```` ```yaml ```` blocks are checked with
  `depthkit validate` as if the file were in `samples/`; other languages are not run.
- Markers, on the line just before a block's opening fence (an HTML comment, invisible on GitHub):
  - `<!-- readme-test: synopsis -->`: the lines are a syntax summary with placeholders (`PIPELINE.yaml`,
    `DIR`): each `depthkit …` line's subcommand must exist and each `--option` must appear in its `--help`;
  - `<!-- readme-test: skip REASON -->`: the block is not run (say why, e.g. "trains for an hour").
  A single command can be skipped with a trailing `# readme-test: skip REASON` comment.
"""
from __future__ import annotations

import os
import re
import shlex
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
README = REPO / "README.md"
DATA = Path(os.environ.get("DEPTHKIT_DATA") or REPO.parent / "shared" / "data").absolute()  # as tests/conftest.py
MARKER = re.compile(r"<!--\s*readme-test:\s*(\w+)\s*(.*?)\s*-->")
LIMITED = {"evaluate", "batch", "fuse"}


@dataclass
class Command:
    line: int  # 1-based line of the README where it starts
    lang: str
    mode: str  # "run", "synopsis", "skip"
    text: str
    reason: str = ""

    @property
    def id(self) -> str:
        return f"L{self.line}-{self.lang}-{re.sub(r'[^A-Za-z0-9]+', '-', self.text[:40]).strip('-')}"


def parse_readme(text: str) -> list[Command]:
    """Commands of the bash blocks, and whole python/yaml blocks, with their markers."""
    out: list[Command] = []
    lines = text.splitlines()
    i = 0
    while i < len(lines):
        fence = re.match(r"^```(\w+)\s*$", lines[i])
        if not fence:
            i += 1
            continue
        lang = fence.group(1)
        prev = next((lines[j] for j in range(i - 1, -1, -1) if lines[j].strip()), "")
        m = MARKER.search(prev)
        mode, reason = (m.group(1), m.group(2)) if m else ("run", "")
        start = i + 1
        j = start
        while j < len(lines) and not lines[j].startswith("```"):
            j += 1
        body = lines[start:j]
        if lang == "bash":
            k = 0
            while k < len(body):
                first, cmd = k, body[k]
                while cmd.rstrip().endswith("\\") and k + 1 < len(body):
                    k += 1
                    cmd = cmd.rstrip()[:-1] + " " + body[k].strip()
                k += 1
                if cmd.strip() and not cmd.lstrip().startswith("#"):
                    skip = re.search(r"#\s*readme-test:\s*skip\s*(.*)$", cmd)
                    out.append(Command(start + first + 1, lang, "skip" if skip else mode, cmd.strip(),
                                       skip.group(1) if skip else reason))
        elif lang in ("python", "yaml"):
            out.append(Command(start + 1, lang, mode, "\n".join(body) + "\n", reason))
        i = j + 1
    return out


COMMANDS = parse_readme(README.read_text())


def test_readme_has_commands() -> None:
    modes = {c.mode for c in COMMANDS}
    assert sum(c.mode == "run" for c in COMMANDS) >= 3 and modes <= {"run", "synopsis", "skip"}, modes


def cli() -> list[str]:
    return [sys.executable, "-m", "depthkit.cli.main"]


def child_env() -> dict[str, str]:
    return {**os.environ, "OMP_NUM_THREADS": "1", "DEPTHKIT_DATA": str(DATA)}


def rewrite(words: list[str]) -> list[str] | str:
    """The argv to run for one README command, or a reason to skip it."""
    if not words:
        return "empty"
    head = words[0]
    if head == "bash" and words[1:2] == ["scripts/setup.sh"] or Path(head).name == "pytest":
        return "setup and pytest are what .ci/run runs"
    if any("../shared/data" in w for w in words):
        if not DATA.is_dir():
            return f"needs the real data ({DATA} is {'not a folder' if DATA.exists() else 'absent'})"
        words = [w.replace("../shared/data", str(DATA)) for w in words]
        absent = [w for w in words if w.startswith(str(DATA)) and not Path(w).exists()]
        if absent:  # DEPTHKIT_DATA names a folder without this data set (an empty one, say)
            return f"needs the real data ({absent[0]} is absent; DEPTHKIT_DATA names the folder holding it)"
    if head in ("depthkit", ".venv/bin/depthkit"):
        sub = next((w for w in words[1:] if not w.startswith("-")), "")
        return cli() + (limited(words[1:], frame_cap(sub, words)) if sub in LIMITED else words[1:])
    if head in ("python", "python3", ".venv/bin/python"):
        if words[1:2] and words[1].startswith("benchmarks/"):
            return [sys.executable, words[1], "--help"]
        return [sys.executable] + words[1:]
    return f"no rule to run {head!r} (add one here or mark the block)"


def frame_cap(sub: str, words: list[str]) -> int:
    """At most this many dataset frames for a multi-frame command (fuse: two fused frames at its --every)."""
    if sub != "fuse":
        return 2
    every = next((words[i + 1] for i, w in enumerate(words[:-1]) if w == "--every"), "1")
    return 2 * int(every) if every.isdigit() else 2


def limited(args: list[str], cap: int) -> list[str]:
    """`args` with `--limit` set to at most `cap`."""
    out, i, seen = [], 0, False
    while i < len(args):
        w = args[i]
        if w == "--limit" and i + 1 < len(args):
            out += [w, str(min(int(args[i + 1]), cap)) if args[i + 1].isdigit() else args[i + 1]]
            seen, i = True, i + 2
            continue
        if w.startswith("--limit="):
            value = w.split("=", 1)[1]
            w, seen = f"--limit={min(int(value), cap) if value.isdigit() else value}", True
        out.append(w)
        i += 1
    return out if seen else out + ["--limit", str(cap)]


@pytest.fixture(scope="module")
def workspace(tmp_path_factory) -> Path:
    ws = tmp_path_factory.mktemp("readme")
    for name in ("samples", "benchmarks"):
        (ws / name).symlink_to(REPO / name)
    return ws


def _synopsis(cmd: Command) -> None:
    words = [w for w in shlex.split(cmd.text, comments=True) if w not in ("...", "…")]
    assert words[0] == "depthkit", cmd.text
    sub = [w for w in words[1:3] if re.fullmatch(r"[a-z]+", w)]
    path = sub[:2] if sub[:1] == ["plugins"] else sub[:1]
    helps = [path]
    if path == ["load"]:
        helps += [["load", "segment"], ["load", "export"]]
    text = ""
    for p in helps:
        done = subprocess.run(cli() + p + ["--help"], capture_output=True, text=True, env=child_env(), timeout=120)
        assert done.returncode == 0, (p, done.stderr)
        text += done.stdout
    for w in words:
        opt = w.strip("[]").split("=")[0]
        if re.fullmatch(r"--[a-z][a-z0-9-]*|-[a-z]", opt):
            assert re.search(rf"(^|[\s,/]){re.escape(opt)}\b", text, re.M), \
                f"{opt} is not an option of depthkit {' '.join(path)}"


HEAVY = ("run", "load", "evaluate", "batch", "fuse", "train", "view")


def _heavy(cmd: Command) -> bool:
    words = cmd.text.split()
    return cmd.mode == "run" and cmd.lang == "bash" and any(w in HEAVY for w in words[1:3])


#: The `out/…` folders the slow README commands write.
SLOW_OUTPUTS = {m for c in COMMANDS if _heavy(c) for m in re.findall(r"--out (out/[\w./-]+)", c.text)}


def _param(cmd: Command):
    """Commands that run a pipeline take seconds each: marked slow (they still run in CI), and so is a command that
    reads what one of them writes (the Python block on `out/room`: with `-m "not slow"` it failed: no folder)."""
    reads = {o for o in SLOW_OUTPUTS if re.search(rf"{re.escape(o)}(?![\w-])", cmd.text)}
    slow = _heavy(cmd) or cmd.mode == "run" and bool(reads)
    return pytest.param(cmd, id=cmd.id, marks=[pytest.mark.slow] if slow else [])


@pytest.mark.parametrize("cmd", [_param(c) for c in COMMANDS])
def test_readme_command(cmd: Command, workspace: Path, tmp_path: Path) -> None:
    if cmd.mode == "skip":
        pytest.skip(f"README line {cmd.line}: {cmd.reason or 'marked skip'}")
    if cmd.mode == "synopsis":
        _synopsis(cmd)
        return
    if cmd.lang == "python":
        argv: list[str] | str = [sys.executable, "-c", cmd.text]
    elif cmd.lang == "yaml":
        mirror = tmp_path / "samples"
        mirror.mkdir()
        for entry in (REPO / "samples").iterdir():
            (mirror / entry.name).symlink_to(entry)
        (mirror / "readme-block.yaml").write_text(cmd.text)
        argv = cli() + ["validate", str(mirror / "readme-block.yaml")]
    else:
        argv = rewrite(shlex.split(cmd.text, comments=True))
    if isinstance(argv, str):
        pytest.skip(f"README line {cmd.line}: {argv}")
    made = _made_by_a_skipped_command(argv, workspace)
    if made:
        pytest.skip(f"README line {cmd.line}: reads {made}, which a README command that needs the real data writes "
                    f"({DATA} is absent)")
    done = subprocess.run(argv, cwd=workspace, capture_output=True, text=True, env=child_env(), timeout=300)
    assert done.returncode == 0, f"README line {cmd.line}: {cmd.text}\nexit {done.returncode}\n{done.stderr[-3000:]}"
    if argv[-1] == "--help" and "--help" not in cmd.text:  # a benchmark: its options must exist
        for opt in re.findall(r"(?<!\S)(--[a-z][a-z0-9-]*)", cmd.text.split("#")[0]):
            assert opt in done.stdout, f"README line {cmd.line}: {opt} is not an option of {argv[1]}"


def _made_by_a_skipped_command(argv: list[str], workspace: Path) -> str | None:
    """The `out/…` input of a command (a word not after --out or --save) that is absent because the real data is, so the
    command that writes it was skipped (`depthkit view out/tum-fused` after a fuse of the TUM sequence); else None.
    With the data present a missing input still fails the command."""
    if DATA.is_dir():
        return None
    for before, word in zip(["", *argv[:-1]], argv, strict=True):
        if word.startswith("out/") and before not in ("--out", "--save") and not (workspace / word).exists():
            return word
    return None


def files_named(paragraph: str) -> set[str]:
    """The file and folder names in backticks of `paragraph` (`objects/object_<id>[_<name>].ply` as `objects/`)."""
    names = set()
    for word in re.findall(r"`([^`\s]+)`", paragraph):
        if "/" in word.rstrip("/") and not word.startswith("out/"):
            word = word.split("/", 1)[0] + "/"
        if re.fullmatch(r"[\w.-]+\.(png|npy|json|yaml|csv|ply)|[\w-]+/", word):
            names.add(word)
    return names


@pytest.mark.slow
def test_readme_names_every_file_the_main_job_writes(tmp_path: Path) -> None:
    """"The run writes to `out/room/`: …" names each file and folder `depthkit run samples/room.yaml` writes, and
    no other (confidence_colorbar.png and error_colorbar.png were missing)."""
    text = README.read_text()
    start = text.index("The run writes to `out/room/`:")
    named = files_named(text[start:text.index("\n\n", start)])
    out = tmp_path / "room"
    done = subprocess.run(cli() + ["-q", "run", str(REPO / "samples" / "room.yaml"), "--out", str(out)],
                          capture_output=True, text=True, env=child_env(), timeout=300)
    assert done.returncode == 0, done.stderr
    written = {p.name + ("/" if p.is_dir() else "") for p in out.iterdir()}
    assert written == named, (sorted(written - named), sorted(named - written))


def test_a_data_folder_without_the_data_set_skips_its_commands(tmp_path: Path, monkeypatch) -> None:
    """DEPTHKIT_DATA naming an empty folder (or a file) skips a README command that needs the data, with the reason;
    a relative or empty DEPTHKIT_DATA is made absolute (commands run in another folder: they failed)."""
    monkeypatch.setattr(sys.modules[__name__], "DATA", tmp_path)
    why = rewrite(["depthkit", "evaluate", "nyu", "--dataset", "../shared/data/nyu_depth_v2", "--out", "out/x"])
    assert why == f"needs the real data ({tmp_path / 'nyu_depth_v2'} is absent; DEPTHKIT_DATA names the folder " \
                  "holding it)"
    (tmp_path / "file").write_text("x")
    monkeypatch.setattr(sys.modules[__name__], "DATA", tmp_path / "file")
    assert "is not a folder" in rewrite(["depthkit", "batch", "nyu", "--dataset", "../shared/data/nyu_depth_v2"])
    for value, expected in (("rel/data", tmp_path / "rel" / "data"), ("", REPO.parent / "shared" / "data")):
        code = "import sys; sys.path[:0] = [sys.argv[1]]; import test_readme, conftest; " \
               "print(test_readme.DATA); print(conftest.DATA)"
        done = subprocess.run([sys.executable, "-c", code, str(REPO / "tests")], capture_output=True, text=True,
                              cwd=tmp_path, env={**os.environ, "DEPTHKIT_DATA": value}, timeout=120)
        assert done.stdout.split() == [str(expected)] * 2, done.stderr
