"""Every way a command can end, as exactly one stderr line and the right exit code.

- `DepthkitError`: `UsageError` exit 2, `DataError` exit 1 (`reports_errors` per command);
- click's own usage errors (missing option, bad value): exit 2, one line, with a `--help` hint;
- SIGINT / SIGTERM (`depthkit.signals`): exit 130 / 143, after unfinished outputs were discarded;
- standard output or error whose reader went away (`depthkit plugins | head -1`): no message, exit 141
  (128 + SIGPIPE, as a shell reports for any tool a closed pipe cut short; see `depthkit.cli.streams`);
- an OSError nobody turned into a DataError, MemoryError, or a bug: exit 1, one line
  (`DEPTHKIT_DEBUG=1` prints the traceback of a bug).
"""
from __future__ import annotations

import functools
import logging
import os
import re
import sys
from collections.abc import Callable
from typing import Any

import click

from depthkit.cli.streams import (
    PIPE_GONE_EXIT,
    cwd_failure,
    flush_stdout,
    is_pipe_gone,
    silence_gone_streams,
    stdout_failure,
)
from depthkit.errors import DepthkitError
from depthkit.numbers import number_hint

#: click >= 8.2 raises this for a bare group (`depthkit`) where older click printed the help and exited 0.
NO_ARGS_IS_HELP: tuple[type[BaseException], ...] = tuple(
    t for t in (getattr(click.exceptions, "NoArgsIsHelpError", None),) if t is not None)


class CommandError(click.ClickException):
    """A one-line error: exit code 2 for usage mistakes, 1 for data problems."""

    def __init__(self, message: str, exit_code: int = 1) -> None:
        super().__init__(message)
        # click types exit_code as a ClassVar; an instance setting its own is what click.exceptions.Exit does too
        self.exit_code = exit_code  # type: ignore[misc]

    def show(self, file: Any = None) -> None:
        print_error(self.format_message())


class PipeError(BaseException):
    """An EPIPE OSError carried past click, whose `main` turns any EPIPE, stdout's or a worker pipe's, into a
    silent exit 1; `run_guarded` tells the two apart (`error`: the OSError)."""

    def __init__(self, error: OSError) -> None:
        super().__init__(error)
        self.error = error


class Stopped(BaseException):
    """SIGINT/SIGTERM on its way out of a command (not a KeyboardInterrupt, so click passes it on quietly).

    `note`: what the command left in its output folder (set by the runner), for the one line.
    """

    def __init__(self, signum: int, note: str = "") -> None:
        super().__init__(signum)
        self.signum = signum
        self.note = note


def reports_errors(fn: Callable) -> Callable:
    """Decorator: a `DepthkitError` (or running out of memory) becomes a `CommandError`."""

    @functools.wraps(fn)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        try:
            return fn(*args, **kwargs)
        except DepthkitError as err:
            raise CommandError(str(err), err.exit_code) from None
        except MemoryError:
            raise CommandError(out_of_memory(click.get_current_context(silent=True)), 1) from None

    return wrapper


def out_of_memory(ctx: click.Context | None) -> str:
    """The line for a MemoryError in the command of `ctx`: its advice names only options that command has
    (`--max-side` on run and load, fewer `--jobs` on the multi-frame commands; "out of memory (try a smaller
    image, --max-side, ...)" named --max-side on evaluate, batch and fuse, which have none)."""
    options: set[str] = set()
    for command in ((ctx.command, *(c.command for c in _parents(ctx))) if ctx is not None else ()):
        options.update(o for p in command.params if isinstance(p, click.Option) for o in p.opts)
    advice = ["a smaller image"] + [a for opt, a in (("--max-side", "--max-side"), ("--jobs", "fewer --jobs"))
                                    if opt in options]
    return f"out of memory (try {', '.join(advice[:-1])} or {advice[-1]})" if len(advice) > 1 else \
        "out of memory (try a smaller input)"


def _parents(ctx: click.Context) -> list[click.Context]:
    """The contexts above `ctx` below the root group (`load`'s, for a chained stage or export)."""
    out, parent = [], ctx.parent
    while parent is not None and parent.parent is not None:
        out.append(parent)
        parent = parent.parent
    return out


def one_line(message: str) -> str:
    """`message` on one line, with bytes of a non-UTF-8 path shown as \\xNN and a name's control characters (an ESC,
    a carriage return) as their escapes."""
    from depthkit.io.paths import shown, without_controls

    return without_controls(shown(" ".join(str(message).splitlines()).strip()))


class OneLineFormatter(logging.Formatter):
    """Log records (the warnings) as `one_line` writes an error: a frame or file name's newline broke a warning in
    two, and its ESC reached the terminal. A record with a traceback (-vv) keeps its lines."""

    def format(self, record: logging.LogRecord) -> str:
        text = super().format(record)
        return text if record.exc_info or record.stack_info else one_line(text)


