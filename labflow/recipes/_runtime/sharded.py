"""A design recipe on P ranks: every rank runs the recipe on its row slab, rank 0 alone writes records.

Start (:func:`run_rank`, on every rank): the recipe's parameters are built, the store is opened and,
in one all-gather, every rank learns whether each rank reached the store and the digest of each
rank's settings (:func:`settings_digest`: the recipe, its parameters and the labflow version). A rank
that cannot open the store, or settings that differ, stop every rank with one line before anything
is read or stored. Then rank 0 runs the recipe as :func:`~labflow.recipes._runtime.runner.run_recipe`
(staged outputs and a ``run`` record, committed together: the run is atomic as in one process) and
the other ranks run the same recipe with a :class:`~labflow.recipes._runtime.runner.RunContext`
that reads but never writes.

Writing (:func:`put_rows`, :func:`save_checkpoint_rows`): a record's file has one writer, rank 0's
store writer, so each sharded array goes through the tile writer
(:meth:`~labflow.store.writer.RecordWriter.create_array`) slab by slab: rank 0 writes its rows, then
receives and writes each other rank's in turn (:func:`labflow.distributed.rows.hand_rows`); no
process holds the whole array. HDF5 here has no parallel writer, and a record is sealed (hashed,
validated) by the process that made it, so this keeps the store's one-writer rules as they are.

Checkpoints are per-rank shards: each rank's rows of the heights and Adam moments, written so, with
the number of ranks in the checkpoint's settings; a resume reads back only its own rows and is
refused, in one line, with another number of ranks or another grid.

Launch: :func:`run_sharded` spawns P local ranks (:func:`labflow.distributed.launch.run_ranks`);
:func:`run_torchrun` joins the group a ``torchrun`` launch made. A rank that fails or dies stops
every rank (the others fail in their next exchange) and nothing of the run is stored.
"""

from __future__ import annotations

import hashlib
import json
import os
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING, Any

from labflow import __version__
from labflow.errors import InputError, LabflowError, StoreError
from labflow.recipes._runtime.checkpoints import checkpoint_name
from labflow.recipes._runtime.params import as_config, build_params, require_memory
from labflow.recipes._runtime.registry import load_recipe
from labflow.recipes._runtime.runner import RunContext, run_recipe
from labflow.records import CheckpointState, Design
from labflow.store import Array, Store

if TYPE_CHECKING:
    import torch

    from labflow.design.adam import Checkpoint
    from labflow.distributed.layout import SlabLayout
    from labflow.optics.grid import Grid

TIMEOUT_S = 600.0
"""How long a rank waits in one exchange for a peer that neither answers nor dies, seconds."""


@dataclass(frozen=True)
class Shard:
    """This process's place among the ranks of a sharded recipe.

    Parameters
    ----------
    rank, world : int
        This rank and the number of ranks P.
    local : int
        Ranks on this machine (they share its memory); default P.
    group : optional
        The ``torch.distributed`` group; ``None``: the default group.
    """

    rank: int
    world: int
    local: int = 0
    group: Any = None

    def layout(self, grid: Grid) -> SlabLayout:
        """This rank's row slab of ``grid`` (refused in one line where P exceeds its rows)."""
        from labflow.distributed.layout import SlabLayout

        return SlabLayout.balanced(grid, self.world, self.rank, self.group)

    @property
    def share(self) -> float:
        """The part of the run's memory this machine holds: its ranks over all ranks."""
        return (self.local or self.world) / self.world

    @property
    def lead(self) -> bool:
        """Rank 0: the one that writes records."""
        return self.rank == 0


def require_rank_memory(what: str, kind: str, grid: tuple[int, int], shard: Shard, channels: int = 3) -> None:
    """Refuse a sharded design whose ranks on this machine would need more memory than it has.

    Each rank grows by the measured per-sample bytes of :mod:`labflow.distributed.plan` times its
    slab's simulation samples; the ranks of this machine (:attr:`Shard.local`) share its memory.
    """
    from labflow.distributed.plan import MODELS, rank_bytes

    growth = rank_bytes(kind, grid, shard.world, channels) - int(MODELS[kind].fixed_bytes)
    require_memory(f"{what} on {shard.world} ranks", (shard.local or shard.world) * growth,
                   "use more machines, a coarser pitch or a smaller design")


def sharded_config(config: dict[str, Any], shard: Shard | None) -> dict[str, Any]:
    """A checkpoint's settings with the number of ranks of a sharded design (none in one process)."""
    return config if shard is None else config | {"ranks": shard.world}


