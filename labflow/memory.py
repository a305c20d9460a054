"""Peak resident memory of one stretch of work (a recipe run), not of the process's whole life.

On Linux the kernel keeps each process's resident high-water mark (``VmHWM`` in
``/proc/self/status``) and resets it to the current resident size when ``5`` is written to
``/proc/self/clear_refs`` (Linux 4.0+). :class:`PeakMemory` resets it at the start and reads it
at the end: the peak is exact (the kernel updates it on every page fault, so no short spike is
missed, and no sampling thread or allocation tracing slows the work) and counts every allocation
the same way: numpy, torch, HDF5, OpenCV and Python objects alike.

Limits: the peak includes what the process already held at the start (the interpreter, imported
libraries, memory freed earlier but kept by the allocator), so it is the run's peak resident size,
and ``start_bytes`` says how much of it was there before; the mark is per process, so two runs in
threads of one process share it, and the reset is seen by every other reader of the mark
(``VmHWM``, and ``ru_maxrss`` of :func:`resource.getrusage`, which then no longer gives the
process's lifetime peak). Where the reset is not possible (not Linux, or ``/proc`` not writable) the peak is
the process's lifetime maximum (``ru_maxrss``) and :attr:`scope` says ``"process"``.
"""

from __future__ import annotations

import re
import resource
import sys
from pathlib import Path
from types import TracebackType

_STATUS = Path("/proc/self/status")
_CLEAR_REFS = Path("/proc/self/clear_refs")


def _status_bytes(field: str) -> int | None:
    try:
        m = re.search(rf"^{field}:\s+(\d+) kB", _STATUS.read_text(), re.MULTILINE)
    except OSError:
        return None
    return int(m.group(1)) * 1024 if m else None


def _lifetime_peak_bytes() -> int:
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return int(peak) if sys.platform == "darwin" else int(peak) * 1024  # bytes on macOS, kB on Linux


class PeakMemory:
    """Measure the peak resident memory of a ``with`` block, bytes.

    Attributes
    ----------
    scope : str
        ``"run"`` where the kernel's high-water mark was reset at the start, ``"process"`` where
        it could not be and :attr:`peak_bytes` is the process's lifetime peak.
    start_bytes : int or None
        Resident size at the start, bytes (``None`` where ``/proc`` is absent).
    peak_bytes : int
        Peak resident size during the block (see :attr:`scope`), bytes; set on leaving it.
    """

    def __init__(self) -> None:
        self.scope = "process"
        self.start_bytes: int | None = None
        self.peak_bytes = 0

    def __enter__(self) -> PeakMemory:
        try:
            _CLEAR_REFS.write_text("5")
            self.scope = "run"
        except OSError:
            self.scope = "process"
        self.start_bytes = _status_bytes("VmRSS")
        return self

    def stop(self) -> int:
        """Read the peak now (also done on leaving the block); returns it, bytes."""
        hwm = _status_bytes("VmHWM") if self.scope == "run" else None
        self.peak_bytes = hwm if hwm is not None else _lifetime_peak_bytes()
        if hwm is None:
            self.scope = "process"
        return self.peak_bytes

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.stop()
