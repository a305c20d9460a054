"""Calls run by a pool of threads (as many as the cores by default), their results taken in the order
of the calls.

The work handed to it is numpy's and zlib's, which release the GIL, so threads run it on as many
cores; the results come in order, so what follows from them is the same for any number of threads.
"""

from __future__ import annotations

import os
from collections import deque
from collections.abc import Callable, Generator, Iterable
from concurrent.futures import Future, ThreadPoolExecutor
from typing import Any, TypeVar

T = TypeVar("T")


def default_jobs() -> int:
    """The cores this process may run on (``os.sched_getaffinity``, else ``os.cpu_count``)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):
        return max(1, os.cpu_count() or 1)


def in_order(fn: Callable[..., T], calls: Iterable[tuple[Any, ...]], jobs: int) -> Generator[T, None, None]:
    """``fn(*args)`` for each ``args`` of ``calls``, in that order, computed by ``jobs`` threads
    (here, one after another, for ``jobs <= 1``), at most ``2 jobs`` computed ahead of the one taken.

    Closing the iterator early cancels the calls not begun and waits for those running; an
    exception of ``fn`` is raised where its result is taken.
    """
    if jobs <= 1:
        for args in calls:
            yield fn(*args)
        return
    pool = ThreadPoolExecutor(max_workers=jobs)
    waiting: deque[Future[T]] = deque()
    try:
        for args in calls:
            waiting.append(pool.submit(fn, *args))
            if len(waiting) > 2 * jobs:
                yield waiting.popleft().result()
        while waiting:
            yield waiting.popleft().result()
    finally:
        pool.shutdown(wait=True, cancel_futures=True)