def put_rows(ctx: RunContext, kind: str, name: str, metadata: Mapping[str, Any], arrays: Mapping[str, Array],
             rows: Mapping[str, tuple[torch.Tensor, str, tuple[float, float] | None]], layout: SlabLayout,
             parents: Sequence[str] | None = None) -> str | None:
    """Stage a record whose ``rows`` arrays are row-sharded (rank 0); the other ranks send their rows.

    Parameters
    ----------
    ctx : RunContext
        Rank 0's stages the record with the run; every rank calls this at the same point.
    arrays : mapping
        Arrays every rank holds alike (histories, a target-sized image); only rank 0's are written.
    rows : mapping
        ``name -> (this rank's rows, units, pitch)``, float32 on the design grid.
    layout : SlabLayout
        The row split.

    Returns
    -------
    str or None
        The record's id on rank 0; ``None`` elsewhere.
    """
    from labflow.distributed.rows import hand_rows

    if layout.rank != 0:
        for slab, _, _ in rows.values():
            hand_rows(slab.float(), layout, None)
        return None

    def fill(writer: Any) -> None:
        for array_name, (slab, units, pitch) in rows.items():
            sink = writer.create_array(array_name, (layout.grid.shape[0], *slab.shape[1:]), "float32", units,
                                       pitch=pitch)
            hand_rows(slab.float(), layout, sink.__setitem__)

    return ctx.put(kind, name, metadata, arrays, parents, fill=fill)


def save_checkpoint_rows(ctx: RunContext, base: str, meta: dict[str, Any], steps: int, config: dict[str, Any],
                         ckpt: Checkpoint, pitch: tuple[float, float], layout: SlabLayout) -> None:
    """Store the sharded ``ckpt`` at once, as :func:`~labflow.recipes._runtime.checkpoints.save_checkpoint`.

    Every rank calls it with its own rows (its checkpoint's heights and Adam moments); rank 0 writes
    the record, each rank's rows received in turn.
    """
    import numpy as np

    from labflow.distributed.rows import hand_rows

    rows = {"height": (ckpt.heights, "m", pitch), "adam_exp_avg": (ckpt.exp_avg, "1", None),
            "adam_exp_avg_sq": (ckpt.exp_avg_sq, "1", None)}
    if layout.rank != 0:
        for slab, _, _ in rows.values():
            hand_rows(slab.float(), layout, None)
        return
    design = replace(Design.from_metadata(meta), checkpoint=CheckpointState(ckpt.step, steps, config))
    with ctx.store.writer("design", checkpoint_name(base), design.to_metadata(), list(ctx.inputs)) as w:
        for name, (slab, units, grid_pitch) in rows.items():
            sink = w.create_array(name, (layout.grid.shape[0], slab.shape[1]), "float32", units,
                                  pitch=grid_pitch)
            hand_rows(slab.float(), layout, sink.__setitem__)
        w.add_array("loss", np.asarray(ckpt.losses, np.float64), "1")
        if ckpt.psnr_db:
            w.add_array("psnr_db", np.asarray(ckpt.psnr_db, np.float64), "dB")


def settings_digest(recipe: str, params: Any) -> str:
    """SHA-256 of the recipe's name, its parameters (as the run record states them) and labflow's version."""
    text = json.dumps({"recipe": recipe, "config": as_config(params), "labflow_version": __version__},
                      sort_keys=True, default=str)
    return hashlib.sha256(text.encode()).hexdigest()


def _open(path: str) -> tuple[Store | None, str]:
    try:
        return Store.open(path), ""
    except (LabflowError, OSError) as e:
        return None, str(e).splitlines()[0] if str(e) else type(e).__name__


def check_ranks(shard: Shard, store_path: str, recipe: str, params: Any) -> Store:
    """Open the store on this rank and compare every rank's reach of it and settings; refuse in one line.

    Raises
    ------
    StoreError
        Where a rank cannot open the store (naming the first such rank and why).
    InputError
        Where a rank's settings digest differs from rank 0's.
    """
    import torch.distributed as dist

    store, problem = _open(store_path)
    mine = (problem, settings_digest(recipe, params), __version__)
    seen: list[Any] = [None] * shard.world
    if shard.world > 1:
        dist.all_gather_object(seen, mine, group=shard.group)
    else:
        seen = [mine]
    for r, (bad, _, _) in enumerate(seen):
        if bad:
            raise StoreError(f"rank {r} of {shard.world} cannot open the store: {bad}; "
                             "every rank needs the store at the same path (a folder each machine mounts); "
                             "nothing was stored")
    for r, (_, digest, version) in enumerate(seen):
        if digest != seen[0][1]:
            raise InputError(f"rank {r} of {shard.world} was started with other settings than rank 0 "
                             f"(settings digest {digest[:12]} vs {seen[0][1][:12]}, labflow {version} vs "
                             f"{seen[0][2]}); start every rank with the same parameters and labflow version; "
                             f"nothing was stored")
    assert store is not None
    return store


