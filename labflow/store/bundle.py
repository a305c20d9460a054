"""Bundles: one self-describing HDF5 file that carries records, their lineage and schemas to another store.

::

    /                     @format=labflow-bundle  @bundle_format=1  @created  @labflow_version
                          @order (JSON: ids, parents before children)  @lineage (JSON: [child, parent])
    /records/<id>         each record's /entry group, as in its record file
    /schemas              @<kind>.v<N> = the JSON Schema text each record was written with

A bundle holds the records asked for and all their ancestors, so it imports into an empty store.
Ids survive the trip: they are content hashes, recomputed and checked on import.

A bundle from outside is untrusted. Import reads it in a child process (a crash of the HDF5
library there cannot take the store with it) and checks every record before it stores any: the
objects are exactly the declared arrays (no links, no external or virtual storage, nothing
undeclared), shapes and dtypes are as declared, names, metadata and arrays pass the rules of
:meth:`Store.put`, ``created`` is an ISO 8601 time with a zone, parents are in the bundle or the
store, and each id recomputed from the copied values equals the bundle's. Only the declared
arrays are copied, by value, into new record files written as ``put`` writes them; then all
records enter the catalog in one transaction.
"""

from __future__ import annotations

import datetime as dt
import json
import math
import os
import re
import sys
from collections.abc import Collection, Sequence
from pathlib import Path
from typing import Any

import h5py

from labflow import __version__
from labflow.child_process import ask_child
from labflow.errors import InputError, IntegrityError, LabflowError, StoreError, reason
from labflow.store import audit, h5layout
from labflow.store.hashing import row_bands
from labflow.store.record import ENTRY
from labflow.store.store import Store, now_utc
from labflow.store.writer import BAND_BYTES, RecordWriter

BUNDLE_FORMAT = 1
_ID = re.compile(r"^[0-9a-f]{64}$")


def export_bundle(store: Store, refs: Sequence[str], path: Path, force: bool = False,
                  portable: bool = False, have: Collection[str] = ()) -> list[str]:
    """Write the records ``refs`` name, with all their ancestors, to the bundle file ``path``.

    Parameters
    ----------
    store
        The store to export from.
    refs
        References of the records to export.
    path
        The bundle file; written under a temporary name and renamed, so it is whole or absent.
    force
        Replace an existing file, only where it is a labflow bundle (never a folder or another file:
        :func:`labflow.outputs.check_output`). Where ``path`` lies is the caller's to check: the
        ``export-bundle`` command refuses the store and anything inside it, while labflow itself
        stages bundles in the store's ``tmp/`` (``labflow serve``) and its ``demo/`` folder.
    portable
        Compress with gzip (readable by any HDF5 tool) instead of the store's codec.
    have
        Ids the receiving store holds: left out, and so are their ancestors (a store holds the
        ancestors of every record it holds), so the bundle carries only what the receiver lacks.

    Returns
    -------
    list of str
        The ids written, parents before children.
    """
    from labflow.outputs import BUNDLE, check_output

    path = Path(path)
    check_output(path, BUNDLE, force=force)
    order: list[str] = []

    def visit(rid: str) -> None:
        if rid in order or rid in have:
            return
        for parent in store.get(rid).parents:
            visit(parent)
        order.append(rid)

    for ref in refs:
        visit(store.resolve(ref))
    records = [store.get(rid) for rid in order]
    codec = "gzip" if portable else store.codec
    tmp = path.with_name(f".{path.name}.{os.getpid()}.part")
    try:
        with h5py.File(tmp, "w", locking=False) as b:
            b.attrs.update(format="labflow-bundle", bundle_format=BUNDLE_FORMAT, created=now_utc(),
                           labflow_version=__version__, NX_class="NXroot",
                           order=json.dumps(order),
                           lineage=json.dumps([[r.id, p] for r in records for p in r.parents]))
            group = b.create_group("records")
            schemas = b.create_group("schemas")
            for rec in records:
                with h5py.File(rec.path, "r", locking=False) as f:
                    _copy_entry(f[ENTRY], group.create_group(rec.id), codec)
                schema = store.schemas.get(rec.kind, rec.schema_version)
                schemas.attrs[f"{rec.kind}.v{rec.schema_version}"] = schema.path.read_text()
        h5layout.fsync_file(tmp)
        os.replace(tmp, path)
    except OSError as e:
        raise StoreError(f"writing bundle {path} failed: {reason(e)}; no bundle was written") from e
    finally:
        tmp.unlink(missing_ok=True)
    return order