def print_error(message: str, prefix: str = "depthkit: error: ") -> None:
    try:
        sys.stderr.write(prefix + one_line(message) + "\n")
        sys.stderr.flush()
    except (OSError, ValueError):  # pragma: no cover - stderr gone
        pass


#: click.Path's "Directory 'x' is a file." (a folder was expected) and "File 'x' is a directory."
_CLICK_KIND = re.compile(r"\b(?:Directory|File) (?P<path>'.*') is (?P<kind>a file|a directory)")
_CLICK_NUMBER = re.compile(r"'(?P<value>[^']*)' is not a valid (?P<kind>integer|float)( range)?")


#: click.IntRange's "0 is not in the range x>=1".
_CLICK_RANGE = re.compile(r"(?P<value>\S+) is not in the range (?P<range>\S+)")


def plain_range(text: str) -> str:
    """click's range ("x>=1", "0<=x<=1", "x<5") in words ("at least 1", "from 0 to 1", "less than 5")."""
    words = {">=": "at least", ">": "more than", "<=": "at most", "<": "less than"}
    both = re.fullmatch(r"(\S+?)(<=?)x(<=?)(\S+)", text)
    if both:
        lo, hi = both[1], both[4]
        if both[2] == both[3] == "<=":
            return f"from {lo} to {hi}"
        return f"{'at least' if both[2] == '<=' else 'more than'} {lo} and {words[both[3]]} {hi}"
    one = re.fullmatch(r"x(>=|>|<=|<)(\S+)", text)
    return f"{words[one[1]]} {one[2]}" if one else text


def unknown_option(err: click.NoSuchOption) -> str | None:
    """The message for an option a subcommand does not have when it names a command (`depthkit run P --validate`)
    or is another command's option (`depthkit run P --jobs 2`, where click suggested '--beams'), else None."""
    ctx = err.ctx
    if ctx is None or ctx.parent is None:  # the group's own options: see LazyGroup.misplaced_option
        return None
    from depthkit.cli.main import COMMANDS, HELP

    root, option = ctx.find_root(), err.option_name
    here = ctx.command_path.split()[1:2]
    name = option.lstrip("-")
    if name in COMMANDS and [name] != here:
        what = HELP[name].rstrip(".")
        return (f"No such option '{option}' of '{ctx.command_path}'; '{name}' is a command of its own, to "
                f"{what[:1].lower()}{what[1:]}: depthkit {name} …")
    group = ctx.parent.command if ctx.parent.parent is not None else None  # `load`'s chain: export holds --out
    if isinstance(group, click.Group) and (chained := _chain_option(ctx, group, option)):
        return chained
    options_of = getattr(root.command, "options_of", None)
    if options_of is None:
        return None
    owners = [n for n in COMMANDS if [n] != here and option in options_of(root, n)]
    if not owners:
        return None
    return f"No such option '{option}' of '{ctx.command_path}'; it is an option of depthkit {', '.join(owners)}"


def _has_option(command: click.Command, option: str) -> bool:
    return any(option in p.opts + p.secondary_opts for p in command.params if isinstance(p, click.Option))


def _chain_option(ctx: click.Context, group: click.Group, option: str) -> str | None:
    """The message for an option given to the wrong step of `load`'s chain: one of `load`'s own (`--rgb` after a
    stage said "it is an option of depthkit run"), of the stage steps (`-p` given to export named 'depthkit load
    segment', whichever stage the user had) or of one other step (`--out` given to a stage: export's)."""
    parent = ctx.parent.command_path if ctx.parent is not None else ""
    here, path = f"No such option '{option}' of '{ctx.command_path}'", parent
    if _has_option(group, option):
        return f"{here}; it is an option of '{path}' itself: give it before the first step ({path} {option} … " \
               f"predict …)"
    siblings = [n for n, c in group.commands.items() if c is not ctx.command and _has_option(c, option)]
    if len(siblings) > 1:
        return f"{here}; it is an option of the steps {', '.join(siblings)}: give it after that step's name " \
               f"({path} {siblings[0]} … {option} …)"
    return f"{here}; it is an option of '{path} {siblings[0]}'" if siblings else None


def plain_message(err: click.UsageError) -> str:
    """click's message for `err` in plain words: "'1e3' is not a valid integer range" says "is not a whole number"
    with advice on how to write it; an unknown option named like a command (`depthkit run P --validate`) names
    that command."""
    message = err.format_message().rstrip(".")
    if isinstance(err, click.NoSuchOption) and (plain := unknown_option(err)):
        return plain
    message = _CLICK_KIND.sub(lambda m: f"{m['path']} is " + ("a file, not a folder" if m["kind"] == "a file" else
                                                              "a folder, not a file"), message)
    message = _CLICK_RANGE.sub(lambda m: f"{m['value']} is out of range: expected {plain_range(m['range'])}", message)
    found = _CLICK_NUMBER.search(message)
    if found:
        whole = found["kind"] == "integer"
        plain = f"'{found['value']}' is not {'a whole number' if whole else 'a number'}"
        message = message.replace(found.group(0), plain + number_hint(found["value"], whole))
    return message


