"""Which rows of a 2-D grid each rank of a process group holds."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import torch

from labflow.errors import InputError
from labflow.optics.grid import Grid


def split_counts(n: int, parts: int) -> tuple[int, ...]:
    """``n`` items over ``parts`` consecutive blocks as even as possible, the larger blocks first.

    Blocks may be empty (``parts > n``); :func:`split_rows` refuses that for the rows of a field.
    """
    return tuple(n // parts + (1 if k < n % parts else 0) for k in range(parts))


def split_rows(n_rows: int, world: int) -> tuple[int, ...]:
    """Rows per rank of an ``n_rows`` grid over ``world`` ranks; every rank gets at least one.

    Raises
    ------
    InputError
        If there are more ranks than rows.
    """
    if world < 1:
        raise InputError(f"a process group needs at least 1 rank, got {world}")
    if world > n_rows:
        raise InputError(f"{world} ranks for a grid of {n_rows} rows: every rank needs at least one row of "
                         f"the field; use at most {n_rows} ranks")
    return split_counts(n_rows, world)


@dataclass(frozen=True)
class SlabLayout:
    """A 2-D grid split into row slabs, one per rank, as this rank sees it.

    Parameters
    ----------
    grid : Grid
        The whole field's grid (pitch in metres); no rank holds it whole.
    counts : tuple of int
        Rows of each rank's slab, in rank order (they sum to the grid's rows).
    rank : int
        This process's rank in ``group``.
    group : optional
        The ``torch.distributed`` process group; ``None``: the default group (unused for one rank).
    """

    grid: Grid
    counts: tuple[int, ...]
    rank: int = 0
    group: Any = None

    def __post_init__(self) -> None:
        if sum(self.counts) != self.grid.shape[0] or min(self.counts) < 1:
            raise InputError(f"row slabs {list(self.counts)} do not cover the {self.grid.shape[0]} rows of "
                             "the grid with at least one row per rank")
        if not 0 <= self.rank < len(self.counts):
            raise InputError(f"rank {self.rank} is outside a group of {len(self.counts)} ranks")

    @classmethod
    def balanced(cls, grid: Grid, world: int, rank: int, group: Any = None) -> SlabLayout:
        """Slabs as even as possible (:func:`split_rows`)."""
        return cls(grid, split_rows(grid.shape[0], world), rank, group)

    @property
    def world(self) -> int:
        """Number of ranks P."""
        return len(self.counts)

    @property
    def starts(self) -> tuple[int, ...]:
        """First row of each rank's slab."""
        return tuple(sum(self.counts[:k]) for k in range(self.world))

    @property
    def rows(self) -> slice:
        """This rank's rows of the whole grid."""
        start = self.starts[self.rank]
        return slice(start, start + self.counts[self.rank])

    @property
    def local_shape(self) -> tuple[int, int]:
        """``(rows, columns)`` of this rank's slab."""
        return self.counts[self.rank], self.grid.shape[1]

    def y(self) -> torch.Tensor:
        """Row coordinates of this slab, metres (float64)."""
        return torch.as_tensor(self.grid.y[self.rows], dtype=torch.float64)

    def scaled(self, factor: int, grid: Grid) -> SlabLayout:
        """The same split on a grid ``factor`` times finer (``grid``), e.g. a litho model's output."""
        return SlabLayout(grid, tuple(factor * c for c in self.counts), self.rank, self.group)

    def slab(self, field: torch.Tensor) -> torch.Tensor:
        """This rank's rows of a whole ``(..., ny, nx)`` field (for tests and inputs that exist whole)."""
        self.grid.require_shape(field.shape, "field")
        return field[..., self.rows, :]

    def require_slab(self, slab: torch.Tensor, what: str = "field slab") -> None:
        """Raise :class:`InputError` unless ``slab`` is ``(..., rows, columns)`` of this rank's slab."""
        if not isinstance(slab, torch.Tensor):
            raise InputError(f"{what} must be a torch.Tensor, got {type(slab).__name__}")
        if tuple(slab.shape[-2:]) != self.local_shape:
            raise InputError(f"{what} of rank {self.rank} has shape {tuple(slab.shape)}; its slab of the "
                             f"{self.grid.shape} grid is {self.local_shape} (rows x columns)")
