"""Coarse placement of an AFM scan on its layout: orientation, scale, polarity and shift.

The search runs on downsampled images (about ``coarse_px`` pixels a side): each of the 8
dihedral orientations of the scan (mirror left–right, then rotate by k × 90°), turned by each of
a few small angles (a hand-mounted sample is rarely square to the scan) and resized to each of a
few scales, is slid over the layout with ``cv2.matchTemplate`` (TM_CCOEFF_NORMED, zero-mean
normalised cross-correlation) on robustly normalised images. Polarity is decided by the data: a
correlation of −0.9 is as good a match as +0.9 with the scan's heights flipped (a nanoimprint
replica is the negative of its master). The smaller image slides inside the larger one; a scan
that neither fits in the layout nor contains it is matched by its central part.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from labflow.afm.register_grid import (
    orient,
    orient_matrix,
    pitch_pair,
    resampled_shape,
    resize,
    resize_matrix,
    translation,
)
from labflow.afm.register_prep import prepare_layout, prepare_scan
from labflow.errors import InputError

ORIENTATIONS = tuple((k, m) for m in (False, True) for k in range(4))
CROP = 0.75


@dataclass(frozen=True, eq=False)
class Placement:
    """Outcome of :func:`coarse_placement`.

    Attributes
    ----------
    matrix
        3×3 map of scan pixels (original grid) to layout pixels; x = column, y = row, pixel
        centres at integers.
    k90, mirror
        Orientation: the scan mirrored left–right if ``mirror``, then ``np.rot90(·, k90)``,
        looks like the layout.
    angle
        The small rotation, degrees, that turns the oriented scan onto the layout (OpenCV's
        ``getRotationMatrix2D`` sign: positive = counter-clockwise on screen).
    scale
        The scan's true pitch over its nominal pitch (1.03: the scan covers 3 % more).
    polarity
        +1 if scan height rises with the layout's value, −1 if it falls.
    ncc
        Peak normalised cross-correlation (times polarity) at the coarse resolution.
    factor
        Layout pixels per pixel of the images the search ran on.
    """

    matrix: np.ndarray
    k90: int
    mirror: bool
    angle: float
    scale: float
    polarity: int
    ncc: float
    factor: int


def search_factor(scan_shape: tuple[int, int], layout_shape: tuple[int, int], coarse_px: int) -> int:
    """Largest power of two that keeps the smaller image's short side ≥ ``coarse_px`` pixels."""
    side = min(*scan_shape, *layout_shape)
    return int(2 ** max(0, np.floor(np.log2(side / coarse_px))))


def scale_set(max_scale_error: float, scale_step: float) -> np.ndarray:
    """Scales 1 ± k·``scale_step`` up to ±``max_scale_error`` (fractions, e.g. 0.08 = 8 %)."""
    if not (0 <= max_scale_error < 0.5 and 0 < scale_step <= 0.2):
        raise InputError(f"scale search ±{max_scale_error:g} in steps of {scale_step:g} is out of "
                         f"range; use 0 <= max_scale_error < 0.5 and 0 < scale_step <= 0.2")
    n = int(np.floor(max_scale_error / scale_step + 1e-9))
    return 1.0 + scale_step * np.arange(-n, n + 1)


def angle_set(max_angle_deg: float, angle_step_deg: float) -> np.ndarray:
    """Angles 0 ± k·step up to ±max, degrees."""
    if not (0 <= max_angle_deg <= 45 and angle_step_deg > 0):
        raise InputError(f"angle search ±{max_angle_deg:g}° in steps of {angle_step_deg:g}° is out "
                         f"of range; use 0 <= max_angle_deg <= 45 and angle_step_deg > 0")
    n = int(np.floor(max_angle_deg / angle_step_deg + 1e-9))
    return angle_step_deg * np.arange(-n, n + 1)


def turn(image: np.ndarray, angle_deg: float) -> tuple[np.ndarray, np.ndarray]:
    """``image`` rotated about its centre (same shape, 0 outside) and the 3×3 pixel map to it."""
    rows, cols = image.shape
    matrix = np.vstack([cv2.getRotationMatrix2D(((cols - 1) / 2, (rows - 1) / 2), angle_deg, 1.0),
                        [0.0, 0.0, 1.0]])
    if angle_deg == 0:
        return image, matrix
    return cv2.warpAffine(image, matrix[:2], (cols, rows), flags=cv2.INTER_LINEAR), matrix


def views(base: np.ndarray, orientations, angles: np.ndarray):
    """Each ``(k90, mirror, angle, image, matrix)``: ``base`` oriented then turned by ``angle``
    degrees, and the 3×3 map of ``base`` pixels to that image's pixels."""
    for k90, mirror in orientations:
        oriented = np.ascontiguousarray(orient(base, k90, mirror))
        to_oriented = orient_matrix(base.shape, k90, mirror)
        for angle in angles:
            image, to_turned = turn(oriented, float(angle))
            yield k90, mirror, float(angle), image, to_turned @ to_oriented


