"""Row slabs to one writer: every rank's rows of an array handed to rank 0, one slab at a time.

A record's file is written by one process (the store's writer is an HDF5 file without parallel I/O,
sealed and hashed by the process that made it), so a sharded array reaches it this way: rank 0
writes its own rows, then receives rank 1's slab, writes it, receives rank 2's, and so on. Rank 0
holds its own slab and one other at a time, never the whole array.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import torch
import torch.distributed as dist

from labflow.distributed.layout import SlabLayout

RowWriter = Callable[[slice, np.ndarray], None]
"""``write(rows, block)``: store ``block`` as the rows ``rows`` of the whole array."""


def _wire_device(layout: SlabLayout) -> torch.device:
    """Where a slab travels: a CUDA device for NCCL (its only kind), else the CPU."""
    if layout.world > 1 and dist.get_backend(layout.group) == "nccl":
        return torch.device("cuda", torch.cuda.current_device())
    return torch.device("cpu")


def hand_rows(slab: torch.Tensor, layout: SlabLayout, write: RowWriter | None) -> None:
    """Rank 0: ``write`` each rank's rows in rank order; every other rank: send its rows to rank 0.

    Parameters
    ----------
    slab : torch.Tensor
        This rank's rows ``(rows_i, ...)`` of the array (leading axis: the rows of ``layout``).
    layout : SlabLayout
        The row split; every rank calls this with its own slab, in the same order of arrays.
    write : callable or None
        On rank 0, ``write(rows, block)`` (e.g. assigning into a store's tile sink); ignored elsewhere.
    """
    if slab.shape[0] != layout.counts[layout.rank]:
        raise ValueError(f"rank {layout.rank} holds {layout.counts[layout.rank]} rows, not {slab.shape[0]}")
    data = slab.detach()
    if layout.rank != 0:
        dist.send(data.to(_wire_device(layout)).contiguous(), dst=0, group=layout.group)
        return
    if write is None:
        raise ValueError("rank 0 needs somewhere to write the rows")
    write(layout.rows, data.cpu().numpy())
    wire = _wire_device(layout)
    for j in range(1, layout.world):
        buf = torch.empty((layout.counts[j], *data.shape[1:]), dtype=data.dtype, device=wire)
        dist.recv(buf, src=j, group=layout.group)
        start = layout.starts[j]
        write(slice(start, start + layout.counts[j]), buf.cpu().numpy())
