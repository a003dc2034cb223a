"""Every bad input through the real CLI in a subprocess: exit code, one stderr line, no traceback, nothing changed.

The cases live in `cases.py` (which also prints the issue's before -> now table). They all
run once, two at a time, when the first test asks for them (the refused ones, then the accepted
ones); each test then checks one.
"""
from __future__ import annotations

import os
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor

import pytest
from cases import (
    Case,
    Env,
    Result,
    assert_accepted,
    assert_refused,
    every_case,
    make_template,
    prepare,
    run_accepted,
    run_args,
    run_case,
)
from cases_cli import API_CASES, run_api

CASES, GOOD_CASES = every_case()
BY_ID = {c.id: c for c in CASES}
pytestmark = pytest.mark.slow  # ~110 subprocesses: about 30 CPU-seconds in all


@pytest.fixture(scope="session")
def template(tmp_path_factory):
    return make_template(tmp_path_factory.mktemp("reliability") / "template")


@pytest.fixture(scope="session")
def results(template, tmp_path_factory) -> dict[str, Result | str]:
    root = tmp_path_factory.mktemp("cases")

    def one(case):
        try:
            env = prepare(root / case.id, template, case)
        except NotImplementedError as err:
            return case.id, str(err)
        return case.id, run_case(case, env)

    with ThreadPoolExecutor(2) as pool:
        return dict(pool.map(one, CASES))


def test_there_are_at_least_60_cases() -> None:
    assert len(CASES) >= 60 and len(BY_ID) == len(CASES)


@pytest.mark.parametrize("case_id", list(BY_ID))
def test_bad_input(results, case_id: str) -> None:
    case = BY_ID[case_id]
    r = results[case_id]
    if isinstance(r, str):
        pytest.skip(r)
    assert_refused(case, r)


@pytest.fixture(scope="session")
def accepted(template, tmp_path_factory) -> dict[str, tuple[Env, dict[str, str], Result]]:
    return run_accepted(GOOD_CASES, template, tmp_path_factory.mktemp("accepted"))


@pytest.mark.parametrize("case,check", GOOD_CASES, ids=[c.id for c, _ in GOOD_CASES])
def test_now_accepted(accepted, case, check) -> None:
    assert_accepted(case, check, *accepted[case.id])


@pytest.mark.parametrize("statement,needle", [(s, n) for _, _, s, n in API_CASES], ids=[c for c, *_ in API_CASES])
def test_api_call_is_one_usage_error(template, tmp_path, statement: str, needle: str) -> None:
    """The Python API in a real interpreter: one UsageError naming what was expected; no file changes."""
    r = run_api(statement, prepare(tmp_path / "case", template, Case("api", lambda e: [], 0)))
    assert r.code == 3 and r.stdout.startswith("UsageError: ") and needle in r.stdout, r.stdout + r.stderr[-2000:]
    assert len(r.stdout.strip().splitlines()) == 1 and "Traceback" not in r.stderr and r.changed == [], r.changed


def test_error_path_does_not_import_open3d_or_torch(template, tmp_path) -> None:
    """Start-up dominates an error: a bad input to a mesh pipeline must not pay for Open3D or torch."""
    env = prepare(tmp_path / "case", template, BY_ID["csv-nan"])
    args = run_args(env, env.p("mesh.yaml"), sparse=env.p("bad.csv"), labels=env.p("labels.png"))
    done = subprocess.run([sys.executable, "-X", "importtime", "-m", "depthkit.cli.main", *args], capture_output=True,
                          text=True, env={**os.environ, "OMP_NUM_THREADS": "1"})
    assert done.returncode == 1 and "NaN" in done.stderr
    imported = {line.split("|")[-1].strip() for line in done.stderr.splitlines() if line.startswith("import time:")}
    assert not imported & {"open3d", "torch", "ray", "pymeshlab"}, \
        sorted(imported & {"open3d", "torch", "ray", "pymeshlab"})
