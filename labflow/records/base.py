"""What every typed record kind shares: metadata to fields and back, schema checks, stored arrays.

A kind is a frozen dataclass whose fields are exactly the properties of its schema
(``data_schema/<kind>.v<N>.json``), named as in the metadata and typed: pairs of metres as
``tuple[float, float]``, lists as tuples, nested objects as small dataclasses, free-form objects
(``extra``, ``metrics``, ``config``) as plain mappings. :meth:`RecordKind.to_metadata` and
:meth:`RecordKind.from_metadata` both check the metadata against the kind's newest schema, so an
object that exists is one the store accepts; :meth:`RecordKind.from_record` brings an older record up
to date first (:mod:`labflow.store.migrations`) and refuses one whose grid pitch is stated twice with
two values.
"""

from __future__ import annotations

import dataclasses
import functools
import types
import typing
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from typing import Any, ClassVar, TypeVar, Union

from labflow.errors import IntegrityError, SchemaError, article
from labflow.store.record import ArrayInfo, Record
from labflow.store.schema import SchemaRegistry

if typing.TYPE_CHECKING:
    import numpy as np

    from labflow.store.store import Array

K = TypeVar("K", bound="RecordKind")


@functools.lru_cache(maxsize=1)
def schemas() -> SchemaRegistry:
    """The schemas shipped with labflow (``labflow.data_schema``), read once."""
    return SchemaRegistry()


@dataclass(frozen=True)
class StoredArray:
    """One array of a stored record, read only when asked: whole, by tiles or by region.

    Attributes
    ----------
    record
        The record that holds it.
    name
        The array's name in the record.
    """

    record: Record
    name: str

    @property
    def info(self) -> ArrayInfo:
        """Shape, dtype, units, digest and grid of the array as stored."""
        return self.record._info(self.name)

    @property
    def shape(self) -> tuple[int, ...]:
        """Number of samples along each axis."""
        return self.info.shape

    @property
    def units(self) -> str:
        """SI unit string of the values (``"m"``, ``"1"``, ...)."""
        return self.info.units

    def read(self) -> np.ndarray:
        """The whole array in memory (:meth:`labflow.store.Record.read`)."""
        return self.record.read(self.name)

    def tiles(self, tile: tuple[int, ...]) -> Iterator[tuple[tuple[slice, ...], np.ndarray]]:
        """``(index, block)`` in tiles of at most ``tile`` samples; memory bounded by one tile."""
        return self.record.tiles(self.name, tile)

    def region(self, index: tuple[slice, ...]) -> np.ndarray:
        """The block ``index``; only the chunks it overlaps are read."""
        return self.record.region(self.name, index)


def _is_dataclass_type(t: Any) -> bool:
    return isinstance(t, type) and dataclasses.is_dataclass(t)


def to_json(value: Any) -> Any:
    """A field value as JSON-like metadata: tuples as lists, nested dataclasses as objects."""
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return {f.name: to_json(getattr(value, f.name)) for f in dataclasses.fields(value)
                if getattr(value, f.name) is not None}
    if isinstance(value, (tuple, list)):
        return [to_json(v) for v in value]
    if isinstance(value, Mapping):
        return {str(k): to_json(v) for k, v in value.items()}
    return value


def from_json(hint: Any, value: Any) -> Any:
    """A JSON-like ``value`` as the type ``hint`` says (the inverse of :func:`to_json`)."""
    origin = typing.get_origin(hint)
    if origin in (Union, types.UnionType):
        options = [a for a in typing.get_args(hint) if a is not type(None)]
        return None if value is None else from_json(options[0], value)
    if origin is tuple:
        args = typing.get_args(hint)
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(from_json(args[0], v) for v in value)
        return tuple(from_json(a, v) for a, v in zip(args, value, strict=True))
    if _is_dataclass_type(hint):
        return from_fields(hint, value)
    if hint is float:
        return value if isinstance(value, int) and not isinstance(value, bool) else float(value)
    if origin in (dict, Mapping) or hint in (dict, Mapping):
        return dict(value)
    return value


def from_fields(cls: type[Any], data: Mapping[str, Any]) -> Any:
    """An instance of dataclass ``cls`` from a mapping of its field names (missing: the default).

    Raises
    ------
    SchemaError
        When ``data`` lacks a field that has no default.
    """
    hints = typing.get_type_hints(cls)
    fields = [f for f in dataclasses.fields(cls) if f.init]
    missing = [f.name for f in fields if f.name not in data and f.default is dataclasses.MISSING
               and f.default_factory is dataclasses.MISSING]
    if missing:
        raise SchemaError(f"{cls.__name__} needs {', '.join(missing)}, which the metadata lacks")
    names = {f.name for f in fields}
    return cls(**{k: from_json(hints[k], v) for k, v in data.items() if k in names})


