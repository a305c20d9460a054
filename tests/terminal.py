"""A command run with its stderr on a pseudo-terminal, as a user's shell would give it."""

from __future__ import annotations

import os
import pty
import subprocess


def on_a_terminal(argv: list[str], timeout_s: float) -> tuple[int, str, bytes]:
    """Run ``argv`` with stderr on a pseudo-terminal (xterm, 120 columns) and stdout on a pipe.

    Returns the exit code, stdout, and every byte the terminal received.
    """
    master, terminal = pty.openpty()
    child = subprocess.Popen(argv, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=terminal,
                             env={**os.environ, "TERM": "xterm-256color", "COLUMNS": "120"})
    os.close(terminal)
    drawn = b""
    while True:
        try:
            chunk = os.read(master, 65536)
        except OSError:  # the child closed the terminal
            break
        if not chunk:
            break
        drawn += chunk
    os.close(master)
    stdout = child.communicate(timeout=timeout_s)[0].decode()
    return child.returncode, stdout, drawn
