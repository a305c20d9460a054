"""``run``: one execution of a recipe: its settings, inputs, outputs and what it cost."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, ClassVar

from labflow.records.base import RecordKind


@dataclass(frozen=True)
class Run(RecordKind):
    """A recipe run.

    Attributes
    ----------
    recipe, config
        The recipe's name and its parameters.
    inputs, outputs
        Ids of the records read and made.
    labflow_version, git_commit, host
        What ran it, and where (``git_commit`` is ``None`` outside a checkout; stored as ``null``).
    started, ended
        ISO 8601 times, UTC.
    wall_time_s
        Seconds it took.
    peak_memory_bytes
        Peak resident memory, bytes.
    extra
        Free-form notes.
    """

    KIND: ClassVar[str] = "run"
    NULLABLE: ClassVar[frozenset[str]] = frozenset({"git_commit"})

    recipe: str
    config: Mapping[str, Any]
    inputs: tuple[str, ...]
    outputs: tuple[str, ...]
    labflow_version: str
    git_commit: str | None
    host: str
    started: str
    ended: str
    wall_time_s: float
    peak_memory_bytes: int
    extra: Mapping[str, Any] | None = None
