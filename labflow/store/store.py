"""The store: a lab's whole history on local disk, one immutable HDF5 file per record.

Layout of a store folder::

    labflow-store.json        marks the folder as a store (format version, creation time)
    records/<kind>/<id[:2]>/<id>.h5   one file per record, never changed once in place
    catalog.sqlite            index of the record files (rebuildable from them)
    writer.lock               flock'd by the one process committing at a time
    tmp/<pid>-<random>.part   records being written

Crash safety: a record is written to ``tmp/``, fsync'd, and renamed into ``records/``; only then
is it entered into the catalog. A process killed at any moment leaves at worst a temporary file
(deleted by the next writer) or a renamed file the catalog does not know yet (the catalog's
``pending`` note makes the next writer enter it). Records committed before are never touched.

Opening a store, resolving references and listing records read only ``labflow-store.json`` and
the catalog (``sqlite3``, ``json``); h5py and numpy are imported where a record file is written,
verified or rebuilt from.
"""

from __future__ import annotations

import contextlib
import datetime as dt
import difflib
import json
import os
import sqlite3
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from labflow import __version__, interrupt
from labflow.errors import IntegrityError, NotFoundError, SchemaError, StoreError, article, reason
from labflow.machine import pid_alive
from labflow.store import files
from labflow.store.catalog import Catalog
from labflow.store.lock import DEFAULT_TIMEOUT_S, writer_lock
from labflow.store.record import Record
from labflow.store.refs import parse_ref
from labflow.store.schema import SchemaRegistry

if TYPE_CHECKING:
    import h5py
    import numpy as np

    from labflow.store.writer import RecordWriter

MARKER = "labflow-store.json"
# Files of a batch commit being renamed into place, each with the batch's last file.
_BATCH_TABLE = "CREATE TABLE IF NOT EXISTS pending_batch (path TEXT PRIMARY KEY, last TEXT NOT NULL)"
STORE_FORMAT = 1

def _note_committed(headers: Sequence[Mapping[str, Any]]) -> None:
    interrupt.note_committed(f"{h['kind']}:{h['name']}@{h['version']}" for h in headers)


committed_in_this_process = interrupt.committed_in_this_process
"""Refs (kind:name@version) of the records this process has stored so far: what an interrupted
command reports as kept."""


@dataclass(frozen=True)
class Array:
    """An array to store, with its units and (for images) its grid.

    Parameters
    ----------
    data
        The numbers.
    units
        SI unit string (``"m"``, ``"rad"``, ``"1"`` for counts and gray levels).
    pitch, origin
        Sample spacing (dy, dx) and position of sample [0, 0] (the centre of pixel [0, 0], as
        :attr:`labflow.optics.Grid.origin`) in metres, for images on a grid.
    """

    data: np.ndarray
    units: str
    pitch: tuple[float, float] | None = None
    origin: tuple[float, float] | None = None


@dataclass(frozen=True)
class Problem:
    """One damaged or inconsistent record found by :meth:`Store.verify` or :meth:`Store.rebuild`."""

    id: str
    ref: str
    message: str


@dataclass
class VerifyReport:
    """What :meth:`Store.verify` checked and found; falsy when any record is damaged."""

    checked: int = 0
    damaged: list[Problem] = field(default_factory=list)
    untracked: list[str] = field(default_factory=list)

    def __bool__(self) -> bool:
        return not self.damaged


def now_utc() -> str:
    """The current time as an ISO 8601 string in UTC, to the microsecond."""
    return dt.datetime.now(dt.timezone.utc).isoformat(timespec="microseconds")


