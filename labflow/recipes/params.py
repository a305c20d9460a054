"""Recipe parameters: a frozen dataclass per recipe, filled strictly from a TOML table.

Precedence is stated once: the dataclass defaults, then the recipe file, then ``--set`` flags on
the command line. Unknown keys are refused with the close matches; values are checked against the
field's type, and a ``Literal`` field lists its allowed values in the message.
"""

from __future__ import annotations

import dataclasses
import difflib
import types
import typing
from collections.abc import Mapping
from typing import Any, Literal, TypeVar, get_args, get_origin

from labflow.errors import InputError

P = TypeVar("P")


def _coerce(recipe: str, key: str, value: Any, hint: Any) -> Any:
    where = f"recipe '{recipe}' parameter '{key}'"
    origin, args = get_origin(hint), get_args(hint)
    if origin is Literal:
        if value not in args:
            raise InputError(f"{where} is {value!r}; allowed: {', '.join(map(repr, args))}")
        return value
    if origin in (typing.Union, types.UnionType):
        if value is None and type(None) in args:
            return None
        errors = []
        for arg in (a for a in args if a is not type(None)):
            try:
                return _coerce(recipe, key, value, arg)
            except InputError as e:
                errors.append(str(e))
        raise InputError(errors[0])
    if origin in (list, tuple):
        if not isinstance(value, list | tuple):
            raise InputError(f"{where} must be a list; got {value!r}")
        item = args[0] if args else Any
        return tuple(_coerce(recipe, f"{key}[{i}]", v, item) for i, v in enumerate(value))
    if hint is Any:
        return value
    if hint is float and isinstance(value, int) and not isinstance(value, bool):
        return float(value)
    if not isinstance(value, hint) or (hint is int and isinstance(value, bool)):
        raise InputError(f"{where} must be {hint.__name__}; got {value!r} ({type(value).__name__})")
    return value


def build_params(recipe: str, cls: type[P], *layers: Mapping[str, Any]) -> P:
    """Fill ``cls`` from mappings applied in order (later ones win), refusing unknown keys.

    Parameters
    ----------
    recipe
        Recipe name, for messages.
    cls
        A dataclass whose fields are the recipe's parameters (with defaults where optional).
    layers
        Mappings of parameter values: the recipe file's table, then command-line overrides.
    """
    fields = {f.name: f for f in dataclasses.fields(cls)}
    hints = typing.get_type_hints(cls)
    values: dict[str, Any] = {}
    for layer in layers:
        for key, value in layer.items():
            if key not in fields:
                close = difflib.get_close_matches(key, fields, n=1)
                hint = f"did you mean '{close[0]}'?" if close else f"known: {', '.join(fields)}"
                raise InputError(f"recipe '{recipe}' has no parameter '{key}'; {hint}")
            values[key] = _coerce(recipe, key, value, hints[key])
    missing = [n for n, f in fields.items() if n not in values and f.default is dataclasses.MISSING
               and f.default_factory is dataclasses.MISSING]
    if missing:
        raise InputError(f"recipe '{recipe}' needs parameter(s) {', '.join(missing)}; "
                         f"add them under [params] in the recipe file or with --set KEY=VALUE")
    return cls(**values)


def parse_overrides(pairs: list[str]) -> dict[str, Any]:
    """``["a=1", "b=x"]`` from ``--set`` flags to a dict, each value read as TOML (else a string)."""
    from labflow.compat import tomllib

    out: dict[str, Any] = {}
    for pair in pairs:
        key, sep, text = pair.partition("=")
        if not sep or not key.strip():
            raise InputError(f"--set {pair!r} must look like KEY=VALUE")
        try:
            out[key.strip()] = tomllib.loads(f"v = {text}")["v"]
        except tomllib.TOMLDecodeError:
            out[key.strip()] = text
    return out


def as_config(params: Any) -> dict[str, Any]:
    """The parameters as plain JSON data (tuples become lists), for the run record."""
    return {k: list(v) if isinstance(v, tuple) else v for k, v in dataclasses.asdict(params).items()}