@dataclass(frozen=True)
class ShardRequest:
    """What every rank runs: a recipe on a store, with its parameter layers (later ones win)."""

    store: str
    recipe: str
    layers: tuple[dict[str, Any], ...] = field(default_factory=tuple)
    local: int = 0


def run_rank(rank: int, world: int, request: ShardRequest,
             progress: Callable[[str, float], None] | None = None) -> dict[str, Any]:
    """Run ``request`` as rank ``rank`` of ``world`` (the process group already joined).

    Returns
    -------
    dict
        On rank 0 the ids of the ``run`` record (``"run"``) and of its outputs (``"outputs"``); else ``{}``.
    """
    shard = Shard(rank, world, request.local or world)
    module = load_recipe(request.recipe)
    params = build_params(request.recipe, module.Params, *request.layers, share=shard.share)
    store = check_ranks(shard, request.store, request.recipe, params)
    if shard.lead:
        result = run_recipe(store, request.recipe, *request.layers, progress=progress, shard=shard)
        return {"run": result.run.id, "outputs": [r.id for r in result.outputs]}
    module.run(RunContext(store, shard=shard), params)
    return {}


def run_sharded(request: ShardRequest, ranks: int,
                rank_fn: Callable[..., dict[str, Any]] = run_rank, timeout_s: float = TIMEOUT_S,
                start_method: str | None = None) -> dict[str, Any]:
    """Spawn ``ranks`` local ranks running ``rank_fn(rank, world, request)``; rank 0's result.

    Ranks use Gloo on CPUs (forked: no second import) and NCCL on CUDA devices (spawned, one device
    each), with the machine's cores shared out among them.

    Raises
    ------
    LabflowError
        The first rank's own one-line error where a rank stopped at one (every rank may meet a bad
        input alike), else :class:`~labflow.distributed.launch.RanksFailed`: which rank failed or
        died and how the others ended.
    """
    from labflow.distributed.launch import RanksFailed, default_backend, run_ranks

    if ranks < 1:
        raise InputError(f"--ranks must be at least 1, got {ranks}")
    backend = default_backend()
    method = start_method or ("spawn" if backend == "nccl" else "fork")
    threads = max(1, (os.cpu_count() or 1) // ranks)
    try:
        values = run_ranks(rank_fn, ranks, replace(request, local=ranks), backend=backend,
                           timeout_s=timeout_s, threads=threads, start_method=method, quiet=True)
    except RanksFailed as e:
        if e.user_error is not None:
            error = LabflowError(e.user_error[0])
            error.exit_code = e.user_error[1]
            raise error from None
        raise
    return values[0]


def torchrun_world() -> tuple[int, int] | None:
    """``(rank, world)`` where this process is one of several a ``torchrun`` launch started, else ``None``."""
    world = int(os.environ.get("WORLD_SIZE", "1") or 1)
    return (int(os.environ.get("RANK", "0")), world) if world > 1 and "RANK" in os.environ else None


def run_torchrun(request: ShardRequest, progress: Callable[[str, float], None] | None = None,
                 timeout_s: float = TIMEOUT_S) -> dict[str, Any]:
    """Join the group of a ``torchrun`` launch and run ``request`` as this process's rank.

    A peer that fails or dies mid-exchange ends this rank with one
    :class:`~labflow.distributed.launch.RanksFailed` line.
    """
    import torch.distributed as dist

    from labflow.distributed.launch import RanksFailed, join_torchrun_group, one_line

    rank, world = join_torchrun_group(timeout_s)
    local = int(os.environ.get("LOCAL_WORLD_SIZE", world))
    try:
        result = run_rank(rank, world, replace(request, local=local), progress if rank == 0 else None)
    except RuntimeError as e:  # an exchange whose peer failed, died or timed out
        raise RanksFailed(f"rank {rank} of {world} stopped: a peer rank failed or died "
                          f"({one_line(e)})") from None
    dist.destroy_process_group()  # only after success: a group whose peer died may hang in it
    return result
