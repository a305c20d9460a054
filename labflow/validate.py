"""Typed parameters, checked one way: recipe ``Params``, training configs, levelling steps, models.

Parameters are the fields of a frozen dataclass (or the keyword arguments of a constructor), and
their type hints say what a value may be:

- ``float``, ``int``, ``bool``, ``str``: that type (any number for a float, any whole number
  such as 8.0 for an int, numpy scalars for Python numbers; never a bool for a number);
- a ``Literal`` (from :mod:`labflow.choices`): one of its values, and the message lists them;
- ``tuple[X, ...]`` (any length) or ``tuple[X, Y]`` (that length), from a list or a tuple;
- ``X | None``: ``None`` or an ``X``;
- ``Annotated[X, Range(...)]``: an ``X`` within that range (:data:`POSITIVE`, :data:`FRACTION`,
  :data:`PITCH` ...); ``Annotated[int, OneOf(values)]``: one of those values, where a ``Literal``
  would make callers' plain ``int`` variables a type error.

Numbers without a ``Range`` follow rules stated once here:

- every float is finite (TOML's ``inf`` and ``nan`` are refused);
- a length (named ``*_m``) is positive; where the default is 0, zero is allowed too (it means
  "not set": the caller picks the value); a pitch (named ``*pitch_m``) is a :data:`PITCH`;
- an integer is at least 1, or at least 0 where the default is 0 (any where the default is < 0);
- an integer is at most :data:`MAX_COUNT` (2**31 - 1: no count, size or number of steps of a lab
  recipe is larger; a larger one is a slip, and it would overflow the index types of numpy and
  torch before any memory estimate could refuse it), unless its ``Range`` states an upper bound;
  by name: a ``seed`` is in 0..2**63 - 1 (what numpy's and torch's generators take), a byte count
  (``*_bytes``) at most 2**63 - 1, and gray ``levels`` at most :data:`MAX_LEVELS` (16-bit writers).

Sizes whose memory depends on several fields (a grid of ``n`` pixels at ``r`` times finer) are
checked against the machine's memory by the owner's ``memory_bytes()`` estimate
(:func:`labflow.recipes._runtime.params.check_memory`), after these rules.

Entry points, one coercer: :func:`fill` builds a dataclass from mappings (a recipe file, then
``--set`` flags), refusing unknown keys with the allowed ones; :func:`check_fields`, called from a
dataclass's ``__post_init__``, checks an object built directly in Python; :func:`check_options`
checks keyword arguments against a callable's signature, and :func:`checked` makes a constructor
do so (the litho models). Every refusal is an :class:`~labflow.errors.InputError` of one line
naming the owner, the key and the rule.
"""

from __future__ import annotations

import dataclasses
import difflib
import functools
import inspect
import math
import numbers
import types
import typing
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Annotated, Any, Literal, TypeVar, get_args, get_origin

from labflow.errors import InputError
from labflow.units import parse_length

T = TypeVar("T")
F = TypeVar("F", bound=Callable[..., Any])


@dataclass(frozen=True)
class Range:
    """Bounds of a number: ``Annotated[float, Range(0, 1, lo_open=True)]`` is 0 < x <= 1.

    Attributes
    ----------
    lo, hi : float
        Bounds, in the field's unit.
    lo_open, hi_open : bool
        Whether the bound itself is excluded.
    unit : str
        Unit of the value, for messages ("m").
    what : str
        What such a value is, for messages ("a pitch").
    """

    lo: float = -math.inf
    hi: float = math.inf
    lo_open: bool = False
    hi_open: bool = False
    unit: str = ""
    what: str = ""
    text: str = ""

    def describe(self) -> str:
        """The rule in words: ``text`` if given, else "> 0", "in [0, 1)", "in [1e-12, 1] m"."""
        unit = f" {self.unit}" if self.unit else ""
        if self.text:
            return self.text
        if math.isinf(self.hi):
            return f"{'>' if self.lo_open else '>='} {self.lo:g}{unit}"
        if math.isinf(self.lo):
            return f"{'<' if self.hi_open else '<='} {self.hi:g}{unit}"
        left, right = "(" if self.lo_open else "[", ")" if self.hi_open else "]"
        return f"in {left}{self.lo:g}, {self.hi:g}{right}{unit}"

    def check(self, where: str, value: float, zero_ok: bool = False) -> None:
        """Refuse a non-finite ``value`` or one outside the range (0 passes where ``zero_ok``)."""
        if not math.isfinite(value):
            raise InputError(f"{where} is {value!r}; it must be finite")
        below = value <= self.lo if self.lo_open else value < self.lo
        above = value >= self.hi if self.hi_open else value > self.hi
        if (below or above) and not (zero_ok and value == 0):
            unit = f" {self.unit}" if self.unit else ""
            rule = f"zero (not set) or {self.describe()}" if zero_ok else self.describe()
            raise InputError(f"{where} is {value!r}{unit}; {self.what or 'it'} must be {rule}")


