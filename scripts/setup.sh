#!/usr/bin/env bash
# Set up depthkit on a fresh Debian/Ubuntu machine: the system libraries Open3D
# needs, a virtual environment in .venv, and depthkit installed editable with its
# test dependencies, the Ray and COLMAP (pycolmap) extras and the lint tools (ruff, mypy). Safe to run again.
set -euo pipefail
cd "$(dirname "$0")/.."

SYSTEM_PACKAGES=(libusb-1.0-0 libgl1 libegl1 libgomp1)
missing=()
for pkg in "${SYSTEM_PACKAGES[@]}"; do
    dpkg -s "$pkg" >/dev/null 2>&1 || missing+=("$pkg")
done
if [ "${#missing[@]}" -gt 0 ]; then
    echo "setup: installing system packages: ${missing[*]}" >&2
    SUDO=""
    if [ "$(id -u)" -ne 0 ]; then SUDO="sudo"; fi
    $SUDO apt-get update -qq
    DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq "${missing[@]}"
fi

PYTHON="${PYTHON:-python3}"
if [ ! -x .venv/bin/python ]; then
    echo "setup: creating .venv with $($PYTHON --version)" >&2
    "$PYTHON" -m venv .venv
fi
.venv/bin/python -m pip install -q --upgrade pip
# torch is pinned to the CPU build 2.13.0 in pyproject.toml (a looser pin pulls a multi-GB CUDA build)
.venv/bin/python -m pip install -q -e '.[test,ray,colmap,lint]'   # ray, colmap: optional extras, installed so CI tests them; lint: ruff, mypy
.venv/bin/python -c "import open3d, torch, depthkit; print(f'setup: depthkit {depthkit.__version__}, open3d {open3d.__version__}, torch {torch.__version__}')" >&2
# First-run cost: byte-compile the sources and compile the numba kernels now (both are cached beside the
# sources), so that a fresh clone's first multi-frame run does not compile them in every worker at once.
.venv/bin/python -m compileall -q depthkit plugins cli
.venv/bin/python -c "from depthkit import kernels; kernels.use_compiled(True); assert kernels.warm_up(), 'numba kernels unavailable'; print('setup: numba kernels compiled and cached')" >&2
