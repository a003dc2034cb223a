"""`depthkit` entry point: a click group whose subcommands are imported only when used."""
from __future__ import annotations

import contextlib
import os
import signal
import sys

#: The line an interruption before any work prints (the same as `depthkit.cli.errors.interrupted`'s).
EARLY_STOP = "interrupted by {}; unfinished outputs were discarded, existing ones left as they were"


def _stop_early(signum: int, _frame: object) -> None:
    """SIGINT/SIGTERM while the command line still imports (click, the subcommand's module): nothing was written
    yet, so one line and 128 + signum (Python's own handler printed a KeyboardInterrupt traceback here)."""
    with contextlib.suppress(OSError):
        os.write(2, f"depthkit: error: {EARLY_STOP.format(signal.Signals(signum).name)}\n".encode())
    os._exit(128 + signum)


def catch_early_signals() -> None:
    """Install `_stop_early` for SIGINT and SIGTERM unless a signal is ignored (`nohup`, `cmd &` in a script:
    it stays ignored) or already caught by someone else. `LazyGroup.__call__` replaces it within milliseconds."""
    for s in (signal.SIGINT, signal.SIGTERM):
        if signal.getsignal(s) in (signal.default_int_handler, signal.SIG_DFL):
            signal.signal(s, _stop_early)


#: The modules that run the command line as `python -m MODULE` (besides this one).
PROGRAM_MODULES = ("depthkit.__main__", "depthkit.training.__main__")


def _is_the_program() -> bool:
    """True when this module starts the command line: run as `python -m depthkit.cli.main` (or `python -m
    depthkit`, `python -m depthkit.training`), or imported by the `depthkit` console script as the process's main
    module. Not in a pool worker, which imports that script as `__mp_main__` (with the driver's argv) while its own
    main module is `depthkit.runner.child`, nor in a spawned worker, whose main module is named `__mp_main__`."""
    main = sys.modules.get("__main__")
    main_file = getattr(main, "__file__", None) or ""
    spec = getattr(getattr(main, "__spec__", None), "name", "")
    return __name__ == "__main__" or os.path.basename(main_file) == "depthkit" \
        or (getattr(main, "__name__", "") == "__main__" and spec in PROGRAM_MODULES)


if _is_the_program():
    catch_early_signals()

# Everything else after the handlers: logging alone (traceback, linecache, tokenize, threading) took 10-15 ms, a
# window in which Ctrl-C printed a KeyboardInterrupt traceback; contextlib, os, signal and sys are there already.
import importlib  # noqa: E402
import logging  # noqa: E402

import click  # noqa: E402 - importing click and the subcommand takes a noticeable moment

from depthkit import __version__  # noqa: E402


def _flush() -> None:
    for stream in (sys.stdout, sys.stderr):
        with contextlib.suppress(OSError, ValueError, AttributeError):  # AttributeError: a stream set to None
            stream.flush()


#: subcommand -> "module:attribute", imported lazily so `depthkit --help` stays fast.
COMMANDS: dict[str, str] = {
    "run": "depthkit.cli.run:run_command",
    "validate": "depthkit.cli.run:validate_command",
    "plugins": "depthkit.cli.plugins:plugins_group",
    "load": "depthkit.cli.chain:load_group",
    "evaluate": "depthkit.cli.evaluate:evaluate_command",
    "batch": "depthkit.cli.evaluate:batch_command",
    "train": "depthkit.cli.train:train_command",
    "fuse": "depthkit.cli.fuse:fuse_command",
    "pipelines": "depthkit.cli.pipelines:pipelines_group",
    "view": "depthkit.cli.view:view_command",
    "sfm": "depthkit.cli.sfm:sfm_command",
}
HELP = {
    "run": "Run a pipeline file on one frame and write depth maps, PLYs and metrics.",
    "validate": "Check a pipeline file (plugins, parameters, field flow) without running it.",
    "plugins": "List installed plugins or show one plugin's parameters.",
    "load": "Start a chain typed on the command line: load … segment … predict … export --out DIR.",
    "evaluate": "Run a pipeline over a dataset and report metrics (CSV, Markdown, CDF PNG, JSON).",
    "batch": "Run a pipeline over every frame of a dataset folder, writing outputs per frame.",
    "train": "Train EDNet or the Ma et al. baseline from a YAML config.",
    "fuse": "Complete a sequence (every K-th frame) and fuse it: one scene PLY, per-object PLYs, trajectory.",
    "pipelines": "List the shipped pipelines (usable by name: depthkit run nyu ...).",
    "view": "Look at an output folder: an Open3D window, or preview.png without a display.",
    "sfm": "Structure from motion (pycolmap, CPU): photos or video frames -> a COLMAP sparse model.",
}


