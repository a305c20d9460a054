"""Library objects from stored input records, shared by the recipes (which import no other recipe).

Each function checks that a record is what the recipe needs (kind, calibration type), turns its
metadata and arrays into the library object, and notes every record it reads as an input of the
run (:meth:`RunContext.input`). The maths stays in the library modules they call.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from labflow.errors import InputError, article
from labflow.recipes._runtime.runner import RunContext
from labflow.store import Record

if TYPE_CHECKING:
    import numpy as np
    import torch

    from labflow.capture.raw import RawFrame
    from labflow.design.forward import LithoStage
    from labflow.litho.base import LithoModel
    from labflow.litho.contrast_curve import ContrastCurve
    from labflow.optics.materials import Material


def material_from_record(rec: Record) -> Material:
    """The Cauchy or Sellmeier model stored in a ``dispersion`` calibration record."""
    from labflow.records import Material

    return Material.from_record(rec).material()


def resolve_material(ctx: RunContext, name: str) -> Material:
    """A preset material by name, or the model of a ``calibration`` record (noted as a run input)."""
    from labflow.optics import get_material

    if ":" in name or "@" in name:
        return material_from_record(ctx.input(name, "calibration"))
    return get_material(name)


def contrast_curve(ctx: RunContext, ref: str) -> tuple[ContrastCurve, Record]:
    """The contrast curve of a ``calibration`` record, and the record; refuses other calibrations."""
    from labflow.records import ContrastCurve as CurveRecord

    cal = ctx.input(ref, "calibration")
    return CurveRecord.from_record(cal).curve(), cal


def writer_levels(ctx: RunContext, calibration: str, max_height: float, n_levels: int,
                  level_height: float) -> torch.Tensor:
    """Depths (m) the writer can write up to ``max_height``: the invertible levels of a
    contrast-curve record ``calibration``, else ``n_levels`` linear levels of ``level_height``
    (:func:`labflow.design.forward.writable_levels`)."""
    from labflow.design.forward import writable_levels

    if calibration:
        curve, cal = contrast_curve(ctx, calibration)
        return writable_levels(max_height, curve, curve_name=cal.ref)
    return writable_levels(max_height, n_levels=n_levels, level_height=level_height)


def depth_source(ctx: RunContext, layout: Record) -> tuple[float | None, ContrastCurve | None, str]:
    """How a layout's levels become depth: its ``level_height_m``, or its contrast-curve parent.

    Returns ``(level_height, curve, what)``, one of the first two None, ``what`` naming the mapping
    for messages; a curve's calibration record is noted as an input of the run. Check the levels
    with ``curve.require_in_range`` (whole layout or its tiles), then map them with
    :func:`labflow.litho.written.written_depth`, whole or tile by tile.

    Raises
    ------
    InputError
        If the layout says neither.
    """
    from labflow.records import Calibration, Layout

    step = Layout.from_record(layout).level_height_m
    if step:
        return float(step), None, layout.ref
    for parent in layout.parents:
        rec = ctx.store.get(parent)
        if rec.kind == "calibration" and Calibration.from_record(rec).calibration_type == "contrast_curve":
            curve, cal = contrast_curve(ctx, rec.id)
            return None, curve, f"{layout.ref} through {cal.ref}"
    raise InputError(f"{layout.ref} has neither level_height_m nor a contrast-curve parent, so the depth it "
                     f"writes is unknown; import it with --level-height, or make it through a calibration "
                     f"with layout.from-design")


def written_depth(ctx: RunContext, layout: Record) -> np.ndarray:
    """Depth (m) the whole layout writes, in memory (:func:`depth_source`, then
    :func:`labflow.litho.written.written_depth`).

    Raises
    ------
    InputError
        If the layout says neither a level height nor a curve, or has gray levels outside the
        curve's calibrated range.
    """
    from labflow.litho.written import written_depth as depth_of

    step, curve, where = depth_source(ctx, layout)
    gray = layout.read("gray")
    if curve is not None:
        curve.require_in_range(gray, where)
    return depth_of(gray, step, curve)


def frame_from_record(rec: Record) -> RawFrame:
    """The :class:`~labflow.capture.raw.RawFrame` of a ``psf_capture`` or dark/white ``calibration``."""
    from labflow.records import Calibration, PsfCapture

    if rec.kind == "psf_capture":
        return PsfCapture.from_record(rec).frame()
    if rec.kind == "calibration":
        return Calibration.from_record(rec).frame()
    raise InputError(f"{rec.ref} is not a RAW capture or a dark/white reference")


def load_litho_model(record: Record) -> LithoModel:
    """Rebuild the trained model of a ``litho_model`` record, weights loaded, in eval mode.

    Parameters
    ----------
    record : Record
        Written by ``litho.train``: ``config.model`` rebuilds the architecture, arrays ``w.<name>``
        hold the state-dict tensors.

    Returns
    -------
    LithoModel
        Layout heights (B, 1, H, W) in metres → heights (B, 1, rH, rW) in metres.
    """
    import torch

    from labflow.litho.registry import build_model
    from labflow.records import LithoModel as ModelRecord

    if record.kind != "litho_model":
        raise InputError(f"{record.ref} is {article(record.kind)} {record.kind}, but this needs a "
                         f"litho_model record")
    stored = ModelRecord.from_record(record)
    model = build_model(**stored.architecture)
    model.load_state_dict({k: torch.from_numpy(v) for k, v in stored.weights().items()})
    return model.eval()


def litho_stage(ctx: RunContext, ref: str, design_pitch: float) -> LithoStage:
    """The litho model of a ``litho_model`` record and its pitches; none: conventional at the design pitch."""
    from labflow.design.forward import LithoStage
    from labflow.litho.neural import Conventional

    if not ref:
        return LithoStage(Conventional(), design_pitch, design_pitch, "conventional")
    from labflow.records import LithoModel as ModelRecord

    rec = ctx.input(ref, "litho_model")
    stored = ModelRecord.from_record(rec)
    pin, pout = stored.input_pitch_m, stored.output_pitch_m
    if pin[0] != pin[1] or pout[0] != pout[1]:
        raise InputError(f"{rec.ref} has non-square pitches {list(pin)} → {list(pout)} m; a design needs "
                         f"square ones")
    return LithoStage(load_litho_model(rec), pin[0], pout[0], rec.ref)
