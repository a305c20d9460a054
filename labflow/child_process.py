"""Untrusted files read in a limited child process: a crash, hang or runaway of a C library ends only it.

The parent (:func:`ask_child`) runs the reader module with one JSON request on its stdin and reads one
JSON reply from its stdout: ``{"status": "ok", ...}`` or ``{"status": "error", "message": ...}``. The
child (:func:`serve`) answers every failure with an error reply; if the library it calls aborts
the process or never returns, the parent sees no reply, or ends the child at the time limit, and
reports the file as damaged. Bundles (HDF5) and GDS/OASIS layouts (gdstk) are read this way.

The child is limited by the kernel, not only by its parent: a small wrapper (this module run as
``python -m labflow.child_process``) sets, before it execs the reader,

- ``RLIMIT_AS``, the memory it may map (default :func:`default_memory_limit_bytes`): an allocation
  past it fails (Python's ``MemoryError``, C++'s ``std::bad_alloc``) and is reported as the limit;
- ``RLIMIT_CPU``, the CPU seconds it may use (default: the parent's wall-clock timeout): the kernel
  ends it with ``SIGXCPU`` even when the parent is gone;
- ``RLIMIT_CORE`` 0, so a crash leaves no core file;
- on Linux, the parent-death signal ``SIGKILL`` (``prctl(PR_SET_PDEATHSIG)``), then a check that
  its parent is still the one that started it, so a child whose parent dies (a SIGKILL, a closed
  terminal) dies with it. Other systems have no parent-death signal: there a child whose parent
  died runs on until it finishes, or until its CPU limit ends it if it spins (macOS does not
  enforce ``RLIMIT_AS``; a system without POSIX resource limits runs the reader unwrapped, limited
  only by the parent's timeout).

One BLAS/OpenMP thread is given to the reader, whatever the parent uses (:mod:`labflow.threads`):
the reserved memory of each thread counts against ``RLIMIT_AS``.
"""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
from collections.abc import Callable
from typing import Any

from labflow.errors import InputError, LabflowError
from labflow.machine import available_memory_bytes

GIB = 1 << 30
MIN_MEMORY_LIMIT = 2 * GIB  # an interpreter with numpy and a reader library maps ~1 GiB before reading
PR_SET_PDEATHSIG = 1  # from <linux/prctl.h>
MEMORY_ERROR = "labflow-child: out of memory"  # what serve() writes when even a reply cannot be made


