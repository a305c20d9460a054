"""The lithography models of Table S2 by name: ``build_model("neural", r=8)``."""

from __future__ import annotations

import difflib
from typing import Any

from labflow.errors import InputError
from labflow.litho.base import LithoModel
from labflow.litho.neural import Conventional, NearestUpsample, NeuralLitho
from labflow.litho.physical import PhysicalLitho

MODELS: dict[str, type[LithoModel]] = {
    cls.name: cls for cls in (Conventional, NearestUpsample, PhysicalLitho, NeuralLitho)
}


def model_names() -> list[str]:
    """Registered model names, sorted."""
    return sorted(MODELS)


def build_model(name: str, **options: Any) -> LithoModel:
    """Build a registered litho model; ``build_model(**model.config)`` rebuilds ``model``.

    Parameters
    ----------
    name : str
        One of :func:`model_names`.
    **options
        Constructor arguments of that model (see its class), checked against its type hints
        (:func:`labflow.validate.checked`).

    Returns
    -------
    LithoModel
    """
    if name not in MODELS:
        close = difflib.get_close_matches(name, MODELS, n=3)
        hint = f"did you mean {', '.join(repr(c) for c in close)}? " if close else ""
        raise InputError(f"unknown litho model {name!r}; {hint}known: {', '.join(model_names())}")
    return MODELS[name](**options)