def _copy_entry(source: h5py.Group, dest: h5py.Group, codec: str) -> None:
    """Copy a record's entry by value, its arrays recompressed with ``codec``."""
    header = h5layout.header_from_attrs(source.attrs)
    for name, info in header["arrays"].items():
        src = source[name]["data"]
        pitch, origin = info.get("pitch"), info.get("origin")
        ds = h5layout.create_array(dest, name, src.shape, src.dtype, info["units"],
                                   tuple(pitch) if pitch else None,
                                   tuple(origin) if origin else None, src.chunks, codec)
        for band in row_bands(src.shape, BAND_BYTES, src.dtype.itemsize):
            if src.size:
                ds[band] = src[band]
        for key, value in src.attrs.items():
            ds.attrs[key] = value
    for key, value in source.attrs.items():
        dest.attrs[key] = value


# -- import -----------------------------------------------------------------------------------
def import_bundle(store: Store, path: Path) -> tuple[list[str], list[str]]:
    """Add the records of a bundle to ``store``; checks every record before adding any.

    Returns
    -------
    (imported, already_present)
        Ids added, and ids the store already had.

    Raises
    ------
    InputError
        When the file is not a labflow bundle, or any record in it is malformed, damaged, of an
        unknown schema version, holds anything it does not declare, or refers to a parent that
        neither the bundle nor the store holds. Nothing is imported then.
    """
    store._require_writable(f"import {path}")
    if not Path(path).is_file():
        raise InputError(f"bundle file {path} does not exist; give a file made by `labflow export-bundle`")
    staged = _stage_in_child(store, Path(path))
    stored: list[str] = []
    store.commit_files(staged, stored)
    ids = [h["id"] for h, _ in staged]
    return [i for i in ids if i in stored], [i for i in ids if i not in stored]


READER = [sys.executable, "-m", "labflow.store.bundle_reader"]


def read_timeout_s(size_bytes: int) -> float:
    """How long the child may read a bundle: a minute, plus a second per 20 MB (a generous disk rate).

    The HDF5 library can loop forever on some damaged files; past this the read is given up.
    """
    return 60.0 + size_bytes / 20e6


def _stage_in_child(store: Store, path: Path) -> list[tuple[dict[str, Any], Path]]:
    """Run :func:`stage_bundle` in a child process (:mod:`labflow.store.bundle_reader`).

    A crash of the HDF5 library on a damaged file ends only the child, and a hang of it is ended
    after :func:`read_timeout_s`; its temporary files are named with ``prefix`` and removed here,
    whatever happened to it.
    """
    prefix = f"{os.getpid()}-bundle{os.urandom(4).hex()}-"
    request = {"root": str(store.root), "path": str(path.resolve()), "prefix": prefix,
               "schemas": [str(f) for f in store.schemas.folders]}
    staged: list[tuple[dict[str, Any], Path]] = []
    try:
        reply = ask_child(READER, request, read_timeout_s(path.stat().st_size), f"bundle {path}",
                          "the HDF5 library", "the file is damaged; nothing was imported")
        staged = [(header, Path(tmp)) for header, tmp in reply["staged"]]
        return staged
    finally:
        if not staged:
            for part in store.tmp_dir.glob(f"{prefix}*.part"):
                part.unlink(missing_ok=True)