def _past_click(err: OSError) -> BaseException:
    """`err` as it should leave a command: an EPIPE wrapped in `PipeError` (click's `main` would make any EPIPE a
    silent exit 1; `run_guarded` gives stdout's the quiet 141 and names any other), else itself."""
    import errno

    from depthkit.cli.errors import PipeError

    return PipeError(err) if err.errno == errno.EPIPE else err


#: The group's own flags, accepted after the subcommand too (see `LazyGroup.hoist_global_flags`).
GLOBAL_FLAGS = frozenset({"-q", "--quiet", "-v", "--verbose"})


def _value_options(command: click.Command | None) -> set[str]:
    """Option names of `command` (and of a chain group's subcommands) that take a value."""
    if command is None:
        return set()
    names: set[str] = set()
    commands = [command] + (list(command.commands.values()) if isinstance(command, click.Group) else [])
    for cmd in commands:
        for p in cmd.params:
            if isinstance(p, click.Option) and not p.is_flag and not p.count:
                names.update(p.opts + p.secondary_opts)
    return names


def _option_names(command: click.Command) -> set[str]:
    """Every option name of `command` and, for a group (`load`'s chain), of its subcommands."""
    commands = [command] + (list(command.commands.values()) if isinstance(command, click.Group) else [])
    return {name for cmd in commands for p in cmd.params if isinstance(p, click.Option)
            for name in p.opts + p.secondary_opts}


def _is_global_flag(token: str) -> bool:
    """Whether `token` is the group's -q/-v/--quiet/--verbose, or several of its short ones at once (-vv, -qv)."""
    return token in GLOBAL_FLAGS or (len(token) > 1 and token[0] == "-" and set(token[1:]) <= {"q", "v"})


def _is_option_name(token: str, command: click.Command) -> bool:
    """Whether `token` is one of `command`'s option names, the group's -q/-v (-vv…) or --help."""
    return _is_global_flag(token) or token in ("-h", "--help") or token in _option_names(command)


def _option_as_value(name: str, value: str) -> str:
    """The message for option `name` whose value was left out, so that the option `value` after it would be taken
    as its value (`--out --overwrite` wrote a folder called '--overwrite', exit 0)."""
    return f"{name} is followed by the option {value}, not by its value: give {name} VALUE (a value that starts " \
           f"with '-' as {name}={value})"


def _repeated_in(command: click.Command, args: list[str], start: int, stop: set[str]) -> tuple[str | None, int]:
    """(the message for a single-value option of `command` given twice in `args[start:]`, or for a value option
    followed by an option name instead of its value, or None; the index where the scan stopped: the end, `--`, or
    a token that is no option value and is named in `stop`, a chain's next command)."""
    single = {name: p for p in command.params if isinstance(p, click.Option) and not p.multiple
              and not p.is_flag and not p.count and p.nargs == 1 for name in p.opts}
    takes_value = _value_options(command) if not stop else {
        name for p in command.params if isinstance(p, click.Option) and not p.is_flag and not p.count
        for name in p.opts + p.secondary_opts}
    seen: dict[str, tuple[str, str]] = {}
    n = start
    while n < len(args):
        token = args[n]
        if token == "--" or token in stop:
            break
        if token in takes_value and n + 1 < len(args) and _is_option_name(args[n + 1], command):
            return _option_as_value(token, args[n + 1]), n
        name, _, inline = token.partition("=") if token.startswith("--") else (token, "", "")
        param = single.get(name)
        if param is not None:
            value = inline if "=" in token else (args[n + 1] if n + 1 < len(args) else "")
            n += 1 if "=" in token else 2
            first = seen.get(str(param.name))
            if first is not None:
                return (f"{name} given twice ({first[0]} {first[1]!r}, then {name} {value!r}): depthkit would take "
                        f"the last one silently; give it once"), n
            seen[str(param.name)] = (name, value)
            continue
        n += 1 + (token in takes_value and "=" not in token)
    return None, n


