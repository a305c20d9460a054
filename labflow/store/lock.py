"""The store's writer lock: one committer at a time, others wait a bounded time, then fail clearly.

It is an ``fcntl.flock`` on a file in the store folder, so the kernel releases it when a writer dies,
even by SIGKILL; there is nothing stale to clean. flock does not work reliably on every network file
system; keep a store on a local disk.
"""

from __future__ import annotations

import fcntl
import os
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from labflow.errors import StoreError

DEFAULT_TIMEOUT_S = float(os.environ.get("LABFLOW_LOCK_TIMEOUT", "60"))


@contextmanager
def writer_lock(path: Path, timeout_s: float = DEFAULT_TIMEOUT_S) -> Iterator[None]:
    """Hold the exclusive writer lock at ``path``, waiting at most ``timeout_s`` seconds for it.

    Raises
    ------
    StoreError
        When another writer keeps the lock for longer than the timeout.
    """
    fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
    try:
        deadline = time.monotonic() + timeout_s
        delay = 0.005
        while True:
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
                break
            except BlockingIOError:
                if time.monotonic() >= deadline:
                    holder = os.pread(fd, 200, 0).decode(errors="replace").strip() or "unknown"
                    raise StoreError(
                        f"store {path.parent} is locked by another writer ({holder}) for more than "
                        f"{timeout_s:g} s; wait for it to finish, or raise LABFLOW_LOCK_TIMEOUT") from None
                time.sleep(delay)
                delay = min(delay * 2, 0.1)
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"pid {os.getpid()} on {os.uname().nodename}".encode(), 0)
        try:
            yield
        finally:
            os.ftruncate(fd, 0)
            fcntl.flock(fd, fcntl.LOCK_UN)
    finally:
        os.close(fd)
