"""``python -m labflow.cli``, and the body of the ``labflow`` console script (:func:`labflow.console.main`).

Before a command starts nothing can have been stored, so an interrupt then exits at once
(:func:`labflow.interrupt.guard_start_up`). While the command runs, Python's usual
KeyboardInterrupt lets every writer discard its temporary file, and the CLI reports what had
been stored. After it finished, an interrupt is ignored: the exit runs its course.
"""

from __future__ import annotations

import os
import signal

from labflow import interrupt


def main() -> None:
    """Run the ``labflow`` command line."""
    interrupt.guard_start_up()
    from labflow.cli import app  # the CLI's group restores Python's handler when a command starts

    try:
        try:
            app()
        finally:  # the command has finished (its results are complete): let the exit run its course
            signal.signal(signal.SIGINT, signal.SIG_IGN)
    except KeyboardInterrupt:  # Ctrl-C as the command ended, before the line above took effect
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        stored = interrupt.committed_in_this_process()
        os.write(2, f"labflow: {interrupt.interrupted_message(stored)}\n".encode())
        raise SystemExit(interrupt.INTERRUPTED) from None


if __name__ == "__main__":
    main()