@dataclass(frozen=True)
class OneOf:
    """Allowed values of a field typed by its base type: ``Annotated[int, OneOf((1, 2, 4))]``."""

    values: tuple[Any, ...]


POSITIVE = Range(0, lo_open=True, text="positive")
"""A positive number."""
FRACTION = Range(0, 1, lo_open=True, hi_open=True)
"""Strictly between 0 and 1."""
LENGTH = Range(0, lo_open=True, unit="m", what="a length", text="positive")
"""A positive length, metres."""
PITCH = Range(1e-12, 1.0, unit="m", what="a pitch", text="positive, from 1 pm to 1 m")
"""A sample spacing, metres: from 1 pm (finer than any AFM, writer or sensor pixel) to 1 m (no
lab grid is that coarse: a larger value is a unit slip, µm or nm typed as m)."""

MAX_COUNT = 2**31 - 1
"""The largest integer parameter without a stated upper bound (a count, a size in pixels, steps)."""
MAX_SEED = 2**63 - 1
"""The largest seed: numpy's ``default_rng`` and torch's ``manual_seed`` take 0..2**64 - 1."""
MAX_LEVELS = 65536
"""The most gray levels a writer has (16 bits; the DWL 66+ has 1024)."""

Pitch = Annotated[float, PITCH]
Length = Annotated[float, LENGTH]


def check_pitch(pitch: float | Sequence[float], where: str = "pitch", hint: str = "") -> tuple[float, ...]:
    """The one pitch check: each value a finite length in [1 pm, 1 m].

    Parameters
    ----------
    pitch : float or sequence of float
        One spacing or ``(dy, dx)``, metres.
    where : str
        What the pitch is, for the message ("--pitch", "grid pitch", "scan.tiff header").
    hint : str
        What to do about it, appended to the message.

    Returns
    -------
    tuple of float
        The spacings as floats, metres.

    Raises
    ------
    InputError
        Naming ``where``, the value in metres and the range.
    """
    values = (pitch,) if isinstance(pitch, numbers.Real) else tuple(typing.cast("Sequence[float]", pitch))
    tail = f"; {hint}" if hint else ""
    if not values or any(isinstance(v, bool) or not isinstance(v, numbers.Real) for v in values):
        raise InputError(f"{where} {pitch!r} must be one or two numbers (metres){tail}")
    try:
        for v in values:
            PITCH.check(where, float(v))
    except InputError as e:
        raise InputError(f"{e}{tail}") from None
    return tuple(float(v) for v in values)


def parse_pitch(text: str, what: str = "pitch") -> tuple[float, float]:
    """``"100nm"`` (square) or ``"100nm,120nm"`` (dy, dx) to metres.

    ``what`` names the value in errors (``--pitch``).
    """
    parts = [parse_length(p, what) for p in text.split(",")]
    if len(parts) not in (1, 2):
        raise InputError(f"{what} {text!r} must be one positive length or two (dy,dx), e.g. 100nm")
    check_pitch(parts, f"{what} {text!r}", "give it with its unit, e.g. 100nm")
    return (parts[0], parts[-1])


class _WrongType(InputError):
    """A value of another type than the hint's (in a union, another member may still take it)."""


def _rule(key: str) -> Range | None:
    """The range a float field gets from its name (the module docstring's rules)."""
    name = key.split("[")[0]
    return PITCH if name.endswith("pitch_m") else LENGTH if name.endswith("_m") else None


def _zero_ok(default: Any) -> bool:
    return default == 0 and not isinstance(default, bool)


def _int_floor(default: Any) -> int | None:
    if isinstance(default, int) and not isinstance(default, bool) and default < 0:
        return None
    return 0 if _zero_ok(default) else 1


def _int_ceiling(key: str) -> tuple[int, str]:
    """The largest value an integer field may take by its name, and what it is (for messages)."""
    name = key.split("[")[0]
    if name == "seed":
        return MAX_SEED, "a seed"
    if name.endswith("_bytes"):
        return MAX_SEED, "a byte count"
    if name == "levels":
        return MAX_LEVELS, "a writer's number of gray levels"
    return MAX_COUNT, "a count or size"


