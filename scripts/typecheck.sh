#!/usr/bin/env bash
# Type-check the package with mypy (config: [tool.mypy] in pyproject.toml).
# plugins/ and cli/ install as depthkit.plugins and depthkit.cli (package-dir in pyproject.toml), which mypy
# cannot map by itself: build/typecheck/depthkit is a tree of links that puts them there, rebuilt on every run.
# Reported paths are mapped back to the files in the checkout.
set -euo pipefail
cd "$(dirname "$0")/.."
tree=build/typecheck/depthkit
rm -rf build/typecheck
mkdir -p "$tree"
for entry in depthkit/*; do
    case "$(basename "$entry")" in __pycache__) continue ;; esac
    ln -s "../../../$entry" "$tree/"
done
ln -s ../../../plugins "$tree/plugins"
ln -s ../../../cli "$tree/cli"
.venv/bin/mypy "$@" | sed -e "s#^$tree/plugins/#plugins/#" -e "s#^$tree/cli/#cli/#" -e "s#^$tree/#depthkit/#"
