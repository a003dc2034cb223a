"""Error types: every user mistake becomes one of these, never a traceback.

`UsageError` (exit code 2) is a mistake in how depthkit was called: an unknown
plugin or parameter, a malformed pipeline file. `DataError` (exit code 1) is a
problem with the data handed in: a missing file, a wrong dtype, NaN depth.
"""
from __future__ import annotations


class DepthkitError(Exception):
    """Base of all errors depthkit reports to a user in one line."""

    exit_code = 1


class UsageError(DepthkitError):
    """The command, pipeline or parameters are wrong (exit code 2)."""

    exit_code = 2


class DataError(DepthkitError):
    """An input file or array is missing, unreadable or invalid (exit code 1)."""

    exit_code = 1


class NoSpaceError(DataError):
    """Writing an output failed because its file system is full (exit code 1): later writes would fail too."""

    exit_code = 1
