"""The records table: one page of the catalog, filtered and sorted in sqlite, never opening a record file."""

from __future__ import annotations

import math
import re
from collections.abc import Mapping
from dataclasses import dataclass

from labflow.errors import InputError
from labflow.store.record import Record
from labflow.store.store import Store

SORTS = {"created": "created", "kind": "kind", "name": "name", "version": "version"}
PAGE_SIZES = (25, 50, 100, 200)
_KIND = re.compile(r"^[a-z_]{1,64}$")


@dataclass(frozen=True)
class Query:
    """What the table shows: filters (kind exact, name glob, text anywhere), sort, page."""

    kind: str = ""
    name: str = ""
    text: str = ""
    sort: str = "created"
    descending: bool = True
    page: int = 1
    per_page: int = 50

    @classmethod
    def from_params(cls, params: Mapping[str, str]) -> Query:
        """The query of a URL's parameters: ``kind``, ``name``, ``q``, ``sort``, ``order``, ``page``, ``per``.

        Raises
        ------
        InputError
            For a malformed value (unknown sort column, non-integer page, over-long text).
        """
        kind, name, text = params.get("kind", ""), params.get("name", ""), params.get("q", "")
        if kind and not _KIND.match(kind):
            raise InputError(f"kind {kind[:40]!r} is not a record kind (lowercase letters and '_')")
        for label, value in (("name", name), ("q", text)):
            if len(value) > 200 or "\x00" in value:
                raise InputError(f"filter {label} must be at most 200 characters without NUL")
        sort = params.get("sort", "created")
        if sort not in SORTS:
            raise InputError(f"sort {sort[:40]!r} is not one of {', '.join(SORTS)}")
        order = params.get("order", "desc")
        if order not in ("asc", "desc"):
            raise InputError(f"order {order[:40]!r} is neither asc nor desc")
        try:
            page, per = int(params.get("page", "1")), int(params.get("per", "50"))
        except ValueError:
            raise InputError("page and per must be whole numbers") from None
        if page < 1 or per not in PAGE_SIZES:
            raise InputError(f"page must be 1 or more and per one of {', '.join(map(str, PAGE_SIZES))}")
        return cls(kind, name, text, sort, order == "desc", page, per)

    def where(self) -> tuple[str, tuple[str, ...]]:
        """The SQL condition and its arguments (values are always bound, never written into SQL)."""
        parts, args = ["1"], []
        if self.kind:
            parts.append("kind=?")
            args.append(self.kind)
        if self.name:
            parts.append("name GLOB ?")
            args.append(self.name)
        if self.text:
            like = "%" + re.sub(r"([\\%_])", r"\\\1", self.text) + "%"
            parts.append("(name LIKE ? ESCAPE '\\' OR kind LIKE ? ESCAPE '\\' OR id LIKE ? ESCAPE '\\' "
                         "OR metadata LIKE ? ESCAPE '\\')")
            args += [like] * 4
        return " AND ".join(parts), tuple(args)


@dataclass(frozen=True)
class Page:
    """One page of the table: its records, how many match in all, and how many pages there are."""

    records: list[Record]
    total: int
    pages: int


def page(store: Store, query: Query) -> Page:
    """The records of ``query``'s page, from the catalog alone (sizes from the arrays it lists)."""
    where, args = query.where()
    total = store.catalog.count(where, args)
    direction = "DESC" if query.descending else "ASC"
    order = f"{SORTS[query.sort]} {direction}, id {direction}"
    # the page's ids are chosen among narrow rows (id and the sort column), then only they are read
    offset = (query.page - 1) * query.per_page
    chosen = (f"id IN (SELECT id FROM records WHERE {where} ORDER BY {order} "
              f"LIMIT {int(query.per_page)} OFFSET {int(offset)})")
    records = store.catalog.query(chosen, args, order=order)
    return Page(records, total, max(1, math.ceil(total / query.per_page)))
