"""The PSF crop a comparison needs: the square that holds a given share of the simulated energy.

Pure: a simulated channel's cells (:class:`labflow.capture.compare.Cells`) in, a side out.
"""

from __future__ import annotations

import math
from collections.abc import Iterable

from labflow.capture.compare import Cells

ENERGY_FRACTION = 0.995
SMALLEST_CROP_PX = 8  # what labflow.capture.psf.extract_psf accepts


def energy_side_cells(cells: Cells, fraction: float = ENERGY_FRACTION) -> int:
    """Side, in cells, of the smallest square about the channel's centroid holding ``fraction`` of its energy.

    The square is ``2 h + 1`` cells centred on the cell nearest the centroid, clipped to the plane;
    its energy grows with ``h``, so the smallest ``h`` is found by bisection.

    Parameters
    ----------
    cells : Cells
        The simulated channel.
    fraction : float
        Share of the channel's energy the square must hold, in (0, 1].

    Returns
    -------
    int
        The side, cells (odd); the whole plane's larger side where nothing smaller holds enough.
    """
    h_cells, w_cells = cells.shape
    if not cells.total > 0 or not all(math.isfinite(c) for c in cells.centroid_px):
        return max(cells.shape)
    cy, cx = (min(max(round(c), 0), n - 1) for c, n in zip(cells.centroid_px, cells.shape))

    def energy(h: int) -> float:
        rows = slice(max(0, cy - h), min(h_cells, cy + h + 1))
        cols = slice(max(0, cx - h), min(w_cells, cx + h + 1))
        return float(cells.region(rows, cols).sum())

    lo, hi = 0, max(h_cells, w_cells)  # energy(hi) is the whole plane's
    goal = fraction * cells.total
    while lo < hi:
        mid = (lo + hi) // 2
        if energy(mid) >= goal:
            hi = mid
        else:
            lo = mid + 1
    return 2 * lo + 1


def crop_for_energy(channels: Iterable[Cells], sim_pitch: float, pixel_pitch: float, capture_px: int,
                    fraction: float = ENERGY_FRACTION) -> tuple[int, str | None]:
    """The PSF crop side, sensor pixels, that holds ``fraction`` of every channel's simulated energy.

    Parameters
    ----------
    channels : iterable of Cells
        The simulated channels.
    sim_pitch : float
        Simulation pitch, metres.
    pixel_pitch : float
        The capture's pixel pitch, metres.
    capture_px : int
        The capture's smaller side, pixels: the crop's bound.
    fraction : float
        Share of the energy, in (0, 1].

    Returns
    -------
    side : int
        Even, at least 8 px, one pixel of margin on each side for the measured PSF's sub-pixel
        offset, at most ``capture_px`` (rounded down to even).
    warning : str or None
        Where the window is larger than the capture: what it misses and what to change.
    """
    window_m = max(energy_side_cells(c, fraction) for c in channels) * sim_pitch
    side = 2 * math.ceil(window_m / (2 * pixel_pitch)) + 2
    largest = capture_px - capture_px % 2
    if side <= largest:
        return max(SMALLEST_CROP_PX, side), None
    return largest, (f"the square holding {fraction:.1%} of the simulated PSF's energy is {side} px "
                     f"({window_m * 1e6:.4g} µm), larger than the capture's {capture_px} px: the crop is "
                     f"{largest} px and leaves energy out; capture a larger field around the spot")
