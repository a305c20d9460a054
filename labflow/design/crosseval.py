"""Cross-evaluation of designs under litho models (supplement Table S2): design with A, evaluate with B.

Each design (heights on the shared design grid) is simulated through each evaluation model's
:class:`~labflow.design.forward.DesignForward` and scored by the PSNR of its intensity in the
target's window. Rows are evaluation models and columns design models, as the paper's table.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import torch

from labflow.design.forward import DesignForward
from labflow.design.losses import psnr
from labflow.errors import InputError


@dataclass(frozen=True)
class CrossTable:
    """PSNR (dB) of every design (column) under every evaluation model (row)."""

    rows: list[str]
    columns: list[str]
    psnr_db: list[list[float]]

    def value(self, row: str, column: str) -> float:
        """PSNR of design ``column`` evaluated under ``row``, dB."""
        return self.psnr_db[self.rows.index(row)][self.columns.index(column)]

    def column_best(self, column: str) -> str:
        """The evaluation model under which design ``column`` scores highest."""
        scores = [self.value(r, column) for r in self.rows]
        return self.rows[max(range(len(scores)), key=scores.__getitem__)]

    def to_json(self) -> dict[str, Any]:
        """``{"rows": [...], "columns": [...], "psnr_db": [[...]]}``."""
        return {"rows": list(self.rows), "columns": list(self.columns), "psnr_db": self.psnr_db}


def cross_evaluate(designs: Mapping[str, torch.Tensor], evaluators: Mapping[str, DesignForward],
                   target: torch.Tensor) -> CrossTable:
    """The PSNR of each design under each evaluation model.

    Parameters
    ----------
    designs : mapping of str to torch.Tensor
        Column name → (H, W) design heights, metres, all on one design grid.
    evaluators : mapping of str to DesignForward
        Row name → forward model, all for that design pitch.
    target : torch.Tensor
        (h, w) target intensity; its window must fit every evaluator's output grid.

    Returns
    -------
    CrossTable
    """
    shapes = {tuple(h.shape) for h in designs.values()}
    pitches = {f.design_pitch for f in evaluators.values()}
    if len(shapes) != 1 or len(pitches) != 1:
        raise InputError(f"cross-evaluation needs designs of one shape on one design pitch; got shapes "
                         f"{sorted(shapes)} and pitches {sorted(pitches)} m")
    table = []
    with torch.no_grad():
        for forward in evaluators.values():
            row = []
            for heights in designs.values():
                intensity = forward.intensity(heights, (target.shape[-2], target.shape[-1]))
                row.append(psnr(intensity, target.to(intensity.dtype).expand_as(intensity)).mean().item())
            table.append(row)
    return CrossTable(list(evaluators), list(designs), table)
