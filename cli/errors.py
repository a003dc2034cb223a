"""Turn depthkit's errors into one-line click errors with the right exit code."""
from __future__ import annotations

import functools
from typing import Any, Callable

import click

from depthkit.errors import DepthkitError


class CommandError(click.ClickException):
    """A one-line error: exit code 2 for usage mistakes, 1 for data problems."""

    def __init__(self, message: str, exit_code: int = 1) -> None:
        super().__init__(message)
        self.exit_code = exit_code

    def show(self, file: Any = None) -> None:
        click.echo(f"depthkit: error: {self.format_message()}", err=True)


def reports_errors(fn: Callable) -> Callable:
    """Decorator: a `DepthkitError` (or a missing file) becomes a `CommandError`."""

    @functools.wraps(fn)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        try:
            return fn(*args, **kwargs)
        except DepthkitError as err:
            raise CommandError(str(err), err.exit_code) from None
        except MemoryError:
            raise CommandError("out of memory (try a smaller image or fewer frames)", 1) from None

    return wrapper
