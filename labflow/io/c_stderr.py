"""What C libraries (LibRaw, libpng) write to file descriptor 2 while a block runs, collected as lines."""

from __future__ import annotations

import os
import sys
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager


@contextmanager
def c_stderr() -> Iterator[list[str]]:
    """Redirect descriptor 2 to a temporary file while the block runs; the yielded list receives its
    non-empty lines (stripped) when the block ends, so a reader's complaints become one message."""
    lines: list[str] = []
    sys.stderr.flush()
    saved = os.dup(2)
    with tempfile.TemporaryFile(mode="w+b") as sink:
        os.dup2(sink.fileno(), 2)
        try:
            yield lines
        finally:
            os.dup2(saved, 2)
            os.close(saved)
            sink.seek(0)
            lines += [ln.strip() for ln in sink.read().decode("utf-8", "replace").splitlines() if ln.strip()]