def recompute_id(entry: h5py.Group, header: Mapping[str, Any]) -> tuple[str, dict[str, str]]:
    """Re-hash a stored record's arrays and header; returns (content id, digests by array).

    Parameters
    ----------
    entry
        The record's ``/entry`` group (in a record file or a bundle).
    header
        The record's header as stored beside the arrays.

    Raises
    ------
    IntegrityError
        When an array cannot be read back (failed checksum, truncated file).
    """
    from labflow.store.hashing import content_id, digest_blocks, row_bands
    from labflow.store.writer import BAND_BYTES

    digests = {}
    for name in header["arrays"]:
        try:
            ds = entry[name]["data"]
            digests[name] = digest_blocks(
                ds[band] for band in row_bands(ds.shape, BAND_BYTES, ds.dtype.itemsize))
        except (OSError, KeyError) as e:
            raise IntegrityError(f"array '{name}' is unreadable: {reason(e)}") from e
    hashed = {k: header[k] for k in ("kind", "name", "schema_version", "metadata", "parents")}
    hashed["arrays"] = {n: {k: v for k, v in a.items() if k != "sha256"}
                        for n, a in header["arrays"].items()}
    return content_id(hashed, digests), digests


class Store:
    """A labflow store folder. Open one with :meth:`open` or make one with :meth:`create`.

    Examples
    --------
    >>> store = Store.create(tmp_path / "labstore")              # doctest: +SKIP
    >>> rec = store.put("design", "lens", meta, {"height": Array(h, "m", pitch=(1e-6, 1e-6))})
    >>> store.get("design:lens@latest").read("height")           # doctest: +SKIP
    """

    def __init__(self, root: Path, schemas: SchemaRegistry | None = None,
                 lock_timeout_s: float = DEFAULT_TIMEOUT_S) -> None:
        self.root = Path(root)
        self.schemas = schemas or SchemaRegistry()
        self.lock_timeout_s = lock_timeout_s
        self.records_dir = self.root / "records"
        self.tmp_dir = self.root / "tmp"
        self.tmp_prefix = f"{os.getpid()}-"
        catalog = self.root / "catalog.sqlite"
        self.writable = os.access(self.root, os.W_OK) and (not catalog.exists()
                                                           or os.access(catalog, os.W_OK))
        self.catalog = Catalog(catalog, self.root, self.writable)
        try:
            codec = json.loads((self.root / MARKER).read_text()).get("codec", files.DEFAULT_CODEC)
        except (OSError, ValueError, AttributeError):
            codec = files.DEFAULT_CODEC
        self.codec = files.check_codec(codec, f"store {self.root}")

    # -- opening ------------------------------------------------------------------------------
    @classmethod
    def create(cls, root: Path | str, codec: str | None = None, **kwargs: Any) -> Store:
        """Make a new, empty store at ``root`` (a new or empty folder).

        Parameters
        ----------
        root
            The store folder.
        codec
            How arrays are compressed: ``"blosc2-lz4"`` (the default: fast, needs ``hdf5plugin`` to
            read) or ``"gzip"`` (slower, readable by any HDF5 tool); see :mod:`h5layout`.

        Raises
        ------
        StoreError
            When ``root`` already holds a store or other files, or cannot be written.
        """
        root = Path(root)
        codec = files.check_codec(codec or files.DEFAULT_CODEC, "--codec")
        if (root / MARKER).exists():
            raise StoreError(f"{root} is already a labflow store; use it as it is")
        if root.exists() and (not root.is_dir() or any(root.iterdir())):
            raise StoreError(f"{root} exists and is not an empty folder; choose a new folder "
                             f"for the store")
        try:
            for sub in ("records", "tmp"):
                (root / sub).mkdir(parents=True, exist_ok=True)
            Catalog(root / "catalog.sqlite", root, writable=True).create()
            marker = {"format": "labflow-store", "format_version": STORE_FORMAT,
                      "created": now_utc(), "labflow_version": __version__, "codec": codec}
            tmp = root / f"{MARKER}.tmp"
            tmp.write_text(json.dumps(marker, indent=2) + "\n")
            files.fsync_file(tmp)
            os.replace(tmp, root / MARKER)
            files.fsync_dir(root)
        except OSError as e:
            raise StoreError(f"cannot create a store at {root}: {reason(e)}") from e
        return cls(root, **kwargs)

    @classmethod
    def open(cls, root: Path | str, for_rebuild: bool = False, **kwargs: Any) -> Store:
        """Open the existing store at ``root``.

        Parameters
        ----------
        root
            The store folder.
        for_rebuild
            Open even when the catalog is missing or damaged, to :meth:`rebuild` it.

        Raises
        ------
        StoreError
            When ``root`` is not a labflow store, was made by a newer labflow, or its catalog is
            missing or damaged (the message says to run ``labflow store rebuild``).
        """
        root = Path(root)
        marker = root / MARKER
        if not marker.is_file():
            what = "does not exist" if not root.exists() else "is not a labflow store"
            raise StoreError(f"{root} {what} (no {MARKER}); create one with "
                             f"`labflow init --store {root}`")
        try:
            info = json.loads(marker.read_text())
        except (OSError, ValueError) as e:
            raise StoreError(f"{marker} is unreadable ({reason(e)}); it marks {root} as a store") from e
        if not isinstance(info, dict) or not isinstance(info.get("format_version", 0), int):
            raise StoreError(f"{marker} is not a labflow store marker; it marks {root} as a store")
        if info.get("format_version", 0) > STORE_FORMAT:
            raise StoreError(f"store {root} has format {info.get('format_version')}, newer than "
                             f"this labflow ({STORE_FORMAT}); upgrade labflow")
        store = cls(root, **kwargs)
        if not for_rebuild:
            if not store.catalog.path.exists():
                raise StoreError(f"store {root} has no catalog; run `labflow store rebuild --store {root}`")
            store.catalog.check()
        return store

    # -- writing ------------------------------------------------------------------------------
    def _require_writable(self, what: str) -> None:
        if not self.writable:
            raise StoreError(f"store {self.root} is read-only; cannot {what} (nothing was changed); "
                             f"copy the store somewhere writable or fix its permissions")

    def writer(self, kind: str, name: str, metadata: Mapping[str, Any],
               parents: Sequence[str] = ()) -> RecordWriter:
        """Start a record; add arrays to it, then commit (or use it as a context manager).

        Parameters
        ----------
        kind
            Record kind (``design``, ``layout``, ``afm_scan``, ...).
        name
            Human name; each commit under the same kind and name gets the next version.
        metadata
            JSON-like metadata, validated against the kind's schema.
        parents
            References of the records this one was made from.
        """
        from labflow.store.writer import RecordWriter

        self._require_writable(f"write {kind}:{name}")
        parent_ids = [self.resolve(p) for p in parents]
        return RecordWriter(self, kind, name, metadata, parent_ids)

    def put(self, kind: str, name: str, metadata: Mapping[str, Any],
            arrays: Mapping[str, Array] | None = None, parents: Sequence[str] = ()) -> Record:
        """Store one record whose arrays are in memory, and return it.

        Putting identical content (same kind, name, metadata, parents and arrays) again returns
        the record already stored instead of a new version.
        """
        with self.writer(kind, name, metadata, parents) as w:
            for array_name, a in (arrays or {}).items():
                w.add_array(array_name, a.data, a.units, pitch=a.pitch, origin=a.origin)
        return w.record

    def scratch_path(self) -> Path:
        """A fresh path for a temporary working file in the store's ``tmp/`` (same disk as the records).

        The caller deletes it; if the process dies first, the next writer's recovery does. A
        :class:`~labflow.store.writer.RecordWriter` writes its record here before
        :meth:`commit_files` moves it into place.
        """
        self.tmp_dir.mkdir(exist_ok=True)
        return self.tmp_dir / f"{self.tmp_prefix}{os.urandom(8).hex()}.part"

    def _final_path(self, kind: str, rid: str) -> Path:
        return self.records_dir / kind / rid[:2] / f"{rid}.h5"

    def commit_all(self, writers: Sequence[RecordWriter]) -> list[Record]:
        """Commit several records together: all of them, or (on any error or crash) none.

        Each writer is sealed (validated and hashed) first; then, under the writer lock, every
        file is renamed into place, the last one last, and all are entered into the catalog in
        one transaction. A process killed before the last rename leaves files that the next
        writer deletes (their batch never finished); killed after it, the next writer enters
        them all. :func:`labflow.recipes._runtime.runner.run_recipe` puts a run's outputs and its ``run``
        record (last) in one batch, so no output is ever stored without its run.
        """
        try:
            return self.commit_files([(w.seal(), w.tmp_path) for w in writers])
        except BaseException:
            for w in writers:
                w.abort()
            raise
        finally:
            for w in writers:
                w._done = True

    def commit_files(self, staged: Sequence[tuple[dict[str, Any], Path]],
                     stored: list[str] | None = None) -> list[Record]:
        """Move finished temporary record files into place and catalog them in one transaction.

        Parameters
        ----------
        staged
            ``(header, temporary file)`` per record, parents before children; each file is closed
            and holds everything but the header's version (given here).

        All or nothing: a failure (or Ctrl-C) before the catalog transaction removes every file
        this call placed and every temporary file, and leaves no row in the catalog. Records the
        store already holds are returned as they are; the ids of those this call stored are appended
        to ``stored`` (decided under the lock, so a record another writer stored first is not among them).
        """
        import h5py

        from labflow.store import h5layout

        placed: list[Path] = []
        try:
            with writer_lock(self.root / "writer.lock", self.lock_timeout_s):
                self._recover()
                fresh: list[tuple[dict[str, Any], Path, Path]] = []
                with self.catalog.connect() as con:
                    versions: dict[tuple[str, str], int] = {}
                    for header, tmp in staged:
                        if con.execute("SELECT 1 FROM records WHERE id=?", (header["id"],)).fetchone() \
                                or any(h["id"] == header["id"] for h, _, _ in fresh):
                            tmp.unlink(missing_ok=True)
                            continue
                        key = (header["kind"], header["name"])
                        versions[key] = versions.get(key) or self.catalog.next_version(con, *key)
                        header["version"], versions[key] = versions[key], versions[key] + 1
                        final = self._final_path(header["kind"], header["id"])
                        fresh.append((header, tmp, final))
                        con.execute("INSERT OR IGNORE INTO pending (path) VALUES (?)",
                                    (str(final.relative_to(self.root)),))
                    if len(fresh) > 1:  # a batch: its files count only once its last one is in place
                        last = str(fresh[-1][2].relative_to(self.root))
                        con.execute(_BATCH_TABLE)
                        con.executemany("INSERT OR REPLACE INTO pending_batch (path, last) VALUES (?,?)",
                                        [(str(f.relative_to(self.root)), last) for _, _, f in fresh])
                try:
                    for header, tmp, final in fresh:
                        header.setdefault("created", now_utc())
                        header.setdefault("labflow_version", __version__)
                        with h5py.File(tmp, "r+", locking=False) as f:
                            h5layout.write_header(f, header)
                        h5layout.fsync_file(tmp)
                        final.parent.mkdir(parents=True, exist_ok=True)
                        os.replace(tmp, final)
                        placed.append(final)
                        h5layout.fsync_dir(final.parent)
                        h5layout.fsync_dir(final.parent.parent)
                    with self.catalog.connect() as con:
                        for header, _, final in fresh:
                            rel = str(final.relative_to(self.root))
                            self.catalog.insert(con, header, rel)
                            con.execute("DELETE FROM pending WHERE path=?", (rel,))
                            if len(fresh) > 1:
                                con.execute("DELETE FROM pending_batch WHERE path=?", (rel,))
                except BaseException:
                    self._undo(fresh, placed)
                    raise
        except OSError as e:
            what = ", ".join(f"{h['kind']}:{h['name']}" for h, _ in staged[:3])
            raise StoreError(f"writing {what} to store {self.root} failed: {reason(e)}; nothing was "
                             f"stored (free disk space or check permissions, then retry)") from e
        finally:
            for _, tmp in staged:
                tmp.unlink(missing_ok=True)
        _note_committed([h for h, _, _ in fresh])
        if stored is not None:
            stored += [h["id"] for h, _, _ in fresh]
        return [self.get(h["id"]) for h, _ in staged]

    def _undo(self, fresh: Sequence[tuple[dict[str, Any], Path, Path]], placed: Sequence[Path]) -> None:
        """After a failure (or Ctrl-C) in :meth:`commit_files`: remove what did not get committed.

        The catalog transaction is all or nothing; if it committed before the failure struck, the
        records are stored and stay.
        """
        with self.catalog.connect() as con:
            kept = [h for h, _, _ in fresh
                    if con.execute("SELECT 1 FROM records WHERE id=?", (h["id"],)).fetchone()]
            dropped = [(str(f.relative_to(self.root)),) for h, _, f in fresh if h not in kept]
            con.executemany("DELETE FROM pending WHERE path=?", dropped)
            con.execute(_BATCH_TABLE)
            con.executemany("DELETE FROM pending_batch WHERE path=?", dropped)
        for path in placed:
            if not any(path.stem == h["id"] for h in kept):
                path.unlink(missing_ok=True)
        _note_committed(kept)

    def _recover(self) -> None:
        """Enter files renamed by a writer that died before cataloguing them; drop dead temp files.

        Files of a batch (:meth:`commit_all`) whose last file never reached its place are
        deleted instead: they were never catalogued, and the batch did not happen.
        """
        from labflow.store import h5layout

        with self.catalog.connect() as con:
            con.execute(_BATCH_TABLE)
            for rel, last in con.execute("SELECT path, last FROM pending_batch").fetchall():
                if not (self.root / last).exists():
                    (self.root / rel).unlink(missing_ok=True)
                    con.execute("DELETE FROM pending WHERE path=?", (rel,))
            con.execute("DELETE FROM pending_batch")
            for (rel,) in con.execute("SELECT path FROM pending").fetchall():
                path = self.root / rel
                try:
                    header = h5layout.read_header(path) if path.exists() else None
                except IntegrityError:
                    header = None  # left in place; `verify` lists it as untracked, rebuild as a problem
                known = header and con.execute("SELECT 1 FROM records WHERE id=?", (header["id"],)).fetchone()
                if header and not known:
                    self.catalog.insert(con, header, rel)
                con.execute("DELETE FROM pending WHERE path=?", (rel,))
        for part in self.tmp_dir.glob("*.part"):
            pid = part.name.split("-", 1)[0]
            if pid.isdigit() and not pid_alive(int(pid)):
                part.unlink(missing_ok=True)

    # -- reading ------------------------------------------------------------------------------
    def resolve(self, ref: str) -> str:
        """The full id of the record a reference names.

        Raises
        ------
        NotFoundError
            For an unknown or ambiguous reference, with the close matches.
        """
        r = parse_ref(ref)
        if r.id_prefix is not None:
            ids = self.catalog.ids_with_prefix(r.id_prefix)
            if len(ids) == 1:
                return ids[0]
            if ids:
                raise NotFoundError(f"id prefix '{ref}' matches {len(ids)} records "
                                    f"({', '.join(i[:12] for i in ids[:5])}); give more digits")
            raise NotFoundError(f"no record with id '{ref}' in store {self.root}; "
                                f"`labflow log` lists the records")
        name = r.name or ""  # a reference without an id prefix always has a name
        where = "name=?"
        args: list[str | int] = [name]
        if r.kind:
            where += " AND kind=?"
            args.append(r.kind)
        if r.version is not None:
            where += " AND version=?"
            args.append(r.version)
        with self.catalog.connect() as con:
            rows = con.execute(f"SELECT id, kind FROM records WHERE {where} "
                               f"ORDER BY version DESC", args).fetchall()
        if not rows and r.version is not None:
            unversioned = where.rsplit(" AND ", 1)[0]  # a version past the latest: name the latest
            with self.catalog.connect() as con:
                latest = con.execute(f"SELECT kind, MAX(version) FROM records WHERE {unversioned} "
                                     f"GROUP BY kind", args[:-1]).fetchall()
            if len(latest) == 1:
                kind, version = latest[0]
                raise NotFoundError(f"no record '{ref}' in store {self.root}: the latest version is "
                                    f"{kind}:{name}@{version}")
        if not rows:
            close = difflib.get_close_matches(f"{r.kind}:{name}" if r.kind else name,
                                              self.catalog.names() if r.kind else
                                              [n.split(":", 1)[1] for n in self.catalog.names()], n=3)
            hint = f"did you mean {', '.join(close)}?" if close else "`labflow log` lists the records"
            raise NotFoundError(f"no record '{ref}' in store {self.root}; {hint}")
        kinds = {k for _, k in rows}
        if len(kinds) > 1:
            raise NotFoundError(f"'{ref}' names records of several kinds ({', '.join(sorted(kinds))}); "
                                f"write kind:{r.name}")
        return rows[0][0]

    def get(self, ref: str, kind: str | None = None) -> Record:
        """The record a reference names, with metadata migrated to the current schema.

        Parameters
        ----------
        ref
            Id, id prefix, or ``kind:name[@version|@latest]``.
        kind
            When given, refuse a record of another kind.
        """
        rid = self.resolve(ref)
        (rec,) = self.catalog.query("id=?", (rid,))
        if kind is not None and rec.kind != kind:
            raise SchemaError(f"record '{ref}' is {article(rec.kind)} {rec.kind} ({rec.ref}), but this needs "
                              f"{article(kind)} {kind} record")
        newest = self.schemas.current(rec.kind).version
        if rec.schema_version != newest:
            rec = Record(**{**rec.__dict__, "migrated": True,
                            "metadata": self.schemas.migrate(rec.kind, rec.schema_version,
                                                             dict(rec.metadata))})
        return rec

    def log(self, kind: str | None = None, name: str | None = None,
            since: dt.datetime | None = None) -> list[Record]:
        """Records in commit order, optionally only of one kind, name (glob) or after a time."""
        where, args = ["1"], []
        if kind:
            self.schemas.current(kind)
            where.append("kind=?")
            args.append(kind)
        if name:
            where.append("name GLOB ?")
            args.append(name)
        if since:
            if since.tzinfo is None:
                since = since.replace(tzinfo=dt.timezone.utc)
            where.append("created >= ?")
            args.append(since.astimezone(dt.timezone.utc).isoformat(timespec="microseconds"))
        return self.catalog.query(" AND ".join(where), tuple(args))

    def lineage(self, ref: str) -> dict[str, Any]:
        """The tree of parents of a record back to its raw inputs.

        Returns
        -------
        dict
            ``{"record": Record, "parents": [subtree, ...], "repeat": bool}``; a record reached a
            second time is marked ``repeat`` and not expanded again. A parent the store does not
            hold (imported without it, or lost) is ``{"record": None, "id": ..., "missing": True}``.
        """
        seen: set[str] = set()

        def tree(rid: str) -> dict[str, Any]:
            found = self.catalog.query("id=?", (rid,))
            if not found:
                return {"record": None, "id": rid, "parents": [], "repeat": False, "missing": True}
            (rec,) = found
            if rid in seen:
                return {"record": rec, "parents": [], "repeat": True}
            seen.add(rid)
            return {"record": rec, "parents": [tree(p) for p in rec.parents], "repeat": False}

        return tree(self.resolve(ref))

    def produced_by(self, rid: str) -> list[Record]:
        """The ``run`` records that list ``rid`` among their outputs."""
        return self.catalog.query(
            "kind='run' AND EXISTS (SELECT 1 FROM json_each(records.metadata, '$.outputs') "
            "WHERE json_each.value=?)", (rid,))

    # -- checking and repair ------------------------------------------------------------------
    def verify(self, progress: Callable[[Record], None] | None = None) -> VerifyReport:
        """Check every record's file against its content id and catalog entry; report the damaged.

        Checked per record: the file exists and is a labflow record; the content id recomputed
        from the array bytes and the header (kind, name, schema version, metadata, parents, each
        array's dtype, shape, units, pitch and origin) equals the stored id; each array's digest;
        version, created time and labflow version equal the catalog's; and every other attribute
        and object of the file (units, NeXus attributes, axis coordinates, interpretation) is
        exactly what the header implies, with nothing else in the file. Never raises for damage:
        each damaged record is reported with what is wrong.
        """
        report = VerifyReport()
        tracked = set()
        for rec in self.catalog.query():
            tracked.add(rec.path.resolve())
            report.checked += 1
            try:
                self._verify_one(rec)
            except IntegrityError as e:
                report.damaged.append(Problem(rec.id, rec.ref, " ".join(str(e).split())))
            except Exception as e:  # noqa: BLE001 - h5py reports damage as many exception types
                detail = " ".join(f"{type(e).__name__}: {e}".split())
                report.damaged.append(Problem(rec.id, rec.ref, f"file {rec.path} is unreadable "
                                                               f"({detail})"))
            if progress:
                progress(rec)
        report.untracked = sorted(str(p) for p in self.records_dir.rglob("*.h5")
                                  if p.resolve() not in tracked)
        return report

    def _verify_one(self, rec: Record) -> None:
        import h5py

        from labflow.store import audit, h5layout

        if not rec.path.is_file():
            raise IntegrityError(f"file {rec.path} is missing")
        header = h5layout.read_header(rec.path)
        if header["id"] != rec.id:
            raise IntegrityError(f"file holds record {str(header['id'])[:12]}, not {rec.short_id}")
        with h5py.File(rec.path, "r", locking=False) as f:
            audit.check_file(f, header)
            rid, digests = recompute_id(f[files.ENTRY], header)
        bad = [n for n, d in digests.items() if d != header["arrays"][n]["sha256"]]
        if bad:
            raise IntegrityError(f"array(s) {', '.join(bad)} changed since they were stored")
        if rid != rec.id:
            raise IntegrityError("header (metadata, parents, names or array declarations) changed "
                                 "since stored")
        for key in ("version", "created", "labflow_version"):
            if header[key] != getattr(rec, key):
                raise IntegrityError(f"@{key} is {str(header[key])[:40]!r} in the file, "
                                     f"{getattr(rec, key)!r} in the catalog")

    def rebuild(self) -> list[Problem]:
        """Make the catalog anew from the record files; returns files that could not be used.

        Unusable files are reported and left where they are; nothing is deleted.
        """
        from labflow.store import h5layout

        self._require_writable("rebuild the catalog")
        problems: list[Problem] = []
        with writer_lock(self.root / "writer.lock", self.lock_timeout_s):
            # first delete the files of unfinished batches; a catalog too damaged to say which
            # they are is what rebuild is for, so then every intact record file is entered
            with contextlib.suppress(StoreError, sqlite3.DatabaseError):
                self._recover()
            new = self.root / "catalog.sqlite.rebuild"
            new.unlink(missing_ok=True)
            catalog = Catalog(new, self.root, writable=True)
            catalog.create()
            headers = []
            for path in sorted(self.records_dir.rglob("*.h5")):
                try:
                    header = h5layout.read_header(path)
                    if path.stem != header["id"]:
                        raise IntegrityError(f"file name does not match its id {header['id'][:12]}")
                    headers.append((header, str(path.relative_to(self.root))))
                except IntegrityError as e:
                    problems.append(Problem(path.stem, str(path), str(e)))
            with catalog.connect() as con:
                for header, rel in sorted(headers, key=lambda h: h[0]["created"]):
                    try:
                        catalog.insert(con, header, rel)
                    except sqlite3.IntegrityError:
                        problems.append(Problem(header["id"], rel, "same kind, name and version as "
                                                "an older record; left out of the catalog"))
            os.replace(new, self.catalog.path)
            h5layout.fsync_dir(self.root)
            self._recover()
        return problems
