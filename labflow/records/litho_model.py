"""``litho_model``: a trained lithography model (architecture, weights, pitches)."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, ClassVar

from labflow.records.base import RecordKind

if TYPE_CHECKING:
    import numpy as np


@dataclass(frozen=True)
class LithoModel(RecordKind):
    """A litho model: layout heights on the input grid → heights on the output grid.

    Attributes
    ----------
    model
        The model's kind (``neural``, ``physical``, ...).
    config
        Its settings; ``config["model"]`` rebuilds the architecture.
    input_pitch_m, output_pitch_m
        Sample spacing (dy, dx) of its input and output, metres.
    upsample_ratio
        Output samples per input sample along each axis.
    metrics, training, extra
        Figures of merit, how it was trained, free-form notes.
    """

    KIND: ClassVar[str] = "litho_model"

    model: str
    config: Mapping[str, Any]
    input_pitch_m: tuple[float, float]
    output_pitch_m: tuple[float, float]
    upsample_ratio: int
    metrics: Mapping[str, Any] | None = None
    training: Mapping[str, Any] | None = None
    extra: Mapping[str, Any] | None = None

    @property
    def architecture(self) -> Mapping[str, Any]:
        """The keyword arguments of :func:`labflow.litho.registry.build_model`."""
        return self.config["model"]

    def weights(self) -> dict[str, np.ndarray]:
        """The state-dict tensors, by parameter name (arrays ``w.<name>``)."""
        return {k[2:]: self.record.read(k) for k in self.record.arrays if k.startswith("w.")}
