"""`depthkit plugins list [PATTERN]` and `depthkit plugins show NAME`."""
from __future__ import annotations

from collections.abc import Callable
from typing import Any

import click

from depthkit.cli.errors import CommandError, reports_errors


class ShowByName(click.Group):
    """A group whose bare call lists (`depthkit plugins`) and whose `NAME` in place of a subcommand shows that
    entry (`depthkit plugins linear` = `depthkit plugins show linear`)."""

    def __init__(self, *args: Any, entry_exists: Callable[[str], bool] | None = None, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.entry_exists = entry_exists

    def resolve_command(self, ctx: click.Context, args: list[str]):
        listing = self.commands.get("list")
        if args and is_wildcard(args[0]) and listing is not None \
                and any(isinstance(p, click.Argument) for p in listing.params):
            return "list", listing, args  # `plugins 'deform.*'` showed "unknown deform plugin '*'"
        if args and args[0] not in self.commands and not args[0].startswith("-"):
            self.refuse_misspelled(ctx, args[0])
            if len(args) > 1 and not args[1].startswith("-") and not (self.entry_exists and self.entry_exists(args[0])):
                # `pipelines copy nyu` said "Got unexpected extra argument (nyu)", naming neither 'copy' nor the cause
                ctx.fail(f"No such command '{args[0]}'. Commands: {', '.join(self.commands)}, or a name to show it")
            return "show", self.commands["show"], args
        return super().resolve_command(ctx, args)

    def refuse_misspelled(self, ctx: click.Context, name: str) -> None:
        """A one-line usage error for a subcommand a letter off (`plugins lst`, `pipelines shw room`, which showed
        'lst' or said "Got unexpected extra argument (room)") when no entry is called `name`."""
        import difflib

        close = difflib.get_close_matches(name, list(self.commands), n=1, cutoff=0.6)
        if close and not (self.entry_exists is not None and self.entry_exists(name)):
            ctx.fail(f"No such command '{name}'. Did you mean '{close[0]}'? Commands: {', '.join(self.commands)}, or "
                     f"a name to show it")


def is_wildcard(text: str) -> bool:
    """Whether `text` is a shell wildcard (holds *, ? or [) rather than one name."""
    return any(ch in text for ch in "*?[")


def plugin_exists(name: str) -> bool:
    """Whether `name` (stage.name or a plugin's name) is an installed plugin."""
    from depthkit.registry import list_plugins

    return any(name in (p.name, f"{p.stage}.{p.name}") for p in list_plugins())


@click.group("plugins", cls=ShowByName, invoke_without_command=True, entry_exists=plugin_exists)
@click.pass_context
def plugins_group(ctx: click.Context) -> None:
    """Installed stage plugins (built-in and third-party, via the `depthkit.plugins` entry points).

    `depthkit plugins` lists them; `depthkit plugins NAME` shows one.
    """
    if ctx.invoked_subcommand is None:
        ctx.invoke(list_command)


@plugins_group.command("list")
@click.argument("pattern", required=False)
@reports_errors
def list_command(pattern: str | None) -> None:
    """List plugins as stage.name; PATTERN is a wildcard such as 'deform.*' or '*linear*'."""
    from depthkit.registry import FAILED, STAGES, list_plugins

    if pattern is not None and not pattern.strip():  # listed nothing, exit 0
        raise CommandError(f"PATTERN {pattern!r} is empty: give a wildcard such as 'deform.*', or none to list every "
                           "plugin", 2)
    found = list_plugins(pattern)
    if not found and pattern in STAGES:  # `plugins list predict` said "no plugin matches 'predict'": its plugins
        found = list_plugins(f"{pattern}.*")
    if not found and pattern:
        raise CommandError(f"no plugin matches '{pattern}' (try 'depthkit plugins list' for all)", 1)
    width = max((len(p.qualified_name()) for p in found), default=10)
    for cls in found:
        click.echo(f"{cls.qualified_name():<{width}}  {_summary(cls)}")
    for key, reason in sorted(FAILED.items()):
        click.echo(f"failed to import {key}: {reason}", err=True)


def _summary(cls: Any) -> str:
    """`cls.summary()` on one line; a third-party override that raises or gives no text is shown as such, and the
    listing goes on (it was an internal error that cut the list short)."""
    from depthkit.errors import DepthkitError
    from depthkit.plugin import plugin_code

    try:
        with plugin_code(cls, "summary"):
            text = cls.summary()
    except DepthkitError as err:
        return f"({err})"
    return " ".join(text.split()) if isinstance(text, str) else f"(summary() returned {type(text).__name__})"


def find_plugin(name: str):
    """Resolve `stage.name` or a bare `name` (must be unique across stages)."""
    from depthkit.registry import STAGES, get, list_plugins

    if is_wildcard(name):  # was "unknown predict plugin '*'"
        raise CommandError(f"'{name}' is a wildcard, and show shows one plugin: list the plugins it matches with "
                           f"`depthkit plugins list '{name}'`", 2)
    if "." in name:
        stage, plugin = name.split(".", 1)
        if stage in STAGES:
            return get(stage, plugin)
    if name in STAGES:  # was "unknown plugin 'predict'" and every plugin of every stage
        of_stage = [p.qualified_name() for p in list_plugins() if p.qualified_name().startswith(name + ".")]
        example = of_stage[0] if of_stage else f"{name}.NAME"
        raise CommandError(f"'{name}' is a stage, not a plugin; its plugins: {', '.join(of_stage) or 'none'}; show "
                           f"one with `depthkit plugins show {example}`", 2)
    matches = [p for p in list_plugins() if p.name == name]
    if len(matches) == 1:
        return matches[0]
    if len(matches) > 1:
        raise CommandError(f"'{name}' is ambiguous: {', '.join(p.qualified_name() for p in matches)}; give stage.name",
                           2)
    import difflib

    names = [p.qualified_name() for p in list_plugins()]
    close = difflib.get_close_matches(name, names + [n.split('.', 1)[1] for n in names], n=1, cutoff=0.5)
    hint = f"; did you mean '{close[0]}'?" if close else ""
    from depthkit.registry import failed_note

    shown = name if len(name) <= 60 else name[:59] + "…"
    raise CommandError(f"unknown plugin '{shown}'; installed: {', '.join(names)}{hint}{failed_note()}", 2)


@plugins_group.command("show")
@click.argument("name")
@reports_errors
def show_command(name: str) -> None:
    """Show one plugin (NAME as stage.name, or a unique name): docs, fields, parameters."""
    from depthkit.plugin import docstring

    cls = find_plugin(name)
    click.echo(f"{cls.qualified_name()}  ({cls.__module__}.{cls.__name__})")
    doc = docstring(cls)
    if doc:
        click.echo("")
        click.echo(doc)
    click.echo("")
    click.echo(f"requires: {', '.join(cls.requires) or '-'}")
    click.echo(f"provides: {', '.join(cls.provides) or '-'}")
    uses = _uses(cls)
    if uses:
        click.echo(f"uses when an earlier stage provides it: {', '.join(uses)}")
    click.echo("parameters:" if cls.params else "parameters: none")
    for p in cls.params:
        extra = []
        if p.choices is not None:
            extra.append("one of " + "|".join(map(str, p.choices)))
        if p.minimum is not None:
            extra.append(f"≥ {p.minimum}")
        if p.maximum is not None:
            extra.append(f"≤ {p.maximum}")
        more = f" ({'; '.join(extra)})" if extra else ""
        click.echo(f"  {p.name} ({p.type_name}, default {p.default!r}): {p.doc}{more}")


def _uses(cls: Any) -> list[str]:
    """The fields `cls` reads, with its default parameters, beyond `requires` (`Plugin.reads`): what a stage placed
    before it must provide for it to see them."""
    try:
        reads = cls.reads(cls.validate_params({}), frozenset())
    except Exception:  # noqa: BLE001 - a third-party plugin's reads: the listing shows what it can
        return list(getattr(cls, "uses", ()))
    return [f for f in reads if f not in cls.requires]
