"""What every command shares: the app, its error handling, options, output and running recipes."""

from __future__ import annotations

import json
import signal
import sys
import warnings
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import Annotated, Any, Optional

import typer
from typer.core import TyperGroup

from labflow import console
from labflow.errors import LabflowError, reason

# click's exceptions, or those of the copy of click that newer typer vendors
_click_errors = sys.modules[typer.BadParameter.__module__]
ClickException = _click_errors.ClickException
_NoArgsIsHelp = getattr(_click_errors, "NoArgsIsHelpError", ())


def _show_warning(message, category, filename, lineno, file=None, line=None) -> None:
    typer.echo(f"labflow: warning: {message}", err=True)


def _usage_error(e: Any) -> typer.Exit:
    """Print click's usage error (unknown option, missing argument, bad value) as one line.

    ``e`` is a ClickException of whichever click typer uses, a class found at run time (above).
    """
    if isinstance(e, _NoArgsIsHelp):  # a bare group: its help, as asked
        raise e
    ctx = getattr(e, "ctx", None)
    hint = f"; see `{ctx.command_path} --help`" if ctx is not None else ""
    message = e.format_message().rstrip(".")
    typer.echo(f"labflow: error: {message[:1].lower()}{message[1:]}{hint}", err=True)
    return typer.Exit(e.exit_code)


class _Group(TyperGroup):
    """Turn labflow's user errors into one line on stderr and their exit code; warnings likewise.

    Usage errors (unknown option, missing argument, a value click refuses) are one line too, with
    exit code 2; a group run without a command still shows its help.
    """

    # typer's base class declares click's Context, which has no public name where typer vendors
    # click; typer.Context is its subclass
    def parse_args(self, ctx: typer.Context, args: list[str]) -> list[str]:  # type: ignore[override]
        try:
            return super().parse_args(ctx, args)
        except ClickException as e:
            raise _usage_error(e) from None

    def invoke(self, ctx: typer.Context) -> Any:  # type: ignore[override]  # as parse_args
        if signal.getsignal(signal.SIGINT) is console.at_start_up:  # the command starts now
            signal.signal(signal.SIGINT, signal.default_int_handler)
        before = len(_stored())
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("default")
                # a file left open (by an import that Ctrl-C cut short, say) is no news for the user
                warnings.simplefilter("ignore", ResourceWarning)
                warnings.showwarning = _show_warning
                return super().invoke(ctx)
        except LabflowError as e:
            typer.echo(f"labflow: error: {e}", err=True)
            raise typer.Exit(e.exit_code) from None
        except ClickException as e:
            raise _usage_error(e) from None
        except KeyboardInterrupt:
            typer.echo(f"labflow: {_interrupted_message(_stored()[before:])}", err=True)
            raise typer.Exit(130) from None
        except BrokenPipeError:  # output piped into `head` and the like: stop quietly
            sys.stderr.close()
            raise typer.Exit(0) from None
        except OSError as e:
            where = f"{e.filename}: " if getattr(e, "filename", None) else ""
            typer.echo(f"labflow: error: {where}{reason(e)}", err=True)
            raise typer.Exit(2) from None


def _stored() -> list[str]:
    """Refs of the records this process stored (none where the store was never imported)."""
    store = sys.modules.get("labflow.store.store")
    return store.committed_in_this_process() if store else []


def _interrupted_message(stored: list[str]) -> str:
    """What an interrupted command stored: nothing, or the records committed before Ctrl-C."""
    if not stored:
        return "interrupted; nothing was stored"
    return (f"interrupted; {len(stored)} record(s) had been stored before it and are kept: "
            f"{', '.join(stored[:5])}{' ...' if len(stored) > 5 else ''}")


app = typer.Typer(cls=_Group, no_args_is_help=True, add_completion=False, help=(
    "labflow: a diffractive-optics lab's designs, fabrication and measurements as one versioned "
    "record. Every command takes --store DIR (default $LABFLOW_STORE, else ./labstore)."))
StoreOpt = Annotated[Path, typer.Option("--store", envvar="LABFLOW_STORE", show_envvar=True,
                                        help="Store folder.")]
JsonOpt = Annotated[bool, typer.Option("--json", help="Print machine-readable JSON.")]
DEFAULT_STORE = Path("labstore")


def open_store(path: Path):
    from labflow.store import Store
    return Store.open(path)


def record_summary(rec) -> dict[str, Any]:
    return {"id": rec.id, "ref": rec.ref, "kind": rec.kind, "name": rec.name,
            "version": rec.version, "created": rec.created, "parents": list(rec.parents)}


def print_json(data: Any) -> None:
    typer.echo(json.dumps(data, indent=2, default=str))


SetOpt = Annotated[Optional[list[str]], typer.Option(
    "--set", help="Another recipe parameter: KEY=VALUE (TOML value). Repeatable.")]


def stderr_console():
    from rich.console import Console
    return Console(stderr=True)


@contextmanager
def progress_bar(description: str) -> Iterator[Callable[[str, float], None]]:
    """A transient progress bar on stderr; yields ``update(message, fraction done)``.

    Only on a terminal: where stderr is a file or a pipe, nothing is drawn (a bar there would leave a
    blank line before the one-line error or result).
    """
    if not sys.stderr.isatty():
        yield lambda message, fraction: None
        return
    from rich.progress import Progress

    with Progress(transient=True, console=stderr_console()) as bar:
        task = bar.add_task(description, total=1.0)
        yield lambda message, fraction: bar.update(task, completed=fraction,
                                                   description=f"{description}: {message}")


def run_and_print(store: Path, name: str, *layers: dict[str, Any], as_json: bool,
                  describe: Callable[[Any], str] | None = None, files: Sequence[Any] = ()):
    """Run a recipe with progress on stderr, then print its run record and outputs; return the result.

    Every recipe command prints the same JSON, ``{"run": ..., "outputs": [...]}``; ``describe(record)``
    adds a few words (with units) after each output in the text form. ``files``
    (:class:`labflow.outputs.OutputFile`) are written with the run, or not at all.
    """
    from labflow.recipes.runner import run_recipe

    s = open_store(store)
    with progress_bar(name) as progress:
        result = run_recipe(s, name, *layers, progress=progress, files=files)
    if as_json:
        print_json({"run": record_summary(result.run),
                    "outputs": [record_summary(r) for r in result.outputs]})
        return result
    from labflow.records import Run

    typer.echo(f"{result.run.ref}  {result.run.short_id}  "
               f"{Run.from_record(result.run).wall_time_s:.2f} s")
    for rec in result.outputs:
        typer.echo(f"  -> {rec.ref}  {rec.short_id}" + (f"  {describe(rec)}" if describe else ""))
    return result


