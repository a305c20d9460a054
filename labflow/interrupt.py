"""Ctrl-C at any moment: what this process stored, and the handler that runs before a command starts.

The store notes every record it commits here (:func:`note_committed`), so that an interrupted
command can say what is kept (:func:`interrupted_message`) without importing the store. Before a
command starts (importing the CLI and building its options take a while) nothing can have been
stored, so an interrupt then exits at once (:func:`guard_start_up`); the CLI hands Ctrl-C back to
Python's usual ``KeyboardInterrupt`` as a command starts (:func:`command_starts`).
"""

from __future__ import annotations

import os
import signal
from collections.abc import Iterable

INTERRUPTED = 130  # 128 + SIGINT, as shells report it

_committed: list[str] = []
_guarded = False


def note_committed(refs: Iterable[str]) -> None:
    """Note records (refs ``kind:name@version``) this process has stored, each once."""
    for ref in refs:
        if ref not in _committed:
            _committed.append(ref)


def committed_in_this_process() -> list[str]:
    """Refs (kind:name@version) of the records this process has stored so far."""
    return list(_committed)


def interrupted_message(stored: list[str]) -> str:
    """What an interrupted command stored: nothing, or the records committed before Ctrl-C."""
    if not stored:
        return "interrupted; nothing was stored"
    return (f"interrupted; {len(stored)} record(s) had been stored before it and are kept: "
            f"{', '.join(stored[:5])}{' ...' if len(stored) > 5 else ''}")


def _exit_at_start_up(signum: int, frame: object) -> None:
    os.write(2, b"labflow: interrupted during start-up; nothing was stored\n")
    os._exit(INTERRUPTED)


def guard_start_up() -> None:
    """Until :func:`command_starts`, Ctrl-C prints one line and exits 130 at once."""
    global _guarded
    signal.signal(signal.SIGINT, _exit_at_start_up)
    _guarded = True


def command_starts() -> None:
    """A command starts: Ctrl-C raises ``KeyboardInterrupt`` again (where :func:`guard_start_up` ran)."""
    global _guarded
    if _guarded:
        signal.signal(signal.SIGINT, signal.default_int_handler)
        _guarded = False
