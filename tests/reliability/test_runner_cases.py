"""Issue 23's runner, fuse and JSON cases (`runner_cases.py`) through the real CLI, in subprocesses.

Refused inputs are checked as `test_bad_inputs.py` checks its own (one line, exit code, nothing
changed on disk: for the Ray addresses that includes no manifest, work or staging folder in --out)
and the Ray probe within its promised 10 s; accepted runs by their output; each scenario by its verdict.
"""
from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor

import pytest
from cases import Env, Result, assert_accepted, assert_refused, make_template, prepare, run_accepted, run_case
from runner_cases import BAD_CASES, GOOD_CASES, SCENARIOS, Listener

pytestmark = pytest.mark.slow  # about 20 subprocesses, one of them a local Ray cluster


@pytest.fixture(scope="module")
def template(tmp_path_factory):
    return make_template(tmp_path_factory.mktemp("runner-cases") / "template")


@pytest.fixture(scope="module")
def refused(template, tmp_path_factory):
    root = tmp_path_factory.mktemp("refused")

    def one(case):
        env = prepare(root / case.id, template, case)
        return case.id, run_case(case, env)

    try:
        with ThreadPoolExecutor(2) as pool:
            return dict(pool.map(one, BAD_CASES))
    finally:
        Listener.stop_all()


@pytest.mark.parametrize("case", BAD_CASES, ids=[c.id for c in BAD_CASES])
def test_refused(refused, case) -> None:
    r = refused[case.id]
    assert_refused(case, r)
    if case.id.startswith("ray-address"):
        from depthkit.runner.ray_backend import CONNECT_TIMEOUT

        # the whole command (interpreter start-up included) within the probe's promise
        assert r.seconds < CONNECT_TIMEOUT, r.seconds


@pytest.fixture(scope="module")
def accepted(template, tmp_path_factory) -> dict[str, tuple[Env, dict[str, str], Result]]:
    return run_accepted(GOOD_CASES, template, tmp_path_factory.mktemp("accepted"))


@pytest.mark.parametrize("case,check", GOOD_CASES, ids=[c.id for c, _ in GOOD_CASES])
def test_accepted(accepted, case, check) -> None:
    assert_accepted(case, check, *accepted[case.id])


@pytest.mark.parametrize("scenario", SCENARIOS, ids=[s.id for s in SCENARIOS])
def test_scenario(scenario, tmp_path) -> None:
    import sys

    verdict = scenario.run(tmp_path, sys.executable, 300)
    assert verdict.ok, verdict.text