def stage_bundle(store: Store, path: Path) -> list[tuple[dict[str, Any], Path]]:
    """Check every record of a bundle and copy each into a temporary record file.

    Returns
    -------
    list of (header, temporary file)
        Parents before children, ready for :meth:`Store.commit_files`.

    Raises
    ------
    InputError
        At the first problem; every temporary file made so far is deleted.
    """
    staged: list[tuple[dict[str, Any], Path]] = []
    try:
        try:
            b = h5py.File(path, "r", locking=False)
        except OSError as e:
            raise InputError(f"{path} is not an HDF5 file ({reason(e)}); give a file made by "
                             f"`labflow export-bundle`") from e
        with b:
            order = _check_root(b, path)
            ids = set(order)
            for rid in order:
                where = f"bundle {path}, record {rid[:12]}"
                try:
                    header, tmp = _stage_record(store, b["records"], rid, where, ids,
                                                {h["id"] for h, _ in staged})
                except LabflowError as e:
                    raise InputError(f"{where}: {e}; nothing was imported") from e
                staged.append((header, tmp))
    except BaseException as e:
        for _, tmp in staged:
            tmp.unlink(missing_ok=True)
        if isinstance(e, Exception) and not isinstance(e, LabflowError):
            # h5py turns damage deep in a file into KeyError, RuntimeError, TypeError, ...
            detail = " ".join(f"{type(e).__name__}: {e}".split())
            raise InputError(f"bundle {path} is damaged ({detail}); nothing was imported") from e
        raise
    return staged


def _check_root(b: h5py.File, path: Path) -> list[str]:
    """The bundle's ``order``, after checking the root's format, attributes and members."""
    what = f"bundle {path}"
    if _attr(b, "format") != "labflow-bundle":
        raise InputError(f"{path} is not a labflow bundle (no format=labflow-bundle attribute)")
    version = _attr(b, "bundle_format")
    if not isinstance(version, int) or isinstance(version, bool) or version < 1:
        raise InputError(f"{what} has bundle_format {version!r}; expected {BUNDLE_FORMAT}")
    if version > BUNDLE_FORMAT:
        raise InputError(f"{what} has bundle format {version}, newer than this labflow "
                         f"({BUNDLE_FORMAT}); upgrade labflow")
    try:
        order = json.loads(_attr(b, "order"))
    except (TypeError, ValueError) as e:
        raise InputError(f"{what}: @order is not a JSON list of record ids ({e})") from None
    if not isinstance(order, list) or not all(isinstance(i, str) and _ID.match(i) for i in order) \
            or len(set(order)) != len(order):
        raise InputError(f"{what}: @order must be a JSON list of distinct 64-hex-digit record ids")
    try:
        audit._only(audit._members(b, ""), {"records", "schemas"}, f"{what} /")
        records = b["records"]
        if not isinstance(records, h5py.Group):
            raise IntegrityError(f"{what} /records is not a group")
        names = audit._members(records, "/records")
    except IntegrityError as e:
        raise InputError(f"{e}; nothing was imported") from None
    unlisted = sorted(set(names) - set(order))
    if unlisted:
        raise InputError(f"{what}: /records/{unlisted[0][:40]} is not listed in @order; "
                         f"nothing was imported")
    absent = [i for i in order if i not in names]
    if absent:
        raise InputError(f"{what}: @order lists record {absent[0][:12]} that /records lacks; "
                         f"nothing was imported")
    return order


def _attr(obj: h5py.HLObject, key: str) -> Any:
    """An attribute as a plain Python value (``None`` where absent)."""
    if key not in obj.attrs:
        return None
    value = obj.attrs[key]
    if isinstance(value, bytes):
        return value.decode()
    return value.item() if hasattr(value, "item") and getattr(value, "ndim", 1) == 0 else value


