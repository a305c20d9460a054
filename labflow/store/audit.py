"""Check that a record's HDF5 objects are exactly those its header declares, and nothing else.

Two uses: a bundle from outside is walked before anything of it is read (no links, no external
or virtual storage, no object the header does not declare, shapes and dtypes as declared), and
``verify`` compares every attribute and axis coordinate of a stored record with what
:mod:`labflow.store.h5layout` writes for its header. The header itself (kind, name, metadata,
parents, each array's dtype, shape, units, pitch and origin) is covered by the content id; what is
checked here is derived from it, so a record that passes both is exactly the record that was
written. Every check raises :class:`IntegrityError` naming the object and what is wrong.
"""

from __future__ import annotations

from collections.abc import Mapping
from collections.abc import Set as AbstractSet
from typing import Any

import h5py
import numpy as np

from labflow.errors import IntegrityError
from labflow.store import h5layout

_LAYOUTS = {h5py.h5d.COMPACT, h5py.h5d.CONTIGUOUS, h5py.h5d.CHUNKED}
ENTRY_ATTRS = {"NX_class", "default", *h5layout.HEADER_PLAIN, *h5layout.HEADER_JSON}


def expected_members(info: Mapping[str, Any]) -> set[str]:
    """The objects of one array's group: ``data``, plus ``y`` and ``x`` for an image on a grid."""
    return {"data", "y", "x"} if info.get("pitch") is not None else {"data"}


def _members(group: h5py.Group, where: str) -> list[str]:
    """Names in ``group``, refusing any link that is not a plain (hard) link."""
    names = list(group.keys())
    for name in names:
        link = group.get(name, getlink=True)
        if isinstance(link, h5py.ExternalLink):
            raise IntegrityError(f"{where}/{name} is an external link to {link.filename}:{link.path}; "
                                 f"records hold their data by value")
        if not isinstance(link, h5py.HardLink):
            raise IntegrityError(f"{where}/{name} is a soft link; records hold their data by value")
    return names


def _only(names: list[str], allowed: set[str], where: str) -> None:
    extra = sorted(set(names) - allowed)
    if extra:
        raise IntegrityError(f"{where} holds undeclared object(s) {', '.join(map(repr, extra[:3]))}")
    missing = sorted(allowed - set(names))
    if missing:
        raise IntegrityError(f"{where} lacks {', '.join(map(repr, missing))}")


def _plain_dataset(obj: Any, where: str) -> h5py.Dataset:
    if not isinstance(obj, h5py.Dataset):
        raise IntegrityError(f"{where} is a {type(obj).__name__}, not a dataset")
    dcpl = obj.id.get_create_plist()
    if dcpl.get_external_count():
        raise IntegrityError(f"{where} keeps its data in external file(s); records hold their data "
                             f"by value")
    if dcpl.get_layout() not in _LAYOUTS:
        raise IntegrityError(f"{where} is a virtual dataset; records hold their data by value")
    return obj


def walk_entry(entry: h5py.Group, arrays: Mapping[str, Mapping[str, Any]], where: str) -> None:
    """Refuse an entry whose objects are not exactly the declared arrays (by value, as declared).

    Parameters
    ----------
    entry
        A record's entry group (``/entry`` of a record file, ``/records/<id>`` of a bundle).
    arrays
        The header's ``arrays``: ``{name: {"dtype", "shape", "pitch", ...}}``.
    where
        How messages name the entry.
    """
    _only(_members(entry, where), set(arrays), where)
    for name, info in arrays.items():
        group = entry[name]
        gwhere = f"{where}/{name}"
        if not isinstance(group, h5py.Group):
            raise IntegrityError(f"{gwhere} is not a group")
        _only(_members(group, gwhere), expected_members(info), gwhere)
        ds = _plain_dataset(group["data"], f"{gwhere}/data")
        shape = tuple(info["shape"])
        if ds.shape != shape:
            raise IntegrityError(f"{gwhere}/data has shape {list(ds.shape)}, declared {list(shape)}")
        stored = ds.dtype.newbyteorder("<") if ds.dtype.byteorder == ">" else ds.dtype
        if stored.str != info["dtype"]:
            raise IntegrityError(f"{gwhere}/data has dtype {stored.str}, declared {info['dtype']}")
        for axis, label in ((-2, "y"), (-1, "x")):
            if label in expected_members(info):
                coord = _plain_dataset(group[label], f"{gwhere}/{label}")
                if coord.shape != (shape[axis],):
                    raise IntegrityError(f"{gwhere}/{label} has shape {list(coord.shape)}, "
                                         f"declared {[shape[axis]]}")