class LazyGroup(click.Group):
    """A group that imports a subcommand's module only when that subcommand runs.

    Every way out is one stderr line and exit code 0/1/2 (130/143 on SIGINT/SIGTERM),
    see `depthkit.cli.errors.run_guarded`. Run as a program (`depthkit …`), an error
    exit skips interpreter teardown so native libraries cannot print after that line.
    """

    def main(self, args=None, prog_name=None, complete_var=None, standalone_mode=True, **extra):
        if not standalone_mode:
            return super().main(args, prog_name, complete_var, standalone_mode=False, **extra)
        from depthkit.cli.errors import run_guarded

        parent = super()
        code = run_guarded(lambda: parent.main(args, prog_name or "depthkit", complete_var, standalone_mode=False,
                                               **extra))
        sys.exit(code)

    def invoke(self, ctx: click.Context):
        try:
            return super().invoke(ctx)
        except KeyboardInterrupt as err:  # past click's handler, which would print a blank line first
            from depthkit.cli.errors import Stopped

            raise Stopped(getattr(err, "signum", 2), getattr(err, "note", "")) from None
        except OSError as err:
            raise _past_click(err) from None

    def make_context(self, info_name, args, parent=None, **extra):
        """The group's own options (`--help`, `--version` print here) with an EPIPE carried past click too."""
        try:
            return super().make_context(info_name, args, parent=parent, **extra)
        except KeyboardInterrupt as err:  # while parsing imports the subcommand's module; click would print a
            from depthkit.cli.errors import Stopped  # blank line before our one

            raise Stopped(getattr(err, "signum", 2), getattr(err, "note", "")) from None
        except OSError as err:
            raise _past_click(err) from None

    def __call__(self, *args, **kwargs):
        """The program's entry: a signal at any moment after this point ends in one line, never a traceback."""
        import os
        import signal

        from depthkit.cli.streams import attach_missing, name_stdout_failures, tolerate_stderr_failures
        from depthkit.signals import handle_signals

        attach_missing()
        name_stdout_failures()
        tolerate_stderr_failures()
        code = 0
        try:
            with handle_signals():  # as early as possible: before this there is only interpreter start-up
                self.main(*args, **kwargs)
        except SystemExit as err:
            code = err.code if isinstance(err.code, int) else (0 if err.code is None else 1)
        except KeyboardInterrupt as err:  # arrived after the command had finished
            from depthkit.cli.errors import interrupted

            code = interrupted(getattr(err, "signum", signal.SIGINT))
        for s in (signal.SIGINT, signal.SIGTERM):
            # The work is done (or reported): a late signal must not cut the exit short. Python restores
            # SIG_DFL for its handlers while finalizing, which would kill the process silently; an
            # ignored signal stays ignored.
            signal.signal(s, signal.SIG_IGN)
        if code != 0:
            _flush()
            logging.shutdown()
            os._exit(code)  # no atexit/destructor chatter after our line (e.g. Open3D memory statistics)
        sys.exit(0)

    def list_commands(self, ctx: click.Context) -> list[str]:
        return list(COMMANDS)

    def get_command(self, ctx: click.Context, name: str) -> click.Command | None:
        target = COMMANDS.get(name)
        if target is None:
            return None
        module, attr = target.split(":")
        try:
            return getattr(importlib.import_module(module), attr)
        except ImportError as err:
            raise click.ClickException(f"command '{name}' is unavailable: {err}") from None

    def format_commands(self, ctx: click.Context, formatter: click.HelpFormatter) -> None:
        rows = [(name, HELP.get(name, "")) for name in COMMANDS]
        with formatter.section("Commands"):
            formatter.write_dl(rows)

    def parse_args(self, ctx: click.Context, args: list[str]) -> list[str]:
        twice = self.repeated_option(ctx, list(args))
        if twice is not None:  # the hint names the --help of the subcommand (or chain step) the option belongs to
            message, step = twice
            name = next(a for a in args if not a.startswith("-"))
            command = self.get_command(ctx, name)
            where = click.Context(command, info_name=name, parent=ctx) if command else ctx
            if step is not None and isinstance(command, click.Group) and step in command.commands:
                where = click.Context(command.commands[step], info_name=step, parent=where)
            raise click.UsageError(message, where)
        try:
            return super().parse_args(ctx, self.hoist_global_flags(ctx, list(args)))
        except click.NoSuchOption as err:
            hint = self.misplaced_option(ctx, args, err.option_name)
            if hint is None:
                raise
            raise click.UsageError(hint, ctx) from None

    def misplaced_option(self, ctx: click.Context, args: list[str], option: str) -> str | None:
        """The message for an option of the subcommand given before it (`depthkit --out DIR run …`, where click
        suggested a group option such as '--quiet'), or None when `option` is no option of that subcommand."""
        name = next((a for a in args if a in COMMANDS), None)
        owners = [n for n in ([name] if name else COMMANDS) if option in self.options_of(ctx, n)]
        if not owners:
            return None
        if name is None:
            return f"'{option}' is an option of a command ({', '.join(owners)}), not of depthkit itself: give the " \
                   f"command first (depthkit {owners[0]} … {option} …)"
        return f"'{option}' is an option of 'depthkit {name}': give it after the command (depthkit {name} … {option} …)"

    def options_of(self, ctx: click.Context, name: str) -> set[str]:
        """The option names of the subcommand `name` (none when it cannot be imported)."""
        try:
            command = self.get_command(ctx, name)
        except click.ClickException:
            return set()
        return _option_names(command) if command is not None else set()

    def repeated_option(self, ctx: click.Context, args: list[str]) -> tuple[str, str | None] | None:
        """(the message for a value option of the subcommand given twice (`run … --out a … --out b`: click keeps
        the last one without a word), the chain step it was given to or None), or None. Options that take several
        values (`--set`) may repeat. In `load`'s chain each command's options are checked on their own (two `export
        --out` in one chain are refused by the chain; `load --rgb a --rgb b` and `export --out a --out b` were taken
        silently). A value option followed by an option name instead of its value (`--out --overwrite`) is refused
        too."""
        i = next((n for n, a in enumerate(args) if not a.startswith("-")), None)
        if i is None or args[i] not in COMMANDS:
            return None
        try:
            command = self.get_command(ctx, args[i])
        except click.ClickException:
            return None
        if command is None or (isinstance(command, click.Group) and not command.chain):
            return None
        steps = command.commands if isinstance(command, click.Group) else {}
        n = i + 1
        current: click.Command | None = command
        step: str | None = None
        while current is not None:
            message, n = _repeated_in(current, args, n, set(steps))
            if message is not None:
                return message, step
            step = args[n] if n < len(args) else None
            current = steps.get(step) if step is not None else None
            n += 1
        return None

    def hoist_global_flags(self, ctx: click.Context, args: list[str]) -> list[str]:
        """`depthkit run … -q` as `depthkit -q run …`: -q, -v, -vv, -qv, --quiet, --verbose after the command go first.

        A token that follows `--` stays (one after an option that takes a value, `--out -q`, was refused first:
        see `_repeated_in`).
        """
        i = next((n for n, a in enumerate(args) if not a.startswith("-")), None)
        if i is None or args[i] not in COMMANDS:
            return args
        try:
            takes_value = _value_options(self.get_command(ctx, args[i]))
        except click.ClickException:
            return args
        hoisted, kept, skip = [], args[: i + 1], False
        for n, token in enumerate(args[i + 1:], start=i + 1):
            if token == "--":
                kept += args[n:]
                break
            if skip:
                skip = False
            elif token in takes_value:
                skip = True
            elif _is_global_flag(token):  # -qv too (was "No such option '-q'")
                hoisted.append(token)
                continue
            kept.append(token)
        return hoisted + kept

    def resolve_command(self, ctx: click.Context, args: list[str]):
        if args and args[0] == "help":  # `depthkit help [COMMAND …]` is its --help (was "No such command 'help'")
            if len(args) == 1:
                click.echo(ctx.get_help())
                ctx.exit(0)
            args = [*args[1:], "--help"]
        name = args[0] if args else ""
        if name and name not in COMMANDS and not name.startswith("-"):
            import difflib

            close = difflib.get_close_matches(name, list(COMMANDS), n=1)
            hint = f" Did you mean '{close[0]}'?" if close else ""
            ctx.fail(f"No such command '{name}'.{hint} Commands: {', '.join(COMMANDS)}.")
        if name in COMMANDS and not {"-h", "--help"} & set(args[1:]):
            from depthkit.cli.streams import CWD_GONE
            from depthkit.io.paths import cwd_gone

            if cwd_gone():  # torch's and Open3D's MKL end the process at import without it ("Intel oneMKL FATAL
                from depthkit.cli.errors import CommandError  # ERROR: Cannot load …", exit 2)

                raise CommandError(CWD_GONE, 1)
        return super().resolve_command(ctx, args)


