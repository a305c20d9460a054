"""Recipe ``afm.level``: a new ``afm_scan`` version with levelling steps applied and recorded."""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Any

from labflow.errors import InputError
from labflow.recipes._runtime.runner import RunContext
from labflow.records import AfmScan
from labflow.store import Array


@dataclass(frozen=True)
class Params:
    """Parameters. Each step is ``name`` or ``name:key=value,key=value`` (values read as TOML).

    Steps: :data:`labflow.choices.LevelStepName`, each with the parameters of its class in
    :mod:`labflow.afm.level`; all are checked when the parameters are, before any work.
    """

    scan: str
    steps: tuple[str, ...] = ("row_align", "plane", "zero_reference")

    def __post_init__(self) -> None:
        from labflow.afm.level import Step

        for text in self.steps:
            Step.from_dict(parse_step(text))


def parse_step(text: str) -> dict[str, Any]:
    """``"polynomial:order=2"`` to ``{"name": "polynomial", "order": 2}``."""
    from labflow.recipes._runtime.params import parse_overrides

    name, _, args = text.partition(":")
    if not name.strip():
        raise InputError(f"levelling step {text!r} has no name")
    return {"name": name.strip(), **parse_overrides([a for a in args.split(",") if a])}


def run(ctx: RunContext, p: Params) -> None:
    """Level a scan: apply the steps in order, store the result with the steps in its provenance."""
    from labflow.afm.level import Step, level

    scan = AfmScan.from_record(ctx.input(p.scan, "afm_scan"))
    stored = scan.require_height("only height channels (m) are levelled")
    steps = [Step.from_dict(parse_step(s)) for s in p.steps]
    heights = stored.read()
    z, provenance = level(heights, steps)
    info = stored.info
    # stored at the precision of the scan levelled (float32 stays float32); the vendor file stays
    # in the scan's afm_source ancestor, never copied
    arrays = {"height": Array(z.astype(heights.dtype, copy=False), "m", pitch=info.pitch,
                              origin=info.origin)}
    levelled = replace(scan, levelling=(*(scan.levelling or ()), *provenance))
    ctx.put("afm_scan", scan.name, levelled.to_metadata(), arrays, parents=[scan.id])
