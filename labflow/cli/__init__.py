"""The ``labflow`` command: a thin layer over the library. Each command parses, calls, prints.

Exit codes: 0 success; 1 ``verify`` found damage; 2 a user error (bad input, unknown record,
schema violation, unusable store), printed as one line on stderr without a traceback.
"""

from labflow.cli import capture, design, handoff, lab, records, remote, report, running, serve  # noqa: F401  (each adds its commands)
from labflow.cli.common import app


def main() -> None:
    """Entry point of the ``labflow`` console script."""
    app()


__all__ = ["app", "main"]