def coerce(where: str, value: Any, hint: Any, key: str = "", default: Any = dataclasses.MISSING,
           limit: Range | None = None) -> Any:
    """``value`` checked against the type ``hint`` and converted (int to float, list to tuple).

    Parameters
    ----------
    where : str
        What is being checked, for messages: "recipe 'x' parameter 'crop'".
    value
        The value given.
    hint
        The field's type hint (with ``Annotated`` extras).
    key : str
        The field's name: the naming rules of the module docstring apply to it.
    default
        The field's default: a default of 0 allows 0.
    limit : Range, optional
        An explicit range; replaces the naming rules.
    """
    origin, args = get_origin(hint), get_args(hint)
    if origin is Annotated:
        ranges = [m for m in hint.__metadata__ if isinstance(m, Range)]
        out = coerce(where, value, args[0], key, default, ranges[0] if ranges else limit)
        for allowed in (m.values for m in hint.__metadata__ if isinstance(m, OneOf)):
            if out not in allowed:
                raise InputError(f"{where} is {value!r}; allowed: {', '.join(map(repr, allowed))}")
        return out
    if origin is Literal:
        matches = [a for a in args if a == value and isinstance(a, bool) == isinstance(value, bool)]
        if not matches:
            raise InputError(f"{where} is {value!r}; allowed: {', '.join(map(repr, args))}")
        return matches[0]
    if origin in (typing.Union, types.UnionType):
        if value is None and type(None) in args:
            return None
        errors: list[InputError] = []
        for arg in (a for a in args if a is not type(None)):
            try:
                return coerce(where, value, arg, key, default, limit)
            except InputError as e:
                errors.append(e)
        # the value's own type's complaint (a range) over another type's "must be ..."
        raise next((e for e in errors if not isinstance(e, _WrongType)), errors[0])
    if origin in (list, tuple, Sequence):
        if not isinstance(value, list | tuple):
            raise _WrongType(f"{where} must be a list; got {value!r}")
        fixed = origin is tuple and args and args[-1] is not Ellipsis
        if fixed and len(value) != len(args):
            raise InputError(f"{where} must be a list of {len(args)}; got {len(value)} ({value!r})")
        items = args if fixed else (args[0] if args else Any,) * len(value)
        return tuple(coerce(f"{where}[{i}]", v, h, key, dataclasses.MISSING, limit)
                     for i, (v, h) in enumerate(zip(value, items)))
    if hint is Any:
        return value
    if isinstance(value, numbers.Real) and not isinstance(value, bool):  # numpy scalars too
        if hint is int and isinstance(value, numbers.Integral):
            value = int(value)
        elif hint is int and float(value).is_integer():  # a whole float (8.0); not inf or NaN
            value = int(float(value))
        elif hint is float:
            value = float(value)
    if not isinstance(value, hint) or (hint in (int, float) and isinstance(value, bool)):
        raise _WrongType(f"{where} must be {hint.__name__}; got {value!r} ({type(value).__name__})"
                         f"{_in_metres(key, value) if hint is float else ''}")
    if isinstance(value, float):
        (limit or _rule(key) or Range()).check(where, value, limit is None and _zero_ok(default))
    elif isinstance(value, int) and not isinstance(value, bool):
        floor = _int_floor(default)
        if limit is not None:
            limit.check(where, value)
        elif floor is not None and value < floor:
            raise InputError(f"{where} is {value}; it must be at least {floor}")
        ceiling, what = _int_ceiling(key)
        if value > ceiling and (limit is None or math.isinf(limit.hi)):
            raise InputError(f"{where} is {value}; {what} must be at most {ceiling}")
    return value


def _unknown(owner: str, noun: str, key: str, allowed: Sequence[str]) -> InputError:
    close = difflib.get_close_matches(key, allowed, n=1)
    hint = f"did you mean '{close[0]}'? " if close else ""
    return InputError(f"{owner} has no {noun} '{key}'; {hint}allowed: {', '.join(allowed) or 'none'}")


def fill(owner: str, cls: type[T], *layers: Mapping[str, Any], noun: str = "parameter",
         ask: str = "") -> T:
    """A dataclass ``cls`` filled from mappings applied in order (later ones win).

    Parameters
    ----------
    owner : str
        Whose parameters, for messages: "recipe 'litho.train'", "levelling step 'plane'".
    cls : type
        A dataclass; its fields are the allowed keys, their hints the rules.
    layers : mapping
        Values by field name, e.g. a recipe file's table, then command-line overrides.
    noun : str
        What a key is called in messages ("parameter", "option").
    ask : str
        How to give a missing value, appended to its message.

    Raises
    ------
    InputError
        For an unknown key (naming it and the allowed ones), a missing required one, or a value
        of the wrong type or out of range.
    """
    fields = {f.name: f for f in dataclasses.fields(cls)}  # type: ignore[arg-type]
    hints = typing.get_type_hints(cls, include_extras=True)
    values: dict[str, Any] = {}
    for layer in layers:
        for key, value in layer.items():
            if key not in fields:
                raise _unknown(owner, noun, key, list(fields))
            values[key] = coerce(f"{owner} {noun} '{key}'", value, hints[key], key, fields[key].default)
    missing = [n for n, f in fields.items() if n not in values and f.default is dataclasses.MISSING
               and f.default_factory is dataclasses.MISSING]
    if missing:
        raise InputError(f"{owner} needs {noun}(s) {', '.join(missing)}{ask}")
    return cls(**values)


