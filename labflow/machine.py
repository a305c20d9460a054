"""Facts of this machine that checks before work need: the memory it can give now, live processes."""

from __future__ import annotations

import os


def available_memory_bytes() -> int:
    """Memory this machine can give a new computation now, bytes.

    ``MemAvailable`` of ``/proc/meminfo`` (free memory plus caches the kernel can drop) where the
    platform has it, else the physical memory (``sysconf``), the best bound the standard library offers.
    """
    try:
        with open("/proc/meminfo", encoding="ascii") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    return os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")


def pid_alive(pid: int) -> bool:
    """Whether process ``pid`` exists on this machine (one of another user's counts as alive)."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True
