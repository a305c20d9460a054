"""How many threads labflow's numerical libraries use: the CPUs this process may use, and no spinning.

torch (and the OpenMP and BLAS libraries under it) start one thread per core of the machine and
let idle threads spin. Beside other work on the same cores those threads compete with it and with
each other, and a recipe takes many times its idle time. :func:`configure` runs when ``labflow`` is
imported, before torch is: it sets ``OMP_NUM_THREADS`` (and the BLAS libraries' equivalents) to
the CPUs this process may use -- its affinity mask, bounded by a cgroup CPU quota -- and
``OMP_WAIT_POLICY=PASSIVE``, so that a waiting thread sleeps instead of spinning.

``LABFLOW_THREADS=N`` sets the count; a count the environment already gives
(``OMP_NUM_THREADS``) is kept; where torch was imported before labflow, nothing is changed.
"""

from __future__ import annotations

import math
import os
import sys
from collections.abc import Mapping, MutableMapping
from pathlib import Path

OVERRIDE = "LABFLOW_THREADS"
CGROUP_CPU_MAX = Path("/sys/fs/cgroup/cpu.max")
# the variables each library reads for its thread count, once, when it is loaded
COUNT_VARIABLES = ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS")


def cgroup_cpu_limit(text: str) -> int | None:
    """The CPUs a cgroup v2 ``cpu.max`` line allows (its quota over its period, rounded up).

    Parameters
    ----------
    text : str
        The file's content, ``"<quota> <period>"`` in microseconds, or ``"max <period>"``.

    Returns
    -------
    int or None
        Whole CPUs (at least 1); ``None`` where there is no quota or the line is not of that form.
    """
    parts = text.split()
    if len(parts) != 2 or parts[0] == "max":
        return None
    try:
        quota, period = int(parts[0]), int(parts[1])
    except ValueError:
        return None
    if quota <= 0 or period <= 0:
        return None
    return max(1, math.ceil(quota / period))


def usable_cpus(cpu_max: Path = CGROUP_CPU_MAX) -> int:
    """The CPUs this process may use: its affinity mask, bounded by its cgroup's CPU quota.

    Parameters
    ----------
    cpu_max : pathlib.Path
        The cgroup v2 ``cpu.max`` file (absent on other systems: no bound).

    Returns
    -------
    int
        At least 1.
    """
    try:
        cpus = len(os.sched_getaffinity(0))
    except (AttributeError, OSError):  # not on Linux
        cpus = os.cpu_count() or 1
    try:
        limit = cgroup_cpu_limit(cpu_max.read_text(encoding="ascii"))
    except (OSError, UnicodeDecodeError):
        limit = None
    return max(1, min(cpus, limit) if limit else cpus)


def thread_count(env: Mapping[str, str], cpus: int) -> tuple[int, str | None]:
    """The thread count to use, and a warning where ``LABFLOW_THREADS`` is not a usable count.

    Parameters
    ----------
    env : Mapping[str, str]
        The environment.
    cpus : int
        The CPUs this process may use (:func:`usable_cpus`).

    Returns
    -------
    count : int
        ``LABFLOW_THREADS`` where it is a whole number >= 1, else ``OMP_NUM_THREADS`` where it is
        one, else ``cpus``.
    warning : str or None
        One line naming the bad value and the count used instead.
    """
    value = env.get(OVERRIDE, "").strip()
    if _is_count(value):
        return int(value), None
    given = env.get("OMP_NUM_THREADS", "").strip()
    count = int(given) if _is_count(given) else cpus
    if not value:
        return count, None
    return count, (f"{OVERRIDE}={value!r} is not a whole number of threads >= 1; using {count} "
                   f"(the CPUs this process may use)")


def _is_count(value: str) -> bool:
    return value.isdigit() and int(value) >= 1


def configure(env: MutableMapping[str, str] = os.environ, cpu_max: Path = CGROUP_CPU_MAX,
              modules: Mapping[str, object] = sys.modules) -> int | None:
    """Set the thread count and a passive wait policy in ``env``, before torch is imported.

    ``LABFLOW_THREADS`` sets every library's count; otherwise a count already in ``env`` is kept
    and the others default to :func:`usable_cpus`. ``OMP_WAIT_POLICY`` defaults to ``PASSIVE``.
    Where torch is already imported (in ``modules``) its threads exist and nothing is changed.

    Returns
    -------
    int or None
        The count set, or ``None`` where torch was imported first.
    """
    if "torch" in modules:
        return None
    count, warning = thread_count(env, usable_cpus(cpu_max))
    if warning:
        sys.stderr.write(f"labflow: warning: {warning}\n")
    forced = _is_count(env.get(OVERRIDE, "").strip())
    for name in COUNT_VARIABLES:
        if forced or not env.get(name):
            env[name] = str(count)
    env.setdefault("OMP_WAIT_POLICY", "PASSIVE")
    return count
