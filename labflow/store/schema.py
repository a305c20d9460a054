"""JSON Schemas of record kinds: loading, validation on write, and migration of older versions.

Each kind has one file per schema version in ``data_schema/`` (``<kind>.v<N>.json``). The file is a
JSON Schema (draft 2020-12) for the record's metadata plus an ``x-labflow`` block that states the
arrays the kind holds: dtype kinds, number of dimensions, allowed units and whether NaN/Inf are
refused; ``array_named_by`` (``{"field": "quantity", "default": "height"}``) requires the data
array to be named by a metadata field. The highest version is the one new records are written
with; a record of an older version is brought up to date on read by the migrations registered
for its kind (:mod:`labflow.store.migrations` unless others are given to the registry).
``jsonschema`` is imported when metadata is first validated, not to read records.
"""

from __future__ import annotations

import importlib.util
import json
import re
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from labflow.errors import SchemaError

if TYPE_CHECKING:
    import jsonschema

_FILE = re.compile(r"^(?P<kind>[a-z_]+)\.v(?P<version>\d+)\.json$")

Migration = Callable[[dict[str, Any]], dict[str, Any]]


@dataclass(frozen=True)
class ArrayRule:
    """What a kind allows for one array (``None`` in a field means anything goes)."""

    required: bool = False
    ndim: tuple[int, ...] | None = None
    dtype: tuple[str, ...] | None = None
    units: tuple[str, ...] | None = None
    finite: bool = False

    @classmethod
    def from_json(cls, d: Mapping[str, Any]) -> ArrayRule:
        tup = lambda v: None if v is None else tuple(v)  # noqa: E731
        return cls(bool(d.get("required", False)), tup(d.get("ndim")), tup(d.get("dtype")),
                   tup(d.get("units")), bool(d.get("finite", False)))


@dataclass(frozen=True)
class KindSchema:
    """One version of one record kind's schema."""

    kind: str
    version: int
    metadata: dict[str, Any]
    arrays: dict[str, ArrayRule]
    other_arrays: ArrayRule | None
    path: Path
    array_named_by: dict[str, str] | None = None
    named_choices: tuple[str, ...] = ()
    """Where ``array_named_by`` is set: the values its field may take (the field's ``enum``)."""

    def rule(self, array: str) -> ArrayRule | None:
        """The rule for ``array``, or ``None`` where the kind holds no such array."""
        return self.arrays.get(array, self.other_arrays)


_FORMS = {"^[0-9a-f]{64}$": "64 lower-case hex digits (a sha256)",
          "^[RGB]{4}$": "four of the letters R, G, B (a Bayer pattern such as RGGB)"}


def _plain(error: jsonschema.exceptions.ValidationError) -> str:
    """jsonschema's message, with a pattern said in words rather than as a regular expression."""
    if error.validator == "pattern":
        form = _FORMS.get(error.validator_value, "of the form the schema gives")
        return f"{error.instance!r} must be {form}"
    return error.message


def _path_text(path: Any) -> str:
    out = "metadata"
    for part in path:
        out += f"[{part}]" if isinstance(part, int) else f".{part}"
    return out


def _shipped() -> Path:
    """The folder of the JSON Schemas installed with labflow (the package ``labflow.data_schema``)."""
    spec = importlib.util.find_spec("labflow.data_schema")
    assert spec is not None and spec.origin is not None, "labflow.data_schema is part of labflow"
    return Path(spec.origin).parent


def _migrations() -> dict[tuple[str, int], Migration]:
    from labflow.store.migrations import MIGRATIONS

    return MIGRATIONS


