"""Recipe ``simulate.psf``: the point-spread function of a layout's replica, by BL-ASM propagation.

The layout is read, and the intensity written, in strips of rows: memory stays within about
``working_memory_bytes`` whatever the layout's size (:mod:`labflow.optics.streaming`). The padded
spectrum is held in memory when it fits in half of that, else in a scratch file in the store's
``tmp/`` for the length of the run.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from labflow.errors import InputError
from labflow.recipes._runtime.inputs import depth_source, resolve_material
from labflow.recipes._runtime.runner import RunContext
from labflow.records import Layout, Simulation


@dataclass(frozen=True)
class Params:
    """Parameters (SI units). ``aperture_diameter_m`` 0 means the whole layout is open.

    ``working_memory_bytes`` is the working memory of the propagation (one strip of rows or columns and
    its transforms); the run needs this plus the interpreter's own.
    """

    layout: str
    distance_m: float
    wavelengths_m: tuple[float, ...] = field(default=(633e-9,))
    material: str = "OrmoComp"
    aperture_diameter_m: float = 0.0
    name: str = ""
    working_memory_bytes: int = 256 << 20

    def memory_bytes(self) -> int:
        """Peak memory estimate, bytes: the working memory asked for, twice (a strip being
        propagated while the next is read), whatever the layout's size."""
        return 2 * self.working_memory_bytes


def run(ctx: RunContext, p: Params) -> None:
    """Simulate the replica's PSF at a distance: thin element with dispersion, then BL-ASM, streamed."""
    layout = ctx.input(p.layout, "layout")  # the layout and the parameters are checked before torch
    if not p.wavelengths_m or min(p.wavelengths_m) <= 0:
        raise InputError(f"simulate.psf: wavelengths_m = {list(p.wavelengths_m)} must be positive metres")
    if p.working_memory_bytes < 1 << 20:
        raise InputError(f"simulate.psf: working_memory_bytes = {p.working_memory_bytes} is below 1 MiB; "
                         f"give it at least 1048576")
    info = Layout.from_record(layout).gray.info if "gray" in layout.arrays else None  # pitches checked equal
    if info is None or len(info.shape) != 2 or info.pitch is None:
        found = "none" if info is None else f"shape {info.shape}, pitch {info.pitch}"
        raise InputError(f"{layout.ref}: simulate.psf needs a 2-D 'gray' array with a pitch (found {found}); "
                         f"re-import the layout with --pitch")
    step, curve, where = depth_source(ctx, layout)
    import numpy as np
    import torch

    from labflow.litho.written import written_depth
    from labflow.optics import Grid, padded_shape
    from labflow.optics.psf_stream import normalised_strips, propagate_strips, transmission_strips
    from labflow.optics.streaming import strip_shape, strip_size
    from labflow.store.scratch import scratch_arrays

    material = resolve_material(ctx, p.material)
    ny, nx = info.shape
    pitch = info.pitch
    grid = Grid((ny, nx), pitch, origin=info.origin or (0.0, 0.0))
    lam = torch.tensor(p.wavelengths_m, dtype=torch.float64)
    px = padded_shape(grid, 2.0)[1]
    rows = strip_size(px, len(lam), p.working_memory_bytes)  # field strips as the pass-3 strips: same chunks
    if curve is not None:
        curve.require_in_range((b for _, b in layout.tiles("gray", (rows, nx))), where)
    strips = transmission_strips(((ys, gray) for (ys, _), gray in layout.tiles("gray", (rows, nx))),
                                 lambda gray: written_depth(gray, step, curve), grid, lam, material,
                                 p.aperture_diameter_m)
    shape = (len(lam), ny, nx)
    chunk = tuple(min(n, 64) for n in strip_shape(grid, len(lam), 2.0, p.working_memory_bytes))
    with scratch_arrays(ctx.store.scratch_path, (len(lam), ny, px), shape, p.working_memory_bytes,
                        chunk) as (spectrum, raw):
        sums = propagate_strips(strips, spectrum, raw, grid, lam, p.distance_m, p.working_memory_bytes,
                                ctx.progress)
        if not all(s > 0 for s in sums):
            raise InputError(f"simulate.psf: no light reaches the {ny} x {nx} px window at "
                             f"{list(p.wavelengths_m)} m (aperture {p.aperture_diameter_m} m); "
                             f"open the aperture or check the layout")

        simulation = Simulation(
            method="band-limited angular spectrum, 2x padding (Matsushima & Shimobaba 2009)",
            wavelengths_m=tuple(p.wavelengths_m), distance_m=p.distance_m, pitch_m=pitch, material=p.material,
            extra={"normalisation": "each wavelength's intensity sums to 1 over the window"})

        def fill(writer: Any) -> None:
            out = writer.create_array("intensity", shape, np.float32, "1", pitch=simulation.pitch_m,
                                      origin=info.origin)
            for ys, block in normalised_strips(raw, sums, rows):
                out[:, ys, :] = block

        ctx.put("simulation", p.name or layout.name, simulation.to_metadata(), parents=[layout.id], fill=fill)