def _usage_hint(err: click.UsageError) -> str:
    ctx = err.ctx
    if ctx is None:
        return ""
    return f" (see '{ctx.command_path} --help')"


def run_guarded(invoke: Callable[[], Any]) -> int:
    """Call `invoke` (a click `main(standalone_mode=False)`) and return the exit code; print at most one line.

    SIGINT and SIGTERM raise inside (see `depthkit.signals.handle_signals`), so
    staging folders are cleaned up on the way out. Warnings filters set by the
    command are restored afterwards.
    """
    import warnings

    from depthkit import signals

    with warnings.catch_warnings(), signals.handle_signals():
        try:
            rv = invoke()
            if failure := flush_stdout():
                print_error(failure)
                return 1
            return rv if isinstance(rv, int) and not isinstance(rv, bool) else 0
        except (signals.Interrupted, Stopped) as err:
            return interrupted(err.signum, getattr(err, "note", ""))
        except click.Abort as err:  # click turns KeyboardInterrupt/EOFError into Abort
            cause = err.__cause__ or err.__context__
            if isinstance(cause, signals.Interrupted):
                return interrupted(cause.signum)
            if isinstance(cause, KeyboardInterrupt):
                return interrupted(2)
            print_error("aborted")
            return 1
        except KeyboardInterrupt:
            return interrupted(2)
        except click.exceptions.Exit as err:
            return err.exit_code
        except click.UsageError as err:
            if signum := signals.received():
                return interrupted(signum)
            if isinstance(err, NO_ARGS_IS_HELP) and err.ctx is not None:  # bare `depthkit` (click >= 8.2 raises)
                click.echo(err.ctx.get_help())  # the help, as `depthkit --help` prints it (not squashed into an error)
                return 0
            print_error(plain_message(err) + _usage_hint(err))
            return 2
        except click.ClickException as err:
            if (signum := signals.received()) and not isinstance(err, CommandError):
                return interrupted(signum)
            print_error(err.format_message())
            return err.exit_code
        except DepthkitError as err:
            print_error(str(err))
            return err.exit_code
        except SystemExit as err:
            code = err.code
            return code if isinstance(code, int) else (0 if code is None else 1)
        except (PipeError, BrokenPipeError, ConnectionResetError) as raised:
            broken = raised.error if isinstance(raised, PipeError) else raised
            if is_pipe_gone(broken):  # `depthkit plugins | head -1`: quiet, 128 + SIGPIPE (see cli/streams.py)
                silence_gone_streams()
                return PIPE_GONE_EXIT
            where = f"{broken.filename}: " if broken.filename else ""
            print_error(f"{where}{broken.strerror or broken}")  # a pipe of the command's own (a worker's)
            return 1
        except MemoryError:
            print_error(out_of_memory(None))
            return 1
        except BaseException as err:  # noqa: BLE001 - the promise is one line, never a traceback
            if signum := signals.received():  # e.g. ImportError of a native module cut by Ctrl-C
                return interrupted(signum)
            if isinstance(err, OSError) and (failure := stdout_failure(err) or cwd_failure(err)):
                print_error(failure)
                return 1
            if isinstance(err, OSError):
                where = f"{err.filename}: " if err.filename else ""
                print_error(f"{where}{err.strerror or err}")
                return 1
            if debug_wanted():
                import traceback

                traceback.print_exc()
            print_error(f"internal error ({err.__class__.__name__}: {err}); "
                        f"please report it (DEPTHKIT_DEBUG=1 shows the traceback)")
            return 1


def debug_wanted() -> bool:
    """Whether DEPTHKIT_DEBUG asks for a bug's traceback: any value but empty, 0, false, no or off (`DEPTHKIT_DEBUG=0`
    printed it too)."""
    return os.environ.get("DEPTHKIT_DEBUG", "").strip().lower() not in ("", "0", "false", "no", "off")


def interrupted(signum: int, note: str = "") -> int:
    """Print the one line of an interruption (`note`: what stays in the output folder) and return 128 + signum."""
    import signal

    from depthkit.io.outfolder import COMMITTED

    name = signal.Signals(signum).name if signum in {s.value for s in signal.Signals} else str(signum)
    if note:
        print_error(f"interrupted by {name}; {note}")
    elif COMMITTED:
        print_error(f"interrupted by {name} after {COMMITTED[-1]} was written in full")
    else:
        print_error(f"interrupted by {name}; unfinished outputs were discarded, existing ones left as they were")
    return 128 + signum
