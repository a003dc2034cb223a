from __future__ import annotations

import pytest

from depthkit.errors import UsageError
from depthkit.plugin import Param, Plugin
from depthkit.registry import STAGES, Registry, get, list_plugins, register, registry


def test_every_stage_has_a_builtin_plugin() -> None:
    stages = {cls.stage for cls in list_plugins()}
    assert set(STAGES) <= stages


def test_unknown_name_lists_installed_and_suggests() -> None:
    with pytest.raises(UsageError) as err:
        get("predict", "lienar")
    msg = str(err.value)
    assert "installed:" in msg and "linear" in msg and "did you mean 'linear'" in msg


def test_unknown_stage_suggests() -> None:
    with pytest.raises(UsageError, match="did you mean 'deform'"):
        registry("defrom")


def test_wildcards() -> None:
    names = [cls.qualified_name() for cls in list_plugins("predict.*")]
    assert names and all(n.startswith("predict.") for n in names)
    assert [c.qualified_name() for c in list_plugins("*linear*")] == [n for n in names if "linear" in n] + [
        c.qualified_name() for c in list_plugins("*linear*") if not c.qualified_name().startswith("predict.")]


def test_register_decorator_and_duplicate_names() -> None:
    reg = Registry("predict")

    class A(Plugin):
        name = "a"

    reg.register(A)
    assert reg._plugins["a"] is A and A.stage == "predict"

    class B(Plugin):
        name = "a"

    with pytest.raises(ValueError, match="registered twice"):
        reg.register(B)
    with pytest.raises(TypeError):
        reg.register(object)  # type: ignore[arg-type]

    class C(Plugin):
        name = "c"
        requires = ("labls",)

    with pytest.raises(TypeError, match="unknown frame field"):
        reg.register(C)
    with pytest.raises(ValueError, match="unknown stage kind"):
        register("nope")


def test_params_validation() -> None:
    class P(Plugin):
        stage, name = "deform", "p"
        params = (
            Param("iterations", int, 10, "n", minimum=1),
            Param("energy", str, "spokes", "e", choices=("spokes", "smoothed")),
            Param("align", bool, True, "b"),
        )

    assert P(iterations="20", align="false").params_values == {"iterations": 20, "energy": "spokes", "align": False}
    with pytest.raises(UsageError, match="'iterations' must be ≥ 1"):
        P(iterations=0)
    with pytest.raises(UsageError, match="must be one of spokes, smoothed"):
        P(energy="cotan")
    with pytest.raises(UsageError, match="must be an int"):
        P(iterations=2.5)
    with pytest.raises(UsageError, match="did you mean 'iterations'"):
        P(iteration=3)
