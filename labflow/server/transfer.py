"""What push and pull need on either side: a record's ancestry, and which ids a store lacks."""

from __future__ import annotations

import re
from collections.abc import Sequence
from typing import Any

from labflow.errors import InputError
from labflow.records import Run
from labflow.store.store import Store

ID = re.compile(r"^[0-9a-f]{64}$")
MAX_IDS = 100_000
PIECE_BYTES = 64 << 20  # arrays of the records that travel together in one bundle, bytes


def closure(store: Store, refs: Sequence[str]) -> list[str]:
    """The ids of the records ``refs`` name, all their ancestors, and the ``run`` records that made any of
    them (with the runs' own ancestors), parents before children: what a push or pull carries, so that
    the other store shows each record's run and parameters as this one does."""
    order: list[str] = []
    seen: set[str] = set()

    def visit(rid: str) -> None:
        if rid in seen:
            return
        seen.add(rid)
        for parent in store.get(rid).parents:
            visit(parent)
        order.append(rid)
        for run in store.produced_by(rid):
            visit(run.id)

    for ref in refs:
        visit(store.resolve(ref))
    return order


def units(store: Store, ids: Sequence[str], piece_bytes: int | None = None) -> list[list[str]]:
    """``ids`` (parents before children) cut into the pieces that travel as one bundle each, in order.

    A piece holds records, in order, of at most ``piece_bytes`` (default :data:`PIECE_BYTES`) of
    arrays together, or one record larger than that; a record that a ``run`` among ``ids`` made
    travels in the same piece as that run (with whatever lies between them), so that the
    receiving store never holds an output without the run that made it, as
    :meth:`Store.commit_all` keeps it locally. A transfer cut short keeps the pieces that arrived
    whole; the next one sends only the rest.
    """
    limit = PIECE_BYTES if piece_bytes is None else piece_bytes
    records = [store.get(rid) for rid in ids]
    position = {rid: i for i, rid in enumerate(ids)}
    reach = list(range(len(ids)))  # the last position the piece of each record must extend to
    for i, rec in enumerate(records):
        for out in Run.from_record(rec).outputs if rec.kind == "run" else ():
            j = position.get(out) if isinstance(out, str) else None
            if j is not None and j < i:
                reach[j] = max(reach[j], i)
    pieces: list[list[str]] = []
    start = end = size = 0
    for i, rec in enumerate(records):
        end = max(end, reach[i])
        size += rec.nbytes()
        last = i + 1 == len(ids)
        if i == end and (last or size + records[i + 1].nbytes() > limit):
            pieces.append(list(ids[start:i + 1]))
            start, size = i + 1, 0
    return pieces


def outside_parents(store: Store, ids: Sequence[str]) -> set[str]:
    """The parents of the records ``ids`` that are not among them: what a bundle of exactly ``ids``
    leaves out (:func:`labflow.store.bundle.export_bundle`'s ``have``), the receiver holding them."""
    inside = set(ids)
    return {p for rid in ids for p in store.get(rid).parents if p not in inside}


def missing(store: Store, ids: Sequence[str]) -> list[str]:
    """The ids of ``ids`` that ``store`` does not hold, in the order given."""
    with store.catalog.connect() as con:
        return [i for i in ids if not con.execute("SELECT 1 FROM records WHERE id=?", (i,)).fetchone()]


def id_list(value: Any, what: str) -> list[str]:
    """``value`` as a list of full record ids (64 hex digits), at most :data:`MAX_IDS`.

    Raises
    ------
    InputError
        For anything else.
    """
    if not isinstance(value, list) or len(value) > MAX_IDS \
            or not all(isinstance(i, str) and ID.match(i) for i in value):
        raise InputError(f"{what} must be a list of at most {MAX_IDS} record ids of 64 hex digits")
    return value


def ref_list(value: Any, what: str) -> list[str]:
    """``value`` as a non-empty list of record references (strings of at most 200 characters)."""
    if not isinstance(value, list) or not value or len(value) > MAX_IDS \
            or not all(isinstance(r, str) and 0 < len(r) <= 200 and "\x00" not in r for r in value):
        raise InputError(f"{what} must be a non-empty list of record references")
    return value