@dataclass(frozen=True)
class RecordKind:
    """Base of the typed record kinds; see the module docstring.

    Class attributes
    ----------------
    KIND
        The record kind (the schema's file name stem).
    GRIDS
        ``{array name: metadata pitch field}`` for arrays stored on a grid whose pitch the
        metadata also states; :meth:`from_record` refuses a record where the two differ, and
        :meth:`grid_array` writes both from the one field.
    NULLABLE
        Fields the schema lets be ``null``: written as ``null`` when ``None`` (other ``None`` fields
        are left out of the metadata).
    """

    KIND: ClassVar[str]
    GRIDS: ClassVar[Mapping[str, str]] = {}
    NULLABLE: ClassVar[frozenset[str]] = frozenset()

    @property
    def record(self) -> Record:
        """The stored record this object was read from (:meth:`from_record`).

        Raises
        ------
        SchemaError
            For an object made in memory, not read from a store.
        """
        rec = self.__dict__.get("_record")
        if rec is None:
            raise SchemaError(f"this {self.KIND} was made in memory, not read from a store; it has no "
                              f"stored arrays")
        return rec

    @property
    def ref(self) -> str:
        """The stored record's ``kind:name@version``."""
        return self.record.ref

    @property
    def id(self) -> str:
        """The stored record's content id."""
        return self.record.id

    @property
    def short_id(self) -> str:
        """The first 12 hex digits of the stored record's id."""
        return self.record.short_id

    @property
    def name(self) -> str:
        """The stored record's human name."""
        return self.record.name

    def array(self, name: str) -> StoredArray:
        """Array ``name`` of the stored record (read when asked)."""
        self.record._info(name)
        return StoredArray(self.record, name)

    def has_array(self, name: str) -> bool:
        """Whether the stored record holds an array ``name``."""
        return name in self.record.arrays

    # -- metadata -----------------------------------------------------------------------------
    def to_metadata(self) -> dict[str, Any]:
        """The record's metadata, JSON-like, checked against the kind's newest schema.

        Raises
        ------
        SchemaError
            Naming the field and what is wrong.
        """
        md = {f.name: to_json(getattr(self, f.name)) for f in dataclasses.fields(self)
              if getattr(self, f.name) is not None or f.name in self.NULLABLE}
        schemas().validate_metadata(self.KIND, md)
        return md

    @classmethod
    def from_metadata(cls: type[K], metadata: Mapping[str, Any]) -> K:
        """The object of metadata valid under the kind's newest schema.

        Raises
        ------
        SchemaError
            When the metadata does not match the schema.
        """
        schemas().validate_metadata(cls.KIND, metadata)
        return cls._build(metadata)

    @classmethod
    def _build(cls: type[K], metadata: Mapping[str, Any]) -> K:
        return typing.cast(K, from_fields(cls, metadata))

    @classmethod
    def from_record(cls: type[K], rec: Record) -> K:
        """The object of a stored record, its metadata migrated to the newest schema and checked.

        Raises
        ------
        SchemaError
            For a record of another kind, or metadata the schema refuses.
        IntegrityError
            When a grid pitch stated both in the metadata and on an array differs.
        """
        if rec.kind != cls.KIND:
            raise SchemaError(f"{rec.ref} is {article(rec.kind)} {rec.kind} record, but this needs "
                              f"{article(cls.KIND)} {cls.KIND} record")
        metadata = dict(rec.metadata)
        newest = schemas().current(rec.kind).version
        if rec.schema_version != newest and not rec.migrated:
            metadata = schemas().migrate(rec.kind, rec.schema_version, metadata)
        try:
            obj = cls.from_metadata(metadata)
        except SchemaError as e:
            raise SchemaError(f"{rec.ref} ({rec.short_id}): {e}") from None
        object.__setattr__(obj, "_record", rec)
        obj._check_grids(rec)
        return obj

    def grids(self) -> Mapping[str, str]:
        """``{array name: metadata pitch field}`` of this record (:attr:`GRIDS` by default)."""
        return self.GRIDS

    def grid_array(self, name: str, data: np.ndarray, units: str,
                   origin: tuple[float, float] | None = None) -> Array:
        """Array ``name`` to store, its pitch taken from the metadata field that states it.

        Parameters
        ----------
        name
            An array of :meth:`grids`.
        data, units
            The numbers and their SI unit string.
        origin
            Position of sample [0, 0], metres (see :class:`labflow.store.Array`).
        """
        from labflow.store.store import Array

        return Array(data, units, pitch=getattr(self, self.grids()[name]), origin=origin)

    def _check_grids(self, rec: Record) -> None:
        for name, key in self.grids().items():
            info = rec.arrays.get(name)
            stated = getattr(self, key)
            if info is None or info.pitch is None or stated is None:
                continue
            if tuple(info.pitch) != tuple(stated):
                raise IntegrityError(
                    f"{rec.ref} ({rec.short_id}) contradicts itself: metadata {key} is "
                    f"{list(stated)} m but array '{name}' has pitch {list(info.pitch)} m; "
                    f"re-make the record from its source")
