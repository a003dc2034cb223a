"""Torch device names as users write them: `auto`, `cpu`, `cuda` or `cuda:N`.

`check_device_name` is data-free (no torch import: `depthkit validate` and config checks use it);
`resolve_device` turns a name into the device to use, refusing a CUDA device that is not there.

>>> check_device_name("cuda:1", "device")
'cuda:1'
>>> check_device_name("gpu", "device")
Traceback (most recent call last):
...
depthkit.errors.UsageError: device: expected auto, cpu, cuda or cuda:N, got 'gpu'
"""
from __future__ import annotations

import re
from typing import Any

from depthkit.errors import UsageError

_NAME = re.compile(r"auto|cpu|cuda(:[0-9]{1,4})?")


def check_device_name(name: Any, where: str = "device") -> str:
    """`name` when it is auto, cpu, cuda or cuda:N; else a one-line `UsageError` naming `where`."""
    if not isinstance(name, str) or not _NAME.fullmatch(name):
        from depthkit.io.configfile import brief

        raise UsageError(f"{where}: expected auto, cpu, cuda or cuda:N, got {brief(name)}")
    return name


def resolve_device(name: str, where: str = "device") -> str:
    """'auto' → 'cuda' when available else 'cpu'; a CUDA device that is not available is a `UsageError`."""
    check_device_name(name, where)
    if name == "cpu":
        return "cpu"
    import torch

    if name == "auto":
        return "cuda" if torch.cuda.is_available() else "cpu"
    if not torch.cuda.is_available():
        raise UsageError(f"{where}: '{name}' requested but CUDA is not available (torch {torch.__version__}); use "
                         "cpu, or auto (CUDA when there is one)")
    count = torch.cuda.device_count()
    index = int(name.split(":", 1)[1]) if ":" in name else 0
    if index >= count:
        raise UsageError(f"{where}: '{name}' requested but this machine has {count} CUDA device(s) "
                         f"(cuda:0{'' if count == 1 else f' to cuda:{count - 1}'})")
    return name
