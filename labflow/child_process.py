"""Untrusted files read in a child process, so that a crash or hang of a C library ends only the child.

The parent (:func:`ask_child`) runs the reader module with one JSON request on its stdin and reads one
JSON reply from its stdout: ``{"status": "ok", ...}`` or ``{"status": "error", "message": ...}``. The
child (:func:`serve`) answers every failure with an error reply; if the library it calls aborts
the process or never returns, the parent sees no reply, or ends the child at the time limit, and
reports the file as damaged. Bundles (HDF5) and GDS/OASIS layouts (gdstk) are read this way.
"""

from __future__ import annotations

import json
import signal
import subprocess
import sys
from collections.abc import Callable
from typing import Any

from labflow.errors import InputError, LabflowError


def ask_child(command: list[str], request: dict[str, Any], timeout_s: float, what: str, library: str,
              consequence: str) -> dict[str, Any]:
    """The child's ``ok`` reply to ``request``; an :class:`InputError` for any other outcome.

    ``what`` names the file (``"bundle x.h5"``), ``library`` what may crash on it, ``consequence``
    ends each message (``"the file is damaged; nothing was imported"``).
    """
    try:
        done = subprocess.run(command, input=json.dumps(request), capture_output=True, text=True,
                              errors="replace", check=False, timeout=timeout_s)
    except subprocess.TimeoutExpired:
        raise InputError(f"reading {what} did not finish in {timeout_s:.0f} s ({library} hangs on some "
                         f"damaged files); {consequence}") from None
    try:
        reply = json.loads(done.stdout)
    except ValueError:
        code = done.returncode
        how = f"signal {signal.Signals(-code).name}" if code < 0 else f"exit code {code}"
        raise InputError(f"reading {what} crashed {library} ({how}); {consequence}") from None
    if reply.get("status") != "ok":
        raise InputError(str(reply.get("message")))
    return reply


Request = dict[str, Any]


def serve(work: Callable[[Request], dict[str, Any]], damaged: Callable[[Request, str], str]) -> None:
    """Answer the one request on stdin with ``work(request)`` (the child's side of :func:`ask_child`).

    ``damaged(request, detail)`` words the error reply for an unexpected exception, which reading a
    file from outside can only mean the file's damage. Ctrl-C is the parent's to handle: it ends
    this process.
    """
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    request = json.loads(sys.stdin.read())
    try:
        reply = {"status": "ok", **work(request)}
    except LabflowError as e:
        reply = {"status": "error", "message": str(e)}
    except Exception as e:  # noqa: BLE001 - any failure to read an outside file is its damage
        reply = {"status": "error", "message": damaged(request, " ".join(f"{type(e).__name__}: {e}".split()))}
    print(json.dumps(reply))
