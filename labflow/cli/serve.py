"""``labflow serve``: run the store's server; ``labflow serve token``: its access tokens."""

from typing import Annotated, Optional

import typer

from labflow.cli.common import DEFAULT_STORE, JsonOpt, StoreOpt, app, open_store, print_json
from labflow.errors import InputError

serve_app = typer.Typer(invoke_without_command=True, help=(
    "Serve the store over HTTP: a browser view, and push/pull for other machines (with tokens)."))
token_app = typer.Typer(no_args_is_help=True, help="Access tokens of the store's server.")
serve_app.add_typer(token_app, name="token")
app.add_typer(serve_app, name="serve")


@serve_app.callback()
def serve(ctx: typer.Context, store: StoreOpt = DEFAULT_STORE,
          host: Annotated[str, typer.Option(
              help="Address to listen on (a reverse proxy adds TLS).")] = "127.0.0.1",
          port: Annotated[int, typer.Option(help="TCP port (0: any free one, printed).")] = 8765,
          public_read: Annotated[bool, typer.Option(
              "--public-read", help="Let requests without a token read (never write).")] = False,
          max_push_gib: Annotated[float, typer.Option(help="Largest bundle a push may send, GiB.")] = 4.0,
          ) -> None:
    """Serve the store until Ctrl-C.

    Example: labflow serve --store /data/labstore --port 8765
    """
    if ctx.invoked_subcommand is not None:
        return
    if not 0 <= port < 65536:
        raise InputError(f"--port {port} is not a TCP port (1-65535, or 0 for any free one)")
    if not max_push_gib > 0:
        raise InputError(f"--max-push-gib {max_push_gib} must be positive")
    from labflow.server.app import GiB, Settings, serve_forever

    settings = Settings(open_store(store).root, public_read, int(max_push_gib * GiB))
    access = "anyone may read" if public_read else "a token is needed"

    def announce(url: str) -> None:
        typer.echo(f"serving store {settings.root} at {url} ({access}; Ctrl-C stops it)", err=True)

    serve_forever(settings, host, port, announce)
    typer.echo("server stopped", err=True)


@token_app.command("create")
def token_create(store: StoreOpt = DEFAULT_STORE,
                 read: Annotated[bool, typer.Option("--read", help="A token that may read.")] = False,
                 write: Annotated[bool, typer.Option(
                     "--write", help="A token that may read and push.")] = False,
                 name: Annotated[Optional[str], typer.Option(
                     help="Its name (default read-N / write-N).")] = None,
                 ) -> None:
    """Make a token; its secret is printed once, on stdout (keep it in a file only you can read).

    Example: labflow serve token create --write --name afm-pc > afm-pc.token
    """
    if read == write:
        raise InputError("give exactly one of --read or --write")
    from labflow.server import tokens

    token, secret = tokens.create(open_store(store).root, "write" if write else "read", name)
    typer.echo(f"created {token.access} token {token.name!r}; its secret follows (shown only now)", err=True)
    typer.echo(secret)


@token_app.command("revoke")
def token_revoke(name: Annotated[str, typer.Argument(help="The token's name.")],
                 store: StoreOpt = DEFAULT_STORE) -> None:
    """Remove a token; a running server refuses it from its next request on.

    Example: labflow serve token revoke afm-pc
    """
    from labflow.server import tokens

    gone = tokens.revoke(open_store(store).root, name)
    typer.echo(f"revoked {gone.access} token {gone.name!r}")


@token_app.command("list")
def token_list(store: StoreOpt = DEFAULT_STORE, as_json: JsonOpt = False) -> None:
    """List the tokens: name, access, when made (secrets are not stored, so never shown).

    Example: labflow serve token list --store /data/labstore
    """
    from labflow.server import tokens

    found = tokens.load(open_store(store).root)
    if as_json:
        print_json([{"name": t.name, "access": t.access, "created": t.created} for t in found])
        return
    for t in found:
        typer.echo(f"{t.name}  {t.access}  {t.created[:19]}")