def subpixel_peak(scores: np.ndarray, row: int, col: int) -> tuple[float, float]:
    """Peak ``(x, y)`` refined by a parabola through it and its neighbours along each axis."""
    def offset(minus: float, centre: float, plus: float) -> float:
        curvature = minus - 2 * centre + plus
        return 0.0 if curvature >= 0 else float(np.clip(0.5 * (minus - plus) / curvature, -0.5, 0.5))

    dx = offset(*scores[row, col - 1:col + 2]) if 0 < col < scores.shape[1] - 1 else 0.0
    dy = offset(*scores[row - 1:row + 2, col]) if 0 < row < scores.shape[0] - 1 else 0.0
    return col + dx, row + dy


def match(scan: np.ndarray, layout: np.ndarray,
          polarity: int | None) -> tuple[float, int, np.ndarray]:
    """Best placement of ``scan`` on ``layout`` (same pitch) by normalised cross-correlation.

    Returns
    -------
    (ncc, polarity, matrix)
        Peak correlation (times the polarity), the polarity (±1), and the 3×3 map of scan pixels
        to layout pixels (a translation).
    """
    (sh, sw), (lh, lw) = scan.shape, layout.shape
    if sh >= lh and sw >= lw and (sh, sw) != (lh, lw):
        scores, flip, crop = cv2.matchTemplate(scan, layout, cv2.TM_CCOEFF_NORMED), -1, (0, 0)
    else:
        ch, cw = (s if s <= n else int(CROP * n) for s, n in ((sh, lh), (sw, lw)))
        crop = ((sh - ch) // 2, (sw - cw) // 2)
        template = scan[crop[0]:crop[0] + ch, crop[1]:crop[1] + cw]
        scores, flip = cv2.matchTemplate(layout, template, cv2.TM_CCOEFF_NORMED), 1
    scores = np.nan_to_num(scores)
    signs = (1, -1) if polarity is None else (polarity,)
    sign = max(signs, key=lambda s: (s * scores).max())
    row, col = np.unravel_index(np.argmax(sign * scores), scores.shape)
    x, y = subpixel_peak(sign * scores, int(row), int(col))
    return float(sign * scores[row, col]), sign, translation(flip * x - crop[1], flip * y - crop[0])


def coarse_placement(scan: np.ndarray, layout: np.ndarray, scan_pitch: float | tuple[float, float],
                     layout_pitch: float | tuple[float, float], *, max_scale_error: float = 0.08,
                     scale_step: float = 0.02, max_angle_deg: float = 6.0,
                     angle_step_deg: float = 3.0, orientations=ORIENTATIONS,
                     polarity: int | None = None, line_level: bool = True,
                     coarse_px: int = 64) -> Placement:
    """Find orientation, scale, polarity and shift of a scan on its layout (to a few pixels).

    Parameters
    ----------
    scan
        2-D heights, any unit; rows = slow-scan axis; NaN where not measured.
    layout
        2-D layout (levels or heights, any unit), larger or smaller than the scan.
    scan_pitch
        The scan's nominal pixel size ``(dy, dx)`` or one value, metres.
    layout_pitch
        The layout's pixel size ``(dy, dx)`` or one value, metres.
    max_scale_error, scale_step
        Scales searched: 1 ± k·step up to ±max (fractions of the nominal pitch).
    max_angle_deg, angle_step_deg
        Small rotations searched on top of each orientation: 0 ± k·step up to ±max, degrees.
    orientations
        ``(k90, mirror)`` pairs to try; all 8 by default.
    polarity
        +1 or −1 to impose the height polarity; None decides from the data.
    line_level
        Remove each scan line's median before correlating.
    coarse_px
        The search runs on images whose smaller short side is about this many pixels.

    Returns
    -------
    Placement
    """
    if polarity not in (None, 1, -1):
        raise InputError(f"polarity {polarity!r} must be +1, -1 or None (decide from the data)")
    scan_z, _ = prepare_scan(scan, line_level)
    layout_z = prepare_layout(layout)
    full = resampled_shape(scan.shape, pitch_pair(scan_pitch, "scan pitch"),
                           pitch_pair(layout_pitch, "layout pitch"))
    factor = search_factor(full, layout.shape, coarse_px)
    small_layout = resize(layout_z, (round(layout.shape[0] / factor), round(layout.shape[1] / factor)))
    to_layout = resize_matrix(small_layout.shape, layout.shape)
    base_shape = tuple(min(n, int(np.ceil(2 * f / factor))) for n, f in zip(scan.shape, full))
    base = resize(scan_z, base_shape)
    to_base = resize_matrix(scan.shape, base_shape)
    best = None
    for k90, mirror, angle, view, to_view in views(base, orientations,
                                                   angle_set(max_angle_deg, angle_step_deg)):
        rows, cols = (full[1], full[0]) if k90 % 2 else full
        for scale in scale_set(max_scale_error, scale_step):
            shape = (max(4, round(rows * scale / factor)), max(4, round(cols * scale / factor)))
            ncc, sign, shift = match(resize(view, shape), small_layout, polarity)
            if best is None or ncc > best.ncc:
                matrix = to_layout @ shift @ resize_matrix(view.shape, shape) @ to_view @ to_base
                best = Placement(matrix, k90, mirror, float(angle), float(scale), sign, ncc, factor)
    if best is None:
        raise InputError(f"orientations {list(orientations)!r} is empty; give (k90, mirror) pairs to "
                         "search, e.g. [(0, False)], or leave the default (all 8)")
    return best
