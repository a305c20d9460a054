"""Rank functions of the sharded-design tests: the recipe's own rank entry, with one rank set apart.

They run in ranks forked by the test (:func:`labflow.recipes._runtime.sharded.run_sharded` with
``start_method="fork"``), so what one rank changes here (its request, or torch's Adam) stays in that
rank's process.
"""

from __future__ import annotations

import os
import signal
import time
from dataclasses import replace
from pathlib import Path

import torch

from labflow.recipes._runtime.sharded import ShardRequest, run_rank

KILLED_AT = "LABFLOW_TEST_KILLED_AT"
"""Environment variable: a file where a killed rank writes the time (``time.time()``) it was killed."""


def other_lr_on_rank_1(rank: int, world: int, request: ShardRequest) -> dict:
    """Rank 1 is started with another learning rate (as a torchrun rank given other flags would be)."""
    if rank == 1:
        request = replace(request, layers=(*request.layers, {"lr": 0.5}))
    return run_rank(rank, world, request)


def store_elsewhere_on_rank_1(rank: int, world: int, request: ShardRequest) -> dict:
    """Rank 1 looks for the store at a path that does not exist on its machine."""
    if rank == 1:
        request = replace(request, store=request.store + "-not-mounted-here")
    return run_rank(rank, world, request)


def other_version_on_rank_1(rank: int, world: int, request: ShardRequest) -> dict:
    """Rank 1 runs another labflow version (as a machine with an older install would)."""
    if rank == 1:
        import labflow.recipes._runtime.sharded as sharded

        sharded.__version__ = "0.0.1"
    return run_rank(rank, world, request)


def killed_in_step_2_on_rank_0(rank: int, world: int, request: ShardRequest) -> dict:
    """Rank 0, the one that writes, is killed (SIGKILL) inside the second Adam update."""
    return _killed_in_step_2(0, rank, world, request)


def killed_in_step_2_on_rank_1(rank: int, world: int, request: ShardRequest) -> dict:
    """Rank 1 is killed (SIGKILL) inside the second Adam update, after its gradient exchange."""
    return _killed_in_step_2(1, rank, world, request)


def _killed_in_step_2(victim: int, rank: int, world: int, request: ShardRequest) -> dict:
    if rank == victim:
        step = torch.optim.Adam.step
        calls = []

        def dying_step(self, *args, **kwargs):
            calls.append(1)
            if len(calls) == 2:
                if os.environ.get(KILLED_AT):
                    Path(os.environ[KILLED_AT]).write_text(repr(time.time()))
                os.kill(os.getpid(), signal.SIGKILL)
            return step(self, *args, **kwargs)

        torch.optim.Adam.step = dying_step  # type: ignore[method-assign]
    return run_rank(rank, world, request)
