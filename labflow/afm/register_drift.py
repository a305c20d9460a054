"""Slow drift and piezo non-linearity: a smooth per-line correction after the global fit.

An AFM builds its image line by line; thermal drift and piezo creep move the tip slowly, so each
fast-scan line (a row of the scan) can sit a little off where one global affine map puts it.
The scan is cut into overlapping strips of rows, each strip is aligned to the layout (resampled
into the scan's own frame through the global map) by an ECC translation, and a low-degree
polynomial in the row index is fitted through the strip shifts, robustly and weighted by each
strip's correlation. The result is ``row_shift[y] = (ux, uy)`` in scan pixels: scan pixel
``(x, y)`` belongs at ``(x + ux(y), y + uy(y))`` before the global map.
"""

from __future__ import annotations

import cv2
import numpy as np

from labflow.afm.register_grid import layout_in_scan_frame
from labflow.robust import MAD_TO_SIGMA

STRIPS = 12
MIN_STRIP_NCC = 0.3


def strip_shifts(scan_z: np.ndarray, target: np.ndarray, target_mask: np.ndarray,
                 strips: int) -> np.ndarray:
    """ECC translation of each strip of scan rows onto ``target`` (same frame).

    Returns
    -------
    numpy.ndarray
        ``(n, 4)`` rows of ``(centre row, ux, uy, correlation)`` for the strips that converged,
        pixels of the scan.
    """
    rows = scan_z.shape[0]
    height = max(16, 2 * rows // (strips + 1))
    criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 60, 1e-5)
    found = []
    for top in np.linspace(0, rows - height, strips).round().astype(int):
        warp = np.array([[1, 0, 0], [0, 1, top]], dtype=np.float32)
        try:
            cc, fitted = cv2.findTransformECC(np.ascontiguousarray(scan_z[top:top + height]), target,
                                              warp, cv2.MOTION_TRANSLATION, criteria, target_mask, 5)
        except cv2.error:
            continue
        found.append((top + (height - 1) / 2, fitted[0, 2], fitted[1, 2] - top, cc))
    return np.array(found, dtype=float).reshape(-1, 4)


def smooth_fit(centres: np.ndarray, values: np.ndarray, weights: np.ndarray, degree: int,
               rows: int) -> np.ndarray:
    """Weighted polynomial through ``values`` at ``centres``, refitted once without the strips
    more than 3 robust deviations off (if enough remain), evaluated at every row."""
    poly = np.polynomial.Polynomial.fit(centres, values, degree, w=weights)
    residual = np.abs(values - poly(centres))
    keep = residual <= 3 * MAD_TO_SIGMA * np.median(residual) + 0.05
    if degree + 2 <= keep.sum() < len(values):
        poly = np.polynomial.Polynomial.fit(centres[keep], values[keep], degree, w=weights[keep])
    return poly(np.arange(rows))


def fit_row_shift(scan_z: np.ndarray, layout_z: np.ndarray, matrix: np.ndarray, *,
                  degree: int = 3, strips: int = STRIPS) -> np.ndarray | None:
    """Per-row correction ``(rows, 2)`` of ``(ux, uy)`` scan pixels, or None when the scan has
    under 64 lines or fewer than ``degree + 3`` strips align (correlation ≥ 0.3).

    Parameters
    ----------
    scan_z
        Normalised scan (float32, polarity already applied), rows = slow-scan axis.
    layout_z
        Normalised layout (float32).
    matrix
        3×3 global map of scan pixels to layout pixels.
    degree
        Degree of the polynomial in the row index (3: drift that speeds up or slows down).
    strips
        Number of overlapping strips of rows.
    """
    if scan_z.shape[0] < 4 * 16:
        return None
    target, mask = layout_in_scan_frame(layout_z, matrix, scan_z.shape)
    found = strip_shifts(scan_z, target, mask, strips)
    found = found[found[:, 3] >= MIN_STRIP_NCC]
    if len(found) < degree + 3:
        return None
    centre, weight = found[:, 0], found[:, 3]
    return np.stack([smooth_fit(centre, found[:, k], weight, degree, scan_z.shape[0])
                     for k in (1, 2)], axis=1)
