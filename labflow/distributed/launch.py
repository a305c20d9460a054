"""Start P ranks on this machine and supervise them; or join the group ``torchrun`` started.

:func:`run_ranks` spawns the ranks (one process each), joins them into a process group (Gloo on
CPUs, NCCL on CUDA devices, one device per rank), runs a function in each and returns what each
returned. A rank that fails or dies ends every rank: the others fail in their next collective (the
peer's connection closes) or when the group's timeout passes, each says so in one line, and
:func:`run_ranks` raises one :class:`RanksFailed` line naming the first rank that failed and why.
"""

from __future__ import annotations

import os
import queue
import sys
import tempfile
import time
from collections.abc import Callable
from datetime import timedelta
from pathlib import Path
from typing import Any

import torch
import torch.distributed as dist
import torch.multiprocessing as mp

from labflow.errors import LabflowError


class RanksFailed(LabflowError):
    """A rank of a sharded run failed or died, so every rank stopped.

    ``user_error``: ``(message, exit code)`` of the first rank (lowest number) that stopped at a
    :class:`LabflowError` (the user's mistake, which every rank may meet alike), else ``None``.
    """

    def __init__(self, message: str, user_error: tuple[str, int] | None = None) -> None:
        super().__init__(message)
        self.user_error = user_error


def one_line(error: BaseException, limit: int = 300) -> str:
    """``Type: first line of the message``, at most ``limit`` characters."""
    text = str(error).strip().splitlines()
    line = f"{type(error).__name__}: {text[0] if text else ''}".strip()
    return line if len(line) <= limit else line[:limit - 3] + "..."


def default_backend() -> str:
    """``"nccl"`` where CUDA devices are present, else ``"gloo"``."""
    return "nccl" if torch.cuda.is_available() else "gloo"


def join_group(rank: int, world: int, init_method: str, backend: str, timeout_s: float) -> None:
    """Join (or, for rank 0, create) the default process group; NCCL ranks take CUDA device ``rank``."""
    if backend == "nccl":
        torch.cuda.set_device(rank % torch.cuda.device_count())
    dist.init_process_group(backend, init_method=init_method, rank=rank, world_size=world,
                            timeout=timedelta(seconds=timeout_s))


def join_torchrun_group(timeout_s: float = 300.0) -> tuple[int, int]:
    """Join the group a ``torchrun`` launch describes in its environment; returns ``(rank, world)``."""
    rank, world = int(os.environ["RANK"]), int(os.environ["WORLD_SIZE"])
    backend = default_backend()
    if backend == "nccl":
        torch.cuda.set_device(int(os.environ.get("LOCAL_RANK", rank)) % torch.cuda.device_count())
    dist.init_process_group(backend, timeout=timedelta(seconds=timeout_s))
    return rank, world


def _rank_main(rank: int, world: int, fn: Callable[..., Any], args: tuple, init_method: str, backend: str,
               timeout_s: float, threads: int, results: Any, quiet: bool = False) -> None:
    torch.set_num_threads(threads)
    try:
        join_group(rank, world, init_method, backend, timeout_s)
        value = fn(rank, world, *args)
        results.put((rank, True, value))
    except BaseException as exc:  # every failure of a rank, a peer's death included, is one line
        line = one_line(exc)
        if not quiet:
            print(f"labflow: rank {rank} of {world} stopped: {line}", file=sys.stderr, flush=True)
        user = (str(exc), exc.exit_code) if isinstance(exc, LabflowError) else None
        results.put((rank, False, (line, user)))
        results.close()
        results.join_thread()
        os._exit(2)  # no teardown: a group whose peer died may hang in its destructor
    if dist.is_initialized():
        dist.destroy_process_group()


def run_ranks(fn: Callable[..., Any], world: int, *args: Any, backend: str | None = None,
              timeout_s: float = 60.0, threads: int = 1, start_method: str = "spawn",
              quiet: bool = False) -> list[Any]:
    """Run ``fn(rank, world, *args)`` on ``world`` spawned ranks of one process group; return their results.

    Parameters
    ----------
    fn : callable
        A module-level function (it is pickled to the ranks); its result must pickle too.
    world : int
        Number of ranks P.
    *args
        Further arguments of ``fn``, the same on every rank.
    backend : {"gloo", "nccl"}, optional
        Default :func:`default_backend`.
    timeout_s : float
        The group's collective timeout, seconds; a rank that outlives a failed peer by twice this is
        terminated.
    threads : int
        Torch threads per rank.
    start_method : {"spawn", "fork", "forkserver"}
        How the ranks start: ``"spawn"`` (a fresh interpreter, required for CUDA) or, on CPUs,
        ``"fork"`` (a copy of this process: no second import of torch, seconds faster).
    quiet : bool
        Leave out the line each failed rank prints on stderr (the caller shows the one it raises).

    Raises
    ------
    RanksFailed
        One line: the first rank that failed or died, and how the others ended.
    """
    backend = backend or default_backend()
    ctx: Any = mp.get_context(start_method)
    results = ctx.Queue()
    with tempfile.TemporaryDirectory(prefix="labflow-ranks-") as tmp:
        init_method = Path(tmp, "rendezvous").as_uri()
        procs = [ctx.Process(target=_rank_main, args=(r, world, fn, args, init_method, backend, timeout_s,
                                                     threads, results, quiet), daemon=True)
                 for r in range(world)]
        for p in procs:
            p.start()
        values: dict[int, Any] = {}
        failures: dict[int, str] = {}
        users: dict[int, tuple[str, int]] = {}
        deadline: float | None = None
        while any(p.is_alive() for p in procs) or not results.empty():
            try:
                rank, ok, value = results.get(timeout=0.05)
                if ok:
                    values[rank] = value
                else:
                    failures[rank], user = value
                    if user is not None:
                        users[rank] = user
            except queue.Empty:
                pass
            for r, p in enumerate(procs):
                if not p.is_alive() and p.exitcode not in (0, 2) and r not in failures:
                    failures[r] = f"died (exit code {p.exitcode})"
            if failures and deadline is None:
                deadline = time.monotonic() + 2 * timeout_s
            if deadline is not None and time.monotonic() > deadline:
                for r, p in enumerate(procs):
                    if p.is_alive():
                        p.terminate()
                        failures.setdefault(r, f"did not stop within {2 * timeout_s:.0f} s of the failure; "
                                               "terminated")
                break
        for p in procs:
            p.join(timeout=5)
    if failures or len(values) < world:
        for r, p in enumerate(procs):
            if r not in values and r not in failures:
                failures[r] = f"ended without a result (exit code {p.exitcode})"
        first = next((r for r in failures if failures[r].startswith("died")), next(iter(failures)))
        others = sorted(set(failures) - {first})
        raise RanksFailed(f"rank {first} of {world} {_phrase(failures[first])}; "
                          f"{len(others)} other rank(s) stopped with it"
                          + (f" (rank {others[0]}: {failures[others[0]]})" if others else ""),
                          users[min(users)] if users else None)
    return [values[r] for r in range(world)]


def _phrase(reason: str) -> str:
    return reason if reason.startswith(("died", "did not", "ended")) else f"failed: {reason}"
