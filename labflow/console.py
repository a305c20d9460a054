"""The ``labflow`` console script: Ctrl-C at any moment ends it with one line and exit code 130.

The start-up handler goes in first (importing the CLI takes a while); then
:func:`labflow.cli.__main__.main` runs the command.
"""

from __future__ import annotations

from labflow import interrupt

INTERRUPTED = interrupt.INTERRUPTED


def main() -> None:
    """Entry point of the ``labflow`` command."""
    interrupt.guard_start_up()
    from labflow.cli.__main__ import main as run_cli  # imports the CLI, under the start-up handler

    run_cli()
