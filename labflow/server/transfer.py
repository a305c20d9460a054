"""What push and pull need on either side: a record's ancestry, and which ids a store lacks."""

from __future__ import annotations

import re
from collections.abc import Sequence
from typing import Any

from labflow.errors import InputError
from labflow.store.store import Store

ID = re.compile(r"^[0-9a-f]{64}$")
MAX_IDS = 100_000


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
