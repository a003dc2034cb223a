"""Import every module of a built-in stage package so its plugins register."""
from __future__ import annotations

import importlib
import pkgutil
import sys
from collections.abc import Iterable


def import_submodules(package: str, path: Iterable[str]) -> None:
    """Import each non-private module under `package`; a failing one is reported and skipped."""
    from depthkit.registry import FAILED

    for info in pkgutil.iter_modules(list(path)):
        if info.name.startswith("_"):
            continue
        name = f"{package}.{info.name}"
        try:
            importlib.import_module(name)
        except Exception as err:  # one broken module must not hide the rest
            reason = f"{err.__class__.__name__}: {err}".splitlines()[0]
            if name not in FAILED:
                print(f"depthkit: warning: plugin module {name} failed to import: {reason}", file=sys.stderr)
            FAILED[name] = reason