def check_fields(obj: Any, owner: str, noun: str = "parameter") -> None:
    """Check (and convert in place) every field of a dataclass instance; for ``__post_init__``.

    A frozen dataclass calls ``check_fields(self, "training config")`` first thing in its
    ``__post_init__``; rules across fields follow it there.
    """
    hints = typing.get_type_hints(type(obj), include_extras=True)
    for f in dataclasses.fields(obj):
        value = getattr(obj, f.name)
        checked = coerce(f"{owner} {noun} '{f.name}'", value, hints[f.name], f.name, f.default)
        if checked is not value:
            object.__setattr__(obj, f.name, checked)


def check_options(owner: str, fn: Callable[..., Any], options: Mapping[str, Any],
                  noun: str = "option") -> dict[str, Any]:
    """Keyword arguments for ``fn`` checked against its signature and type hints.

    Returns
    -------
    dict
        The options, converted (int to float, list to tuple).
    """
    params = {n: p for n, p in inspect.signature(fn).parameters.items()
              if p.kind in (p.POSITIONAL_OR_KEYWORD, p.KEYWORD_ONLY) and n != "self"}
    hints = typing.get_type_hints(fn, include_extras=True)
    out = {}
    for key, value in options.items():
        if key not in params:
            raise _unknown(owner, noun, key, list(params))
        default = params[key].default
        out[key] = coerce(f"{owner} {noun} '{key}'", value, hints.get(key, Any), key,
                          dataclasses.MISSING if default is inspect.Parameter.empty else default)
    return out


def checked(owner: Callable[[Any], str], noun: str = "option") -> Callable[[F], F]:
    """Decorate an ``__init__`` so that the arguments given are checked by :func:`check_options`.

    ``owner(self)`` names the object in messages: ``@checked(lambda m: f"litho model {m.name!r}")``.
    Defaults are not checked (they are the code's own); the method receives the converted values.
    """
    def wrap(init: F) -> F:
        names = [n for n in inspect.signature(init).parameters][1:]

        @functools.wraps(init)
        def inner(self: Any, *args: Any, **kwargs: Any) -> Any:
            if len(args) > len(names):
                raise TypeError(f"{init.__qualname__} takes {len(names)} arguments; got {len(args)}")
            given = dict(zip(names, args)) | kwargs
            return init(self, **check_options(owner(self), init, given, noun))

        return typing.cast(F, inner)

    return wrap


def choices_text(choice: Any, last: str = "or") -> str:
    """The values of a ``Literal`` in words, for help texts: "mse or huber", "a, b or c"."""
    values = [str(v) for v in get_args(choice)]
    return values[0] if len(values) == 1 else f"{', '.join(values[:-1])} {last} {values[-1]}"


def _in_metres(key: str | None, value: object) -> str:
    """For a ``*_m`` parameter given a length with a unit (``"10mm"``): the number in metres to write."""
    if not (key and key.endswith("_m") and isinstance(value, str)):
        return ""
    try:
        metres = parse_length(value.replace(" ", ""))
    except InputError:
        return f"; it is in metres, e.g. {key}=0.01 for 10 mm"
    return f"; it is in metres: write {key}={metres:g}"


LARGEST_USUAL_SIDE_M = 0.1  # a DOE layout over 10 cm is not what a lab writes
LARGEST_USUAL_PITCH_M = 100e-6  # a writer pitch over 100 µm is a unit mistake more often than not


def warn_unusual_layout(what: str, shape: tuple[int, ...], pitch: float) -> None:
    """Warn where a legal layout is unlike a DOE: a side over 10 cm or a pitch over 100 µm.

    Parameters
    ----------
    what : str
        The layout, for the message.
    shape : tuple of int
        Rows and columns, px.
    pitch : float
        Writer pitch, metres.
    """
    import warnings

    from labflow.errors import LabflowWarning

    height, width = shape[0] * pitch, shape[1] * pitch
    if max(height, width) > LARGEST_USUAL_SIDE_M or pitch > LARGEST_USUAL_PITCH_M:
        warnings.warn(f"{what} is {height * 100:.3g} cm x {width * 100:.3g} cm ({shape[0]} x {shape[1]} px "
                      f"at a {pitch * 1e6:.4g} µm pitch); DOE layouts are under 10 cm with pitches under "
                      f"100 µm: check the pitch's unit (1um, not 1mm)", LabflowWarning, stacklevel=2)