@click.group(cls=LazyGroup, context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, "--version", prog_name="depthkit")
@click.option("-v", "--verbose", count=True, help="More messages on stderr (repeatable).")
@click.option("-q", "--quiet", is_flag=True, help="Only errors on stderr; no progress.")
@click.pass_context
def main(ctx: click.Context, verbose: int, quiet: bool) -> None:
    """depthkit: RGB + sparse depth -> dense metric depth and per-object 3-D meshes.

    Stages (segment, edge, predict, project, triangulate, deform, rasterize) are
    plugins chained by a pipeline file or on the command line.
    """
    level = logging.ERROR if quiet else (logging.WARNING, logging.INFO, logging.DEBUG)[min(verbose, 2)]
    from depthkit.cli.errors import OneLineFormatter

    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(OneLineFormatter("depthkit: %(message)s"))
    logging.basicConfig(level=level, handlers=[handler])
    from depthkit import IGNORED_ENV

    for var, value in IGNORED_ENV.items():
        logging.getLogger("depthkit").warning("%s=%r is not a number of threads (a positive whole number, e.g. 4): "
                                              "ignored, OpenMP uses its default", var, value)
    if verbose == 0:  # library warnings (numpy RuntimeWarning, …) are noise to a user; -v shows them
        import warnings

        warnings.simplefilter("ignore")
    ctx.ensure_object(dict)
    ctx.obj["quiet"] = quiet
    ctx.obj["verbose"] = verbose


if __name__ == "__main__":  # pragma: no cover
    main()
