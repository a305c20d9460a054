"""Recipe parameters: a frozen dataclass per recipe, filled strictly from a TOML table.

Precedence is stated once: the dataclass defaults, then the recipe file, then ``--set`` flags on
the command line. Everything is checked before anything runs, by :mod:`labflow.validate` (the one
validation idiom of labflow: its docstring states the type and range rules). Unknown keys are
refused with the close match and the allowed keys; a ``Literal`` field lists its allowed values.
A recipe whose ``Params`` has a ``memory_bytes()`` method is also refused when that estimate of its
peak memory exceeds the memory this machine has available (``MemAvailable`` of ``/proc/meminfo``,
else its physical memory; :func:`available_memory_bytes`); the message says how much it would need.
A size known only from the inputs (a target image's side) is checked the same way in ``run``,
before anything of that size is allocated (:func:`require_memory`).

A new recipe follows the idiom in its ``Params``:

- units in the field names (``distance_m``, ``crop_px``): a float ``*_m`` is a positive length, a
  ``*pitch_m`` a pitch in [1 pm, 1 m], and a default of 0 lets 0 mean "not set";
- a choice is a ``Literal`` defined once in :mod:`labflow.choices`, used by the library, the
  recipe and the CLI help (``choices_text``);
- any other range as ``Annotated[float, Range(...)]`` (``labflow.validate.POSITIVE``, ``FRACTION``);
- rules across fields in ``__post_init__``, after ``check_fields(self, ...)`` where the class is
  also built directly in Python (``litho.train``'s ``Params`` derives from ``TrainConfig`` so);
- no range checks by hand in ``run``: ``run`` checks only what needs the inputs (records, files).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from typing import Any, TypeVar

from labflow.errors import InputError
from labflow.machine import available_memory_bytes  # tests replace it here to fix the figure
from labflow.validate import fill

P = TypeVar("P")


def require_memory(what: str, need: float, hint: str = "choose a coarser pitch or a smaller size") -> None:
    """Refuse a computation whose estimated peak memory ``need`` (bytes) exceeds what is available.

    Raises
    ------
    InputError
        One line: what, the memory it would need and what this machine has available.
    """
    have = available_memory_bytes()
    if need > have:
        raise InputError(f"{what} would need {_size(need)} of memory; this machine has {_size(have)} "
                         f"available; {hint}")


def check_memory(recipe: str, params: Any, share: float = 1.0) -> None:
    """Refuse parameters whose ``memory_bytes()`` estimate (times ``share``, this machine's part of a
    run sharded over several) exceeds the memory available."""
    estimate = getattr(params, "memory_bytes", None)
    if estimate is not None:
        require_memory(f"recipe '{recipe}' with these parameters", estimate() * share)


def _size(nbytes: float) -> str:
    for unit, scale in (("PB", 1e15), ("TB", 1e12), ("GB", 1e9), ("MB", 1e6)):
        if nbytes >= scale:
            return f"{nbytes / scale:.3g} {unit}"
    return f"{nbytes:.0f} bytes"


def build_params(recipe: str, cls: type[P], *layers: Mapping[str, Any], share: float = 1.0) -> P:
    """Fill ``cls`` from mappings applied in order (later ones win), refusing unknown keys.

    Parameters
    ----------
    recipe
        Recipe name, for messages.
    cls
        A dataclass whose fields are the recipe's parameters (with defaults where optional).
    layers
        Mappings of parameter values: the recipe file's table, then command-line overrides.
    share
        The part of the run's memory this machine holds (its ranks of a sharded run: local / all).
    """
    params = fill(f"recipe '{recipe}'", cls, *layers,
                  ask="; add them under [params] in the recipe file or with --set KEY=VALUE")
    check_memory(recipe, params, share)
    return params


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
