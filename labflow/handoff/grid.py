"""The writer grid in GDS database units (1 nm) and the flip between image rows and GDS y.

A layout is an image: row 0 is its **top** edge as the writer sees it, column 0 its left edge. GDS
has y pointing up. With the layout's lower-left corner at the GDS origin, pixel ``(r, c)`` of an
``H``-row layout of pitch ``(py, px)`` nm covers

    x in [c px, (c + 1) px],   y in [(H - 1 - r) py, (H - r) py]

so row 0 holds the largest y, and a run of rows ``[r0, r1)`` spans ``y in [(H - r1) py, (H - r0) py]``.
Bitmaps keep the image order (their pixel (0, 0) is the top-left).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from labflow.errors import InputError
from labflow.validate import check_pitch

DBU_M = 1e-9  # GDS database unit, metres
USER_UNIT_M = 1e-6  # GDS user unit, metres
MAX_EXTENT_M = 2.0  # DWL 66 rule: coordinates within ±2000 mm of the origin


def pitch_nm(pitch_m: float, where: str = "pitch") -> int:
    """A pitch in metres as a whole number of nanometres (the GDS database unit).

    Raises
    ------
    InputError
        When the pitch is not positive or not a whole number of nm (to 1e-6 nm).
    """
    check_pitch(pitch_m, where)
    nm = pitch_m * 1e9
    whole = round(nm)
    if not (whole >= 1 and math.isclose(nm, whole, rel_tol=0, abs_tol=1e-6)):
        raise InputError(f"{where} {pitch_m!r} m is {nm:.6g} nm, not a whole number of nm; GDS "
                         f"coordinates are integers of 1 nm, so give the layout a pitch such as "
                         f"{max(whole, 1)} nm")
    return whole


@dataclass(frozen=True)
class Grid:
    """A layout's pixel grid in GDS database units.

    Attributes
    ----------
    shape : tuple of int
        (rows H, columns W).
    pitch : tuple of int
        (py, px), nm per pixel.
    """

    shape: tuple[int, int]
    pitch: tuple[int, int]

    @classmethod
    def from_layout(cls, shape: tuple[int, int], pitch_m: tuple[float, float]) -> Grid:
        """The grid of an ``H x W`` layout of pitch ``(dy, dx)`` metres; refuses one over ±2000 mm."""
        grid = cls((int(shape[0]), int(shape[1])),
                   (pitch_nm(pitch_m[0], "pitch dy"), pitch_nm(pitch_m[1], "pitch dx")))
        size = grid.size_nm
        if max(size) * DBU_M > MAX_EXTENT_M:
            raise InputError(f"a layout of {shape[0]} x {shape[1]} px at {grid.pitch} nm spans "
                             f"{max(size) * 1e-6:.1f} mm, beyond the writer's ±2000 mm")
        return grid

    @property
    def size_nm(self) -> tuple[int, int]:
        """(width, height) of the layout, nm."""
        return self.shape[1] * self.pitch[1], self.shape[0] * self.pitch[0]

    def y_nm(self, row_edge):
        """GDS y (nm) of a row edge index ``0..H`` (0 = top edge); works on arrays."""
        return (self.shape[0] - row_edge) * self.pitch[0]

    def x_nm(self, col_edge):
        """GDS x (nm) of a column edge index ``0..W``; works on arrays."""
        return col_edge * self.pitch[1]