def _check_header(entry: h5py.Group, rid: str) -> dict[str, Any]:
    """The header of a bundle record, every field of the type and form a record has."""
    header: dict[str, Any] = {}
    for key in h5layout.HEADER_PLAIN:
        value = _attr(entry, key)
        if value is None:
            raise IntegrityError(f"header lacks @{key}")
        header[key] = value
    for key in h5layout.HEADER_JSON:
        try:
            header[key] = json.loads(_attr(entry, key) or "")
        except (TypeError, ValueError):
            raise IntegrityError(f"header @{key} is not JSON") from None
    for key in ("id", "kind", "name", "created", "labflow_version"):
        if not isinstance(header[key], str):
            raise IntegrityError(f"header @{key} is not a string")
    for key in ("version", "schema_version"):
        if not isinstance(header[key], int) or isinstance(header[key], bool):
            raise IntegrityError(f"header @{key} is not an integer")
    if header["id"] != rid:
        raise IntegrityError(f"header names id {header['id'][:12]!r}, filed under {rid[:12]}")
    try:
        created = dt.datetime.fromisoformat(header["created"])
    except ValueError:
        raise IntegrityError(f"created {header['created'][:40]!r} is not an ISO 8601 time") from None
    if created.tzinfo is None:
        raise IntegrityError(f"created {header['created']!r} has no time zone")
    if len(header["labflow_version"]) > 64 or not header["labflow_version"].isprintable():
        raise IntegrityError("header @labflow_version is not a version string")
    if not isinstance(header["metadata"], dict):
        raise IntegrityError("metadata is not a JSON object")
    parents = header["parents"]
    if not isinstance(parents, list) or not all(isinstance(p, str) and _ID.match(p) for p in parents):
        raise IntegrityError("parents is not a list of record ids")
    arrays = header["arrays"]
    if not isinstance(arrays, dict):
        raise IntegrityError("arrays is not a JSON object")
    for name, info in arrays.items():
        _check_array_info(name, info)
    return header


def _check_array_info(name: str, info: Any) -> None:
    where = f"array {name[:40]!r}"
    if not isinstance(info, dict) or set(info) != {"dtype", "shape", "units", "sha256", "pitch", "origin"}:
        raise IntegrityError(f"{where}: declaration must have dtype, shape, units, sha256, pitch, origin")
    if not isinstance(info["dtype"], str) or not isinstance(info["units"], str) \
            or not isinstance(info["sha256"], str):
        raise IntegrityError(f"{where}: dtype, units and sha256 must be strings")
    shape = info["shape"]
    if not isinstance(shape, list) or not all(isinstance(n, int) and not isinstance(n, bool)
                                              and 0 <= n for n in shape):
        raise IntegrityError(f"{where}: shape {str(shape)[:40]} is not a list of sizes")
    for key in ("pitch", "origin"):
        v = info[key]
        if v is not None and (not isinstance(v, list) or len(v) != 2 or not all(
                isinstance(x, int | float) and not isinstance(x, bool) and math.isfinite(x) for x in v)):
            raise IntegrityError(f"{where}: {key} must be null or two finite numbers in metres")


def _stage_record(store: Store, records: h5py.Group, rid: str, where: str, bundle_ids: set[str],
                  staged_ids: set[str]) -> tuple[dict[str, Any], Path]:
    entry = records[rid]
    if not isinstance(entry, h5py.Group):
        raise IntegrityError("is not a group")
    header = _check_header(entry, rid)
    audit.walk_entry(entry, header["arrays"], f"/records/{rid[:12]}")
    for parent in header["parents"]:
        if parent not in staged_ids and not store.catalog.query("id=?", (parent,)):
            place = "comes after it in the bundle" if parent in bundle_ids else \
                "is in neither the bundle nor the store"
            raise IntegrityError(f"parent {parent[:12]} {place}")
    store.schemas.get(header["kind"], header["schema_version"])
    w = RecordWriter(store, header["kind"], header["name"], header["metadata"], header["parents"],
                     schema_version=header["schema_version"])
    try:
        for name, info in sorted(header["arrays"].items()):
            src = entry[name]["data"]
            pitch, origin = info["pitch"], info["origin"]
            sink = w.create_array(name, tuple(info["shape"]), info["dtype"], info["units"],
                                  pitch=tuple(pitch) if pitch else None,
                                  origin=tuple(origin) if origin else None,
                                  chunks=src.chunks)
            if src.size:
                for band in row_bands(src.shape, BAND_BYTES, src.dtype.itemsize):
                    try:
                        block = src[band]
                    except (OSError, ValueError, RuntimeError) as e:
                        raise IntegrityError(f"array {name!r} is unreadable ({e})") from None
                    sink[band] = block
        sealed = w.seal()
    except BaseException:
        w.abort()
        raise
    if sealed["id"] != rid or sealed["arrays"] != header["arrays"]:
        w.tmp_path.unlink(missing_ok=True)
        raise IntegrityError("does not match its id")
    sealed["created"], sealed["labflow_version"] = header["created"], header["labflow_version"]
    return sealed, w.tmp_path
