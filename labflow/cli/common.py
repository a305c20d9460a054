"""What every command shares: the app, its error handling, options, output and running recipes."""

import json
import sys
import warnings
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import Annotated, Any, Optional

import typer
from typer.core import TyperGroup

from labflow import interrupt
from labflow.errors import LabflowError, reason

# click's base exception, or that of the copy of click that newer typer vendors: a base of typer's own
ClickException: type[Exception] = next(c for c in typer.BadParameter.__mro__
                                       if c.__name__ == "ClickException")


def _show_warning(message, category, filename, lineno, file=None, line=None) -> None:
    typer.echo(f"labflow: warning: {message}", err=True)


def _usage_error(e: Any) -> typer.Exit:
    """Print click's usage error (unknown option, missing argument, bad value) as one line.

    ``e`` is a ClickException of whichever click typer uses, a class found at run time (above).
    """
    if type(e).__name__ == "NoArgsIsHelpError":  # a bare group (click >= 8.2): its help, as asked
        raise e
    ctx = getattr(e, "ctx", None)
    hint = f"; see `{ctx.command_path} --help`" if ctx is not None else ""
    message = e.format_message().rstrip(".") + _split_unit(e, ctx)
    typer.echo(f"labflow: error: {message[:1].lower()}{message[1:]}{hint}", err=True)
    return typer.Exit(e.exit_code)


UNITS = ("m", "cm", "mm", "um", "µm", "nm", "pm", "s", "ms", "us", "ns", "rad", "deg")


def _split_unit(e: Any, ctx: Any) -> str:
    """Where the extra argument click refuses is a unit after a number (``--pitch 1 um``): how to write it."""
    extra = getattr(e, "message", "")
    args = ctx.meta.get("labflow.args", []) if ctx is not None else []
    for i, word in enumerate(args[1:], 1):
        if word in UNITS and f"({word})" in extra:
            number = args[i - 1]
            return f": a unit goes with its number, no space between: write {number}{word}"
    return ""


def _teach(command: Any, ctx: Any) -> None:
    """Help that shows flags as flags (not ``<bool>``), a repeatable option's value by its name (not
    ``<list[str]>``), and lists each group's commands after its summary."""
    for param in [*command.params, command.get_help_option(ctx)]:
        if param is None or param.metavar is not None:
            continue
        if getattr(param, "is_flag", False):
            param.metavar = ""
        elif getattr(param, "multiple", False):
            param.metavar = (param.name or "value").strip("_").upper()
    for sub in getattr(command, "commands", {}).values():
        _teach(sub, ctx)
        names = list(getattr(sub, "commands", {}))
        if names and not sub.short_help:
            summary = (sub.help or "").split("\n\n")[0].strip().rstrip(".")
            sub.short_help = f"{summary} (commands: {', '.join(names)})."


class _Group(TyperGroup):
    """Turn labflow's user errors into one line on stderr and their exit code; warnings likewise.

    Usage errors (unknown option, missing argument, a value click refuses) are one line too, with
    exit code 2; a group run without a command still shows its help.
    """

    # typer's base class declares click's Context, which has no public name where typer vendors
    # click; typer.Context is its subclass
    def parse_args(self, ctx: typer.Context, args: list[str]) -> list[str]:  # type: ignore[override]
        ctx.meta["labflow.args"] = list(args)  # shared with every sub-command's context
        _teach(self, ctx)
        try:
            return super().parse_args(ctx, args)
        except ClickException as e:
            raise _usage_error(e) from None

    def invoke(self, ctx: typer.Context) -> Any:  # type: ignore[override]  # as parse_args
        interrupt.command_starts()
        before = len(interrupt.committed_in_this_process())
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
            stored = interrupt.committed_in_this_process()[before:]
            typer.echo(f"labflow: {interrupt.interrupted_message(stored)}", err=True)
            raise typer.Exit(130) from None
        except BrokenPipeError:  # output piped into `head` and the like: stop quietly
            sys.stderr.close()
            raise typer.Exit(0) from None
        except OSError as e:
            where = f"{e.filename}: " if getattr(e, "filename", None) else ""
            typer.echo(f"labflow: error: {where}{reason(e)}", err=True)
            raise typer.Exit(2) from None


app = typer.Typer(cls=_Group, no_args_is_help=True, add_completion=False,
                  context_settings={"help_option_names": ["-h", "--help"]}, help=(
    "labflow: a diffractive-optics lab's designs, fabrication and measurements as one versioned "
    "record. Every command takes --store DIR (default $LABFLOW_STORE, else ./labstore)."))


def _version(value: bool) -> None:
    if value:
        from labflow import __version__

        typer.echo(f"labflow {__version__}")
        raise typer.Exit(0)


@app.callback()
def _main(version: Annotated[bool, typer.Option("--version", is_eager=True, callback=_version,
                                                help="Print labflow's version and exit.")] = False) -> None:
    """The group's own options: ``--version`` acts in its eager callback; the help is the app's."""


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
    "--set", metavar="KEY=VALUE", help="Another recipe parameter: KEY=VALUE (TOML value). Repeatable.")]


def stderr_console():
    from rich.console import Console
    return Console(stderr=True)


@contextmanager
def progress_bar(description: str, quiet: bool = False) -> Iterator[Callable[[str, float], None]]:
    """A transient progress bar on stderr; yields ``update(message, fraction done)``.

    Only on a terminal: where stderr is a file or a pipe, nothing is drawn (a bar there would leave a
    blank line before the one-line error or result), nor with ``quiet`` (``--json``: a program reads
    the output, and its stderr holds errors only).
    """
    if quiet or not sys.stderr.isatty():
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
    from labflow.recipes._runtime.runner import run_recipe

    s = open_store(store)
    with progress_bar(name, quiet=as_json) as progress:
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


