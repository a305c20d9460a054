"""``labflow remote``, ``labflow push`` and ``labflow pull``: records between stores through a server."""

import contextlib
from collections.abc import Callable
from pathlib import Path
from typing import Annotated, ContextManager, Optional

import typer

from labflow.cli.common import DEFAULT_STORE, JsonOpt, StoreOpt, app, open_store, print_json, progress_bar

remote_app = typer.Typer(no_args_is_help=True, help="The servers this store pushes to and pulls from.")
app.add_typer(remote_app, name="remote")
Refs = Annotated[list[str], typer.Argument(help="Records (id or kind:name@version); ancestors go too.")]


@remote_app.command("add")
def remote_add(name: Annotated[str, typer.Argument(help="What to call it.")],
               url: Annotated[str, typer.Argument(help="The server's address, e.g. http://labserver:8765.")],
               token_file: Annotated[Optional[Path], typer.Option(
                   help="File holding the token (from `labflow serve token create`).")] = None,
               store: StoreOpt = DEFAULT_STORE) -> None:
    """Name a server (its token stays in its file; only the file's path is kept).

    Example: labflow remote add lab http://labserver:8765 --token-file ~/.labflow/lab.token
    """
    from labflow.server import remotes

    r = remotes.add(open_store(store).root, name, url, token_file)
    typer.echo(f"added remote {r.name} at {r.url}")


@remote_app.command("remove")
def remote_remove(name: Annotated[str, typer.Argument(help="The remote's name.")],
                  store: StoreOpt = DEFAULT_STORE) -> None:
    """Forget a remote (its token file is left as it is).

    Example: labflow remote remove lab
    """
    from labflow.server import remotes

    remotes.remove(open_store(store).root, name)
    typer.echo(f"removed remote {name}")


@remote_app.command("list")
def remote_list(store: StoreOpt = DEFAULT_STORE, as_json: JsonOpt = False) -> None:
    """List the remotes: name, URL and the file of each one's token.

    Example: labflow remote list --store ./labstore
    """
    from labflow.server import remotes

    found = remotes.load(open_store(store).root)
    if as_json:
        print_json([r.__dict__ for r in found.values()])
        return
    for r in found.values():
        typer.echo(f"{r.name}  {r.url}  token {r.token_file or 'none'}")


@remote_app.command("check")
def remote_check(name: Annotated[Optional[str], typer.Argument(
                     help="The remote (default: the only one).")] = None,
                 wait: Annotated[float, typer.Option(
                     help="Seconds to wait for a server that is not up yet.")] = 0.0,
                 store: StoreOpt = DEFAULT_STORE) -> None:
    """Ask a remote's server what this remote's token may do (exit 2 when it cannot be reached or refuses).

    Example: labflow remote check lab --wait 30
    """
    from labflow.server import remotes

    r = remotes.pick(open_store(store).root, name)
    access = remotes.check(r, wait)
    typer.echo(f"remote {r.name} at {r.url}: this token may {access or 'read (public, no token)'}")


def _bar(verb: str, as_json: bool) -> ContextManager[Callable[[str, float], None]]:
    """A per-record progress bar on a terminal's stderr; none off a terminal, nor with --json."""
    return contextlib.nullcontext(lambda message, fraction: None) if as_json else progress_bar(verb)


def _report(verb: str, moved, as_json: bool) -> None:
    if as_json:
        print_json({"records": moved.wanted, "sent": moved.sent, "imported": moved.imported})
    else:
        had = "" if len(moved.sent) == len(moved.wanted) else " (the other side had the rest)"
        typer.echo(f"{verb} {len(moved.sent)} of {len(moved.wanted)} record(s){had}; "
                   f"{len(moved.imported)} imported")


@app.command()
def push(refs: Refs,
         to: Annotated[Optional[str], typer.Option("--to", help="Remote (default: the only one).")] = None,
         store: StoreOpt = DEFAULT_STORE, as_json: JsonOpt = False) -> None:
    """Send records and their ancestors to a remote; only what it lacks travels.

    Example: labflow push afm_scan:wedge-01@latest --to lab
    """
    from labflow.server import remotes

    s = open_store(store)
    with _bar("push", as_json) as progress:
        moved = remotes.push(s, remotes.pick(s.root, to), refs, progress)
    _report("sent", moved, as_json)


@app.command()
def pull(refs: Refs,
         from_: Annotated[Optional[str], typer.Option(
             "--from", help="Remote (default: the only one).")] = None,
         store: StoreOpt = DEFAULT_STORE, as_json: JsonOpt = False) -> None:
    """Fetch records and their ancestors from a remote; only what this store lacks travels.

    Example: labflow pull layout:cat-hologram@latest --from lab
    """
    from labflow.server import remotes

    s = open_store(store)
    with _bar("pull", as_json) as progress:
        moved = remotes.pull(s, remotes.pick(s.root, from_), refs, progress)
    _report("received", moved, as_json)
