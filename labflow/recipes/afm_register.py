"""Recipe ``afm.register``: an AFM scan resampled onto its layout's grid, with the transform found."""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Annotated

from labflow.choices import Motion
from labflow.errors import InputError
from labflow.recipes._runtime.runner import RunContext
from labflow.records import AfmScan, Layout
from labflow.store import Array
from labflow.validate import FRACTION, Range


@dataclass(frozen=True)
class Params:
    """Parameters. ``motion``: the ECC model; homography matched the real scans best.

    ``upsample`` > 1 resamples the scan onto a grid finer than the layout (pitch / upsample), for
    litho models that predict at a finer output pitch. ``drift`` adds a per-line correction
    along the slow-scan axis (kept only where it raises the
    correlation); ``min_ncc`` is the correlation below which the registration counts as failed.
    """

    scan: str
    layout: str
    motion: Motion = "homography"
    drift: bool = False
    max_scale_error: Annotated[float, FRACTION] = 0.08
    min_ncc: Annotated[float, Range(-1, 1)] = 0.5
    upsample: int = 1  # sample the scan on a grid this many times finer than the layout's


def run(ctx: RunContext, p: Params) -> None:
    """Register the scan to the layout (coarse NCC search, then ECC) and store it on the layout grid."""
    scan = AfmScan.from_record(ctx.input(p.scan, "afm_scan"))  # missing records are refused before cv2
    layout = Layout.from_record(ctx.input(p.layout, "layout"))
    import numpy as np

    from labflow.afm.register import overlay, register, sample_on_layout, sample_on_layout_bytes
    from labflow.recipes._runtime.params import require_memory

    heights = scan.require_height("register a height channel (m)")
    info = layout.gray.info
    if info.pitch is None:
        raise InputError(f"{layout.ref}: its gray array has no pitch; re-import the layout with --pitch")
    require_memory(f"afm.register of {layout.ref} ({info.shape[0]} x {info.shape[1]} px) at upsample "
                   f"{p.upsample}", sample_on_layout_bytes(heights.shape, (info.shape[0], info.shape[1]),
                                                          p.upsample, p.drift), "lower upsample")
    gray = layout.gray.read().astype(np.float64)
    z = heights.read()
    result = register(z, gray, scan.pitch_m, layout.pitch_m,
                      motion=p.motion, drift=p.drift, max_scale_error=p.max_scale_error,
                      min_ncc=p.min_ncc)
    if not result:
        raise InputError(f"registering {scan.ref} to {layout.ref} failed: {result.message}")
    on = sample_on_layout(z, result, gray.shape, info.pitch, info.origin, p.upsample)
    ctx.progress("registered", 1.0)
    registration = {
        "layout": layout.id, "matrix_scan_px_to_layout_px": np.asarray(result.matrix).tolist(),
        "convention": "x = column, y = row, pixel centres at integers",
        "ncc": float(result.ncc), "residual": float(result.residual), "overlap": float(result.overlap),
        "method": result.method, "k90": int(result.k90), "mirror": bool(result.mirror),
        "polarity": int(result.polarity), "scale": float(result.scale),
        "coarse_ncc": float(result.coarse_ncc), "message": result.message, "upsample": p.upsample}
    registered = replace(scan, pitch_m=on.pitch, registration=registration)
    ctx.put("afm_scan", f"{scan.name}-on-{layout.name}"[:128], registered.to_metadata(),
            {"height": registered.grid_array("height", on.height, "m", origin=on.origin),
             "valid": registered.grid_array("valid", on.valid, "1", origin=on.origin),
             "overlay": Array(overlay(gray, on.coarse, result.polarity), "1")},
            parents=[scan.id, layout.id])
