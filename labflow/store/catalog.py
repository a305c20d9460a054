"""The catalog: an sqlite index of the record files, for lookups by name, kind, time and lineage.

The record files are the truth; the catalog can always be rebuilt from them. A row is added only
after its file has been renamed into place, and the path of a file about to be renamed is first
written to ``pending``, so a writer killed between the two leaves a note the next writer resolves.
"""

from __future__ import annotations

import json
import sqlite3
from collections.abc import Iterator
from contextlib import closing, contextmanager
from pathlib import Path
from typing import Any

from labflow.errors import StoreError
from labflow.store.record import ArrayInfo, Record

SCHEMA = """
CREATE TABLE IF NOT EXISTS records (
    id TEXT PRIMARY KEY, kind TEXT NOT NULL, name TEXT NOT NULL, version INTEGER NOT NULL,
    created TEXT NOT NULL, schema_version INTEGER NOT NULL, labflow_version TEXT NOT NULL,
    path TEXT NOT NULL, metadata TEXT NOT NULL, arrays TEXT NOT NULL,
    UNIQUE (kind, name, version));
CREATE TABLE IF NOT EXISTS parents (
    child TEXT NOT NULL, parent TEXT NOT NULL, position INTEGER NOT NULL,
    PRIMARY KEY (child, position));
CREATE INDEX IF NOT EXISTS parents_by_parent ON parents (parent);
CREATE TABLE IF NOT EXISTS pending (path TEXT PRIMARY KEY);
"""

COLUMNS = "id, kind, name, version, created, schema_version, labflow_version, path, metadata, arrays"


class Catalog:
    """Open the catalog database at ``path`` (read-only where ``writable`` is false)."""

    def __init__(self, path: Path, root: Path, writable: bool) -> None:
        self.path, self.root, self.writable = path, root, writable

    @contextmanager
    def connect(self) -> Iterator[sqlite3.Connection]:
        """A short-lived connection; commits on success, rolls back on error."""
        uri = f"file:{self.path}?mode={'rwc' if self.writable else 'ro'}"
        try:
            con = sqlite3.connect(uri, uri=True, timeout=30.0)
        except sqlite3.OperationalError as e:
            raise StoreError(f"cannot open the catalog {self.path}: {e}; "
                             f"run `labflow store rebuild --store {self.root}`") from e
        with closing(con):
            try:
                con.execute("PRAGMA synchronous=FULL")
                with con:
                    yield con
            except sqlite3.DatabaseError as e:
                raise StoreError(f"catalog {self.path} is damaged or unreadable ({e}); "
                                 f"run `labflow store rebuild --store {self.root}`") from e

    def create(self) -> None:
        with self.connect() as con:
            con.executescript(SCHEMA)

    def check(self) -> None:
        """Refuse a catalog that is not an sqlite database with labflow's tables.

        Raises
        ------
        StoreError
            Saying to run ``labflow store rebuild``.
        """
        with self.connect() as con:
            tables = {t for (t,) in con.execute("SELECT name FROM sqlite_master WHERE type='table'")}
        if not {"records", "parents", "pending"} <= tables:
            raise StoreError(f"catalog {self.path} lacks labflow's tables; "
                             f"run `labflow store rebuild --store {self.root}`")

    # -- writes -------------------------------------------------------------------------------
    def insert(self, con: sqlite3.Connection, header: dict[str, Any], rel_path: str) -> None:
        con.execute(f"INSERT INTO records ({COLUMNS}) VALUES (?,?,?,?,?,?,?,?,?,?)", (
            header["id"], header["kind"], header["name"], header["version"], header["created"],
            header["schema_version"], header["labflow_version"], rel_path,
            json.dumps(header["metadata"]), json.dumps(header["arrays"])))
        con.executemany("INSERT INTO parents (child, parent, position) VALUES (?,?,?)",
                        [(header["id"], p, i) for i, p in enumerate(header["parents"])])

    # -- reads --------------------------------------------------------------------------------
    def _record(self, con: sqlite3.Connection, row: tuple) -> Record:
        rid = row[0]
        parents = tuple(p for (p,) in con.execute(
            "SELECT parent FROM parents WHERE child=? ORDER BY position", (rid,)))
        arrays = {k: ArrayInfo.from_json(v) for k, v in json.loads(row[9]).items()}
        return Record(id=rid, kind=row[1], name=row[2], version=row[3], created=row[4],
                      schema_version=row[5], labflow_version=row[6], path=self.root / row[7],
                      metadata=json.loads(row[8]), arrays=arrays, parents=parents)

    def query(self, where: str = "1", args: tuple = (), order: str = "created, id",
              limit: int | None = None) -> list[Record]:
        sql = f"SELECT {COLUMNS} FROM records WHERE {where} ORDER BY {order}"
        if limit is not None:
            sql += f" LIMIT {int(limit)}"
        with self.connect() as con:
            return [self._record(con, row) for row in con.execute(sql, args).fetchall()]

    def count(self, where: str = "1", args: tuple = ()) -> int:
        with self.connect() as con:
            (n,) = con.execute(f"SELECT COUNT(*) FROM records WHERE {where}", args).fetchone()
        return int(n)

    def ids_with_prefix(self, prefix: str) -> list[str]:
        with self.connect() as con:
            return [r for (r,) in con.execute(
                "SELECT id FROM records WHERE id >= ? AND id < ? ORDER BY id",
                (prefix, prefix + "g"))]

    def next_version(self, con: sqlite3.Connection, kind: str, name: str) -> int:
        (v,) = con.execute("SELECT COALESCE(MAX(version), 0) FROM records WHERE kind=? AND name=?",
                           (kind, name)).fetchone()
        return v + 1

    def children(self, rid: str) -> list[str]:
        with self.connect() as con:
            return [c for (c,) in con.execute("SELECT child FROM parents WHERE parent=?", (rid,))]

    def names(self) -> list[str]:
        with self.connect() as con:
            return [f"{k}:{n}" for k, n in con.execute(
                "SELECT DISTINCT kind, name FROM records ORDER BY kind, name")]