@dataclass
class SchemaRegistry:
    """All versions of all kinds found in the given folders, plus their migrations."""

    folders: tuple[Path, ...] = ()
    migrations: dict[tuple[str, int], Migration] = field(default_factory=lambda: dict(_migrations()))
    _schemas: dict[str, dict[int, KindSchema]] = field(default_factory=dict, init=False)

    def __post_init__(self) -> None:
        if not self.folders:
            self.folders = (_shipped(),)
        for folder in self.folders:
            for path in sorted(Path(folder).glob("*.json")):
                m = _FILE.match(path.name)
                if not m:
                    continue
                doc = json.loads(path.read_text())
                xl = doc.pop("x-labflow")
                other = xl.get("other_arrays") or None
                named = xl.get("array_named_by")
                schema = KindSchema(
                    kind=m["kind"], version=int(m["version"]), metadata=doc,
                    arrays={k: ArrayRule.from_json(v) for k, v in xl.get("arrays", {}).items()},
                    other_arrays=ArrayRule.from_json(other) if other else None, path=path,
                    array_named_by=named,
                    named_choices=tuple(doc["properties"][named["field"]]["enum"]) if named else ())
                self._schemas.setdefault(schema.kind, {})[schema.version] = schema

    @property
    def kinds(self) -> list[str]:
        """Names of all known record kinds."""
        return sorted(self._schemas)

    def current(self, kind: str) -> KindSchema:
        """The newest schema of ``kind``."""
        versions = self._versions(kind)
        return versions[max(versions)]

    def get(self, kind: str, version: int) -> KindSchema:
        """One stored version of ``kind``'s schema."""
        versions = self._versions(kind)
        if version not in versions:
            raise SchemaError(f"{kind} schema version {version} is unknown to this labflow "
                              f"(it knows {sorted(versions)}); upgrade labflow to read this record")
        return versions[version]

    def _versions(self, kind: str) -> dict[int, KindSchema]:
        if kind not in self._schemas:
            import difflib
            close = difflib.get_close_matches(kind, self.kinds, n=1)
            hint = f"did you mean '{close[0]}'?" if close else f"known kinds: {', '.join(self.kinds)}"
            raise SchemaError(f"unknown record kind '{kind}'; {hint}")
        return self._schemas[kind]

    def validate_metadata(self, kind: str, metadata: Mapping[str, Any],
                          version: int | None = None) -> KindSchema:
        """Check a record's metadata against the schema of ``kind`` (the newest by default).

        Raises
        ------
        SchemaError
            Naming the kind, the field path and what is wrong.
        """
        import jsonschema

        schema = self.current(kind) if version is None else self.get(kind, version)
        error = jsonschema.exceptions.best_match(
            jsonschema.Draft202012Validator(schema.metadata).iter_errors(metadata))
        if error is not None:
            raise SchemaError(f"{kind} record rejected: {_path_text(error.absolute_path)}: "
                              f"{_plain(error)}")
        return schema

    def check_array(self, kind: str, name: str, dtype_kind: str, ndim: int, units: str,
                    version: int | None = None) -> ArrayRule:
        """Check one array's dtype kind letter, number of dimensions and units; return its rule."""
        schema = self.current(kind) if version is None else self.get(kind, version)
        rule = schema.rule(name)
        where = f"{kind} record rejected: array '{name}'"
        if rule is None:
            raise SchemaError(f"{where} is not part of a {kind} "
                              f"(allowed: {', '.join(sorted(schema.arrays)) or 'none'})")
        if rule.dtype is not None and dtype_kind not in rule.dtype:
            raise SchemaError(f"{where} has dtype kind '{dtype_kind}', allowed {list(rule.dtype)}")
        if rule.ndim is not None and ndim not in rule.ndim:
            raise SchemaError(f"{where} has {ndim} dimensions, allowed {list(rule.ndim)}")
        if rule.units is not None and units not in rule.units:
            raise SchemaError(f"{where} has units '{units}', allowed {list(rule.units)}")
        return rule

    def validate(self, kind: str, metadata: Mapping[str, Any],
                 arrays: Mapping[str, tuple[str, int, str]], version: int | None = None) -> KindSchema:
        """Check metadata and every array of a record against the schema of ``kind``.

        Parameters
        ----------
        kind
            Record kind.
        metadata
            The record's metadata (JSON-like).
        arrays
            ``{name: (dtype kind letter, ndim, units)}`` for each array of the record.
        version
            Schema version to check against; the newest when omitted.
        """
        schema = self.validate_metadata(kind, metadata, version)
        for name, rule in schema.arrays.items():
            if rule.required and name not in arrays:
                raise SchemaError(f"{kind} record rejected: array '{name}' is required "
                                  f"(it has {sorted(arrays) or 'no arrays'})")
        if schema.array_named_by:
            key, default = schema.array_named_by["field"], schema.array_named_by["default"]
            want = metadata.get(key, default)
            choices = schema.named_choices
            others = sorted(a for a in arrays if a in choices and a != want)
            if want not in arrays or others:
                raise SchemaError(f"{kind} record rejected: its {key} is {want!r}, so its data "
                                  f"array must be '{want}' and no other of {', '.join(choices)} "
                                  f"(it has {sorted(arrays) or 'no arrays'})")
        for name, (dkind, ndim, units) in arrays.items():
            self.check_array(kind, name, dkind, ndim, units, version)
        return schema

    def migrate(self, kind: str, version: int, metadata: dict[str, Any]) -> dict[str, Any]:
        """Bring metadata stored under ``version`` of ``kind`` up to the newest version."""
        self.get(kind, version)
        newest = self.current(kind).version
        while version < newest:
            step = self.migrations.get((kind, version))
            if step is None:
                raise SchemaError(f"no migration of {kind} records from schema v{version} to "
                                  f"v{version + 1}; this labflow cannot read them")
            metadata = step(metadata)
            version += 1
        return metadata
