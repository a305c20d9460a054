"""Recipe ``simulate.psf``: the point-spread function of a layout's replica, by BL-ASM propagation.

The layout is read, and the intensity written, in strips of rows: memory stays within about
``working_memory_bytes`` whatever the layout's size (:mod:`labflow.optics.streaming`). The padded
spectrum is held in memory when it fits in half of that, else in a scratch file in the store's
``tmp/`` for the length of the run.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

from labflow.errors import InputError, StoreError
from labflow.recipes.material_calibration import resolve_material
from labflow.recipes.runner import RunContext
from labflow.store import Record

if TYPE_CHECKING:
    import numpy as np

    from labflow.litho.contrast_curve import ContrastCurve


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


def depth_source(ctx: RunContext, layout: Record) -> tuple[float | None, ContrastCurve | None, str]:
    """How the layout's levels become depth: its ``level_height_m``, or its contrast-curve parent.

    Returns ``(level_height_m, curve, what)``, one of the first two ``None``; ``what`` names the
    mapping for messages. The curve's calibration record is noted as an input of the run.

    Raises
    ------
    InputError
        If the layout says neither.
    """
    step = layout.metadata.get("level_height_m")
    if step:
        return float(step), None, layout.ref
    for parent in layout.parents:
        rec = ctx.store.get(parent)
        if rec.kind == "calibration" and rec.metadata["calibration_type"] == "contrast_curve":
            from labflow.litho.contrast_curve import ContrastCurve

            ctx.input(rec.id)
            return None, ContrastCurve.from_dict(rec.metadata["params"]), f"{layout.ref} through {rec.ref}"
    raise InputError(f"{layout.ref} has neither level_height_m nor a contrast-curve parent, so the depth "
                     f"it writes is unknown; import it with --level-height, or make it through a calibration "
                     f"with layout.from-design")


def written_depth(ctx: RunContext, layout: Record) -> np.ndarray:
    """Depth (m) the whole layout writes (:func:`labflow.litho.written.written_depth`), in memory."""
    from labflow.litho.written import written_depth as depth_of

    step, curve, where = depth_source(ctx, layout)
    gray = layout.read("gray")
    if curve is not None:
        curve.require_in_range(gray, where)
    return depth_of(gray, step, curve)


def run(ctx: RunContext, p: Params) -> None:
    """Simulate the replica's PSF at a distance: thin element with dispersion, then BL-ASM, streamed."""
    import numpy as np
    import torch

    from labflow.litho.written import written_depth as depth_of
    from labflow.optics import Grid, padded_shape, transmission
    from labflow.optics.streaming import angular_spectrum_streamed, strip_shape, strip_size

    layout = ctx.input(p.layout, "layout")
    if not p.wavelengths_m or min(p.wavelengths_m) <= 0:
        raise InputError(f"simulate.psf: wavelengths_m = {list(p.wavelengths_m)} must be positive metres")
    if p.working_memory_bytes < 1 << 20:
        raise InputError(f"simulate.psf: working_memory_bytes = {p.working_memory_bytes} is below 1 MiB; "
                         f"give it at least 1048576")
    info = layout.arrays.get("gray")
    if info is None or len(info.shape) != 2 or info.pitch is None:
        found = "none" if info is None else f"shape {info.shape}, pitch {info.pitch}"
        raise InputError(f"{layout.ref}: simulate.psf needs a 2-D 'gray' array with a pitch (found {found}); "
                         f"re-import the layout with --pitch")
    step, curve, where = depth_source(ctx, layout)
    material = resolve_material(ctx, p.material)
    ny, nx = info.shape
    pitch = info.pitch
    grid = Grid((ny, nx), pitch, origin=info.origin or (0.0, 0.0))
    lam = torch.tensor(p.wavelengths_m, dtype=torch.float64)
    px = padded_shape(grid, 2.0)[1]
    rows = strip_size(px, len(lam), p.working_memory_bytes)  # field strips as the pass-3 strips: same chunks
    if curve is not None:
        curve.require_in_range((b for _, b in layout.tiles("gray", (rows, nx))), where)

    def strips() -> Any:
        """The replica's transmission by row strips (its height is the master's depth)."""
        for (ys, _), gray in layout.tiles("gray", (rows, nx)):
            u = transmission(torch.as_tensor(depth_of(gray, step, curve)), lam, material)
            if p.aperture_diameter_m:
                r2 = grid.y[ys, None] ** 2 + grid.x[None, :] ** 2
                u = u * torch.as_tensor(r2 <= (p.aperture_diameter_m / 2) ** 2)
            yield ys, u

    shape = (len(lam), ny, nx)
    chunk = tuple(min(n, 64) for n in strip_shape(grid, len(lam), 2.0, p.working_memory_bytes))
    with _scratch(ctx, (len(lam), ny, px), shape, p.working_memory_bytes, chunk) as (spectrum, raw):
        sums = np.zeros(len(lam))

        def sink(ys: slice, u: torch.Tensor) -> None:
            block = u.abs().square().numpy()
            sums[:] += block.sum(axis=(-2, -1), dtype=np.float64)
            raw[:, ys, :] = block

        angular_spectrum_streamed(strips(), sink, spectrum, grid, lam, p.distance_m,
                                  strip_bytes=p.working_memory_bytes)
        ctx.progress("propagated", 1.0)
        if not np.all(sums > 0):
            raise InputError(f"simulate.psf: no light reaches the {ny} x {nx} px window at "
                             f"{list(p.wavelengths_m)} m (aperture {p.aperture_diameter_m} m); "
                             f"open the aperture or check the layout")

        def fill(writer: Any) -> None:
            out = writer.create_array("intensity", shape, np.float32, "1", pitch=pitch, origin=info.origin)
            for y0 in range(0, ny, rows):
                ys = slice(y0, min(y0 + rows, ny))
                out[:, ys, :] = raw[:, ys, :] / sums[:, None, None].astype(np.float32)

        ctx.put("simulation", p.name or layout.name, {
            "method": "band-limited angular spectrum, 2x padding (Matsushima & Shimobaba 2009)",
            "wavelengths_m": list(p.wavelengths_m), "distance_m": p.distance_m,
            "pitch_m": list(pitch), "material": p.material,
            "extra": {"normalisation": "each wavelength's intensity sums to 1 over the window"}},
            parents=[layout.id], fill=fill)


