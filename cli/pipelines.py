"""`depthkit pipelines list` and `depthkit pipelines show NAME`: the shipped pipelines (package data)."""
from __future__ import annotations

import click

from depthkit.cli.errors import CommandError, reports_errors
from depthkit.cli.plugins import ShowByName


def shipped_exists(name: str) -> bool:
    """Whether `name` is a shipped pipeline or training config."""
    from depthkit.shipped import catalogue

    return any(e["name"] == name.removesuffix(".yaml") for e in catalogue())


@click.group("pipelines", cls=ShowByName, invoke_without_command=True, entry_exists=shipped_exists)
@click.pass_context
def pipelines_group(ctx: click.Context) -> None:
    """The pipelines shipped with depthkit; use a name wherever a pipeline file goes (depthkit run nyu ...).

    `depthkit pipelines` lists them; `depthkit pipelines NAME` prints one.
    """
    if ctx.invoked_subcommand is None:
        ctx.invoke(list_command)


@pipelines_group.command("list")
@click.option("--all", "show_all", is_flag=True, help="Also list the shipped training configs.")
@reports_errors
def list_command(show_all: bool) -> None:
    """List the shipped pipelines: name, kind, what it is."""
    from depthkit.shipped import catalogue

    entries = [e for e in catalogue() if show_all or e["kind"] == "pipeline"]
    width = max((len(e["name"]) for e in entries), default=4)
    for e in entries:
        kind = "" if e["kind"] == "pipeline" else " [training config: depthkit train]"
        click.echo(f"{e['name']:<{width}}  {e['summary']}{kind}")


@pipelines_group.command("show")
@click.argument("name")
@click.pass_context
@reports_errors
def show_command(ctx: click.Context, name: str) -> None:
    """Print a shipped pipeline's file (its path on stderr, unless -q)."""
    from depthkit.shipped import catalogue

    found = {e["name"]: e["path"] for e in catalogue()}
    path = found.get(name[:-5] if name.endswith(".yaml") else name)
    if path is None:
        import os

        shipped = f"shipped: {', '.join(found)}"
        # room.yml, ROOM, samples/room.json, rom: the shipped name it stands for was not said
        stem = os.path.basename(name.rstrip("/" + (os.altsep or "")))
        for suffix in (".yaml", ".yml", ".json"):
            if stem.lower().endswith(suffix):
                stem = stem[: -len(suffix)]
        import difflib

        near = [n for n in found if n == stem.lower()] or difflib.get_close_matches(stem.lower(), list(found), 1, 0.75)
        if near and not os.path.lexists(name):
            mean = f"did you mean '{near[0]}' (`depthkit pipelines show {near[0]}`)? {shipped}"
            if stem != name:
                raise CommandError(f"'{name}' is a path (no file there), not a shipped pipeline name; {mean}", 2)
            raise CommandError(f"unknown shipped pipeline '{name}'; {mean}", 2)
        # a path was "unknown shipped pipeline", as if no file were there: say what show takes, what reads a file
        if os.sep in name or (os.altsep and os.altsep in name) or os.path.lexists(name) \
                or name.lower().endswith((".yml", ".json")):
            there = "a file" if os.path.isfile(name) else ("a folder" if os.path.isdir(name) else "no file there")
            raise CommandError(f"'{name}' is a path ({there}), not a shipped pipeline name; `pipelines show` prints "
                               f"a shipped one ({shipped}); for a pipeline file use `depthkit validate FILE` or "
                               "`depthkit run FILE`", 2)
        raise CommandError(f"unknown shipped pipeline '{name}'; {shipped}", 2)
    root = ctx.find_root().obj or {}
    if not root.get("quiet"):  # -q: only errors on stderr (the path was printed all the same)
        click.echo(str(path), err=True)
    click.echo(path.read_text(encoding="utf-8"), nl=False)