def _text(value: Any) -> Any:
    if isinstance(value, bytes):
        return value.decode()
    if isinstance(value, np.ndarray):
        return [_text(v) for v in value.tolist()]
    if isinstance(value, np.generic):
        return value.item()
    return value


def _attrs(obj: h5py.HLObject, expected: Mapping[str, Any], where: str,
           also: AbstractSet[str] = frozenset()) -> None:
    keys = set(obj.attrs.keys())
    extra = sorted(keys - set(expected) - also)
    if extra:
        raise IntegrityError(f"{where} has unexpected attribute(s) {', '.join(map(repr, extra[:3]))}")
    for key, want in expected.items():
        if key not in keys:
            raise IntegrityError(f"{where} lacks attribute @{key}")
        got = _text(obj.attrs[key])
        if got != want:
            raise IntegrityError(f"{where} @{key} is {str(got)[:40]!r}, should be {str(want)[:40]!r}")


def check_file(f: h5py.File, header: Mapping[str, Any]) -> None:
    """Compare every attribute and axis coordinate of a record file with what its header implies.

    Parameters
    ----------
    f
        The record file, open for reading.
    header
        Its header as read from ``/entry`` (whose own fields the content id covers).
    """
    _attrs(f, {"labflow_format": h5layout.FORMAT_VERSION, "NX_class": "NXroot",
               "default": h5layout.ENTRY}, "/")
    _only(_members(f, ""), {h5layout.ENTRY}, "/")
    entry = f[h5layout.ENTRY]
    where = f"/{h5layout.ENTRY}"
    arrays = header["arrays"]
    walk_entry(entry, arrays, where)
    expected: dict[str, Any] = {"NX_class": "NXentry"}
    if arrays:
        default = _text(entry.attrs.get("default"))
        if default not in arrays:
            raise IntegrityError(f"{where} @default is {str(default)[:40]!r}, not one of its arrays")
    _attrs(entry, expected, where, also=ENTRY_ATTRS - {"default"} | ({"default"} if arrays else set()))
    for name, info in arrays.items():
        group, gwhere = entry[name], f"{where}/{name}"
        ndim, pitch = len(info["shape"]), info.get("pitch")
        axes = ["."] * ndim
        if pitch is not None:
            axes[-2:] = ["y", "x"]
        _attrs(group, {"NX_class": "NXdata", "signal": "data", "axes": axes}, gwhere)
        data_attrs = {"units": info["units"], "sha256": info["sha256"]}
        if pitch is not None and ndim == 2:
            data_attrs["interpretation"] = "image"
        _attrs(group["data"], data_attrs, f"{gwhere}/data")
        if pitch is None:
            continue
        origin = info.get("origin") or (0.0, 0.0)
        for axis, label in ((-2, "y"), (-1, "x")):
            coord = group[label]
            _attrs(coord, {"units": "m"}, f"{gwhere}/{label}")
            want = h5layout.axis_values(tuple(pitch), tuple(origin), axis, info["shape"][axis])
            got = coord[()]
            if got.dtype != want.dtype or not np.array_equal(got, want):
                bad = int(np.argmax(got != want)) if got.shape == want.shape else 0
                raise IntegrityError(f"{gwhere}/{label} axis coordinates differ from the declared "
                                     f"pitch and origin (first at index {bad})")