@contextmanager
def _scratch(ctx: RunContext, spectrum_shape: tuple[int, int, int], intensity_shape: tuple[int, int, int],
             budget: int, chunk: tuple[int, ...]) -> Iterator[tuple[Any, Any]]:
    """The padded spectrum (complex64) and raw intensity (float32) arrays of a run: in memory when both
    fit in half of ``budget`` bytes, else datasets (spectrum chunked ``(1, *chunk)``) of a scratch file
    in the store's ``tmp/``."""
    import numpy as np

    if 8 * math.prod(spectrum_shape) + 4 * math.prod(intensity_shape) <= budget // 2:
        yield np.zeros(spectrum_shape, np.complex64), np.zeros(intensity_shape, np.float32)
        return
    import shutil

    import h5py

    path = ctx.store.scratch_path()
    need = 8 * math.prod(spectrum_shape) + 4 * math.prod(intensity_shape)
    free = shutil.disk_usage(path.parent).free
    if need + need // 100 + (1 << 20) > free:  # HDF5 cannot recover from a full disk mid-write
        raise StoreError(f"simulate.psf needs {need / 1e9:.3g} GB of scratch in {path.parent} for a "
                         f"{intensity_shape[1]} x {intensity_shape[2]} px layout at {intensity_shape[0]} "
                         f"wavelength(s); {free / 1e9:.3g} GB are free; free space and retry")
    try:
        with h5py.File(path, "w") as f:
            yield (f.create_dataset("spectrum", spectrum_shape, np.complex64, chunks=(1, *chunk)),
                   f.create_dataset("intensity", intensity_shape, np.float32,
                                    chunks=(1, chunk[0], min(intensity_shape[2], 1024))))
    finally:
        path.unlink(missing_ok=True)
