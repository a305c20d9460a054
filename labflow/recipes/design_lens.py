"""Recipe ``design.fresnel-lens``: a diffractive (Fresnel) lens height map for one design wavelength.

The lens is computed and written tile by tile (:meth:`labflow.design.lens.FresnelLensSpec.tiles`), so
memory stays about seven float64 planes of one ``TILE_PX`` tile whatever the lens's size; the record
needs ``16 n²`` bytes of disk before compression (float64 height and phase), which the store checks
before any work.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from labflow.recipes._runtime.inputs import resolve_material
from labflow.recipes._runtime.runner import RunContext
from labflow.records import Design

TILE_PX = 1024  # tile side, samples: ~60 MB of float64 planes in flight
CHUNK_PX = 256  # HDF5 chunk side of height and phase (512 KiB float64): tiles cover whole chunks


@dataclass(frozen=True)
class Params:
    """Parameters (SI units, as the field names say)."""

    name: str = "fresnel-lens"
    focal_length_m: float = 5e-3
    diameter_m: float = 0.5e-3
    design_wavelength_m: float = 633e-9  # inside OrmoComp's 589..1550 nm
    pitch_m: float = 1e-6
    material: str = "OrmoComp"
    window_m: float = 0.0  # side of the square design window; 0: the diameter

    def memory_bytes(self) -> int:
        """Peak memory of the design, bytes: about seven float64 planes of one tile (of at most
        ``TILE_PX`` x ``TILE_PX`` samples), whatever the lens's size. The store's read-back of the
        arrays for their digest at commit (bands of ``labflow.store.writer.BAND_BYTES``, ~200 MB at
        peak with the 64 MiB default) comes on top, also independent of the size."""
        from labflow.design.lens import tile_memory_bytes

        return tile_memory_bytes(self.pitch_m, self.diameter_m, self.window_m, TILE_PX)


def run(ctx: RunContext, p: Params) -> None:
    """Design a Fresnel lens: wrapped paraxial lens phase turned into a relief height (2 pi deep)."""
    import numpy as np

    from labflow.design.lens import FresnelLensSpec

    material = resolve_material(ctx, p.material)
    lens = FresnelLensSpec(p.pitch_m, p.diameter_m, p.design_wavelength_m, p.focal_length_m, material,
                           window=p.window_m)
    grid = lens.grid
    lens.check_sampling()
    chunks = (min(CHUNK_PX, lens.side),) * 2

    design = Design(
        description=f"Fresnel lens f = {p.focal_length_m * 1e3:g} mm, D = {p.diameter_m * 1e3:g} mm",
        method="design.fresnel-lens", material=material.name, wavelengths_m=(p.design_wavelength_m,),
        pitch_m=grid.pitch, polarity="height",
        extra={"focal_length_m": p.focal_length_m, "diameter_m": p.diameter_m})

    def fill(writer: Any) -> None:
        height, phase = (writer.create_array(name, grid.shape, np.float64, units, pitch=design.pitch_m,
                                             origin=grid.origin, chunks=chunks)
                         for name, units in (("height", "m"), ("phase", "rad")))
        for window, h, phi in lens.tiles(TILE_PX):
            height[window], phase[window] = h.numpy(), phi.numpy()
        ctx.progress("designed", 1.0)

    ctx.put("design", p.name, design.to_metadata(), fill=fill)