def default_memory_limit_bytes() -> int:
    """A reader child's default ``RLIMIT_AS``: half the available memory, at least 2 GiB.

    Half, so that a hostile file cannot take the memory other work needs; the floor, because the
    limit counts mapped (not only resident) memory and an interpreter maps about 1 GiB at start.
    """
    return max(available_memory_bytes() // 2, MIN_MEMORY_LIMIT)


def memory_budget_bytes() -> int:
    """What this process may still allocate, bytes: the available memory, and, under an
    ``RLIMIT_AS``, that limit less what the process maps now (``VmSize``)."""
    budget = available_memory_bytes()
    try:
        import resource

        soft, _ = resource.getrlimit(resource.RLIMIT_AS)
    except (ImportError, OSError, ValueError):
        return budget
    if soft == resource.RLIM_INFINITY:
        return budget
    mapped = 0
    try:
        with open("/proc/self/status") as f:
            mapped = next(int(s.split()[1]) * 1024 for s in f if s.startswith("VmSize:"))
    except (OSError, StopIteration, ValueError, IndexError):
        pass
    return max(min(budget, soft - mapped), 0)


def _gib(n: float) -> str:
    return f"{n / GIB:.3g} GiB"


def gigabytes(n: float) -> str:
    """``n`` bytes in GB (10^9 B), three significant digits, never an exponent: ``"57.6 GB"``."""
    gb = n / 1e9
    return f"{gb:,.0f} GB" if gb >= 100 else f"{gb:.3g} GB"


def _limited(command: list[str], memory_bytes: int, cpu_s: int) -> list[str]:
    """``command`` run under the wrapper that sets the limits (see :func:`_apply_limits`); as it is
    where the system has no resource limits (not POSIX)."""
    if os.name != "posix":
        return command
    return [sys.executable, "-m", "labflow.child_process", str(os.getpid()), str(memory_bytes), str(cpu_s),
            "--", *command]


def ask_child(command: list[str], request: dict[str, Any], timeout_s: float, what: str, library: str,
              consequence: str, *, memory_bytes: int | None = None, cpu_s: float | None = None
              ) -> dict[str, Any]:
    """The child's ``ok`` reply to ``request``; an :class:`InputError` for any other outcome.

    ``what`` names the file (``"bundle x.h5"``), ``library`` what may crash on it, ``consequence``
    ends each message (``"the file is damaged; nothing was imported"``).

    Parameters
    ----------
    timeout_s
        Wall-clock time the parent waits, s; then it ends the child.
    memory_bytes
        The child's ``RLIMIT_AS``, bytes (default :func:`default_memory_limit_bytes`).
    cpu_s
        The child's ``RLIMIT_CPU``, s (default ``timeout_s``), rounded up to whole seconds; the
        kernel enforces it whatever happens to the parent.

    Raises
    ------
    InputError
        One line: the child's own error, or that it ran out of its memory or CPU limit, timed out,
        or crashed (naming the signal or exit code).
    """
    memory = int(memory_bytes or default_memory_limit_bytes())
    cpu = max(math.ceil(cpu_s if cpu_s is not None else timeout_s), 1)
    usage = _children_cpu_s()
    try:
        done = subprocess.run(_limited(command, memory, cpu), input=json.dumps(request), capture_output=True,
                              text=True, errors="replace", check=False, timeout=timeout_s)
    except subprocess.TimeoutExpired:
        raise InputError(f"reading {what} did not finish in {timeout_s:.0f} s ({library} hangs on some "
                         f"damaged files); {consequence}") from None
    out_of_memory = (f"reading {what} needs more than {_gib(memory)} of memory, the limit of its reader "
                     f"({library}); if the file is sound, read it where more memory is free")
    out_of_cpu = (f"reading {what} took more than {cpu} s of CPU, the limit of its reader ({library}, "
                  f"scaled to the file's size); {consequence}")
    try:
        reply = json.loads(done.stdout)
    except ValueError:
        code = done.returncode
        if code == -signal.SIGXCPU or code == -signal.SIGKILL and _children_cpu_s() - usage >= cpu:
            raise InputError(out_of_cpu) from None
        if any(s in done.stderr for s in ("MemoryError", "std::bad_alloc", MEMORY_ERROR)):
            raise InputError(out_of_memory) from None
        how = f"signal {signal.Signals(-code).name}" if code < 0 else f"exit code {code}"
        raise InputError(f"reading {what} crashed {library} ({how}); {consequence}") from None
    if not isinstance(reply, dict):
        raise InputError(f"reading {what} gave no answer from {library} (exit code {done.returncode}); "
                         f"{consequence}")
    if reply.get("status") == "memory":
        raise InputError(out_of_memory)
    if reply.get("status") != "ok":
        raise InputError(str(reply.get("message")))
    return reply


def _children_cpu_s() -> float:
    """CPU seconds used by this process's ended children so far."""
    try:
        import resource
    except ImportError:
        return 0.0
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


Request = dict[str, Any]


def serve(work: Callable[[Request], dict[str, Any]], damaged: Callable[[Request, str], str]) -> None:
    """Answer the one request on stdin with ``work(request)`` (the child's side of :func:`ask_child`).

    ``damaged(request, detail)`` words the error reply for an unexpected exception, which reading a
    file from outside can only mean the file's damage; a ``MemoryError`` is the memory limit's and
    is answered as such. Ctrl-C is the parent's to handle: it ends this process.
    """
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    request = json.loads(sys.stdin.read())
    try:
        reply = {"status": "ok", **work(request)}
    except MemoryError:
        reply = {"status": "memory"}
    except LabflowError as e:
        reply = {"status": "error", "message": str(e)}
    except Exception as e:  # noqa: BLE001 - any failure to read an outside file is its damage
        reply = {"status": "error", "message": damaged(request, " ".join(f"{type(e).__name__}: {e}".split()))}
    try:
        print(json.dumps(reply))
    except MemoryError:
        os.write(2, MEMORY_ERROR.encode())
        raise


def _apply_limits(parent: int, memory_bytes: int, cpu_s: int) -> None:
    """Limit this process (and what it execs) to ``memory_bytes`` of address space and ``cpu_s``
    CPU seconds, with no core file, and on Linux end it when ``parent`` ends."""
    import resource

    def limit(which: int, soft: int, hard: int) -> None:
        _, cap = resource.getrlimit(which)
        if cap != resource.RLIM_INFINITY:
            soft, hard = min(soft, cap), min(hard, cap)
        try:
            resource.setrlimit(which, (soft, hard))
        except (OSError, ValueError):  # a system that does not support this limit (RLIMIT_AS on macOS)
            if sys.platform.startswith("linux"):
                raise

    limit(resource.RLIMIT_AS, memory_bytes, memory_bytes)
    limit(resource.RLIMIT_CPU, cpu_s, cpu_s + 2)  # SIGXCPU at the soft limit, SIGKILL 2 s later
    limit(resource.RLIMIT_CORE, 0, 0)
    if sys.platform.startswith("linux"):
        import ctypes

        libc = ctypes.CDLL(None, use_errno=True)
        if libc.prctl(PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0) != 0:
            raise OSError(ctypes.get_errno(), "prctl(PR_SET_PDEATHSIG) failed")
    if os.getppid() != parent:  # the parent died before the signal was armed
        os._exit(1)
    os.environ.pop("LABFLOW_THREADS", None)  # a reader needs one thread; each thread's reserved
    for threads in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):  # stack and buffers
        os.environ[threads] = "1"  # count against RLIMIT_AS


if __name__ == "__main__":
    # python -m labflow.child_process PARENT_PID MEMORY_BYTES CPU_S -- COMMAND...
    _parent, _memory, _cpu, _sep, *_command = sys.argv[1:]
    _apply_limits(int(_parent), int(_memory), int(_cpu))
    os.execv(_command[0], _command)
