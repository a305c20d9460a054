"""Pixel grids for registration: pitch checks, resampling, orientation, coordinate maps.

Coordinate convention used by all ``labflow.afm.register*`` modules: a point is ``(x, y)`` with
x = column and y = row, in pixels, and a pixel's *centre* sits at integer coordinates (OpenCV's
convention for ``warpAffine``/``remap``). A 3×3 matrix maps homogeneous points
``[x, y, 1]`` of one grid to another.
"""

from __future__ import annotations

import cv2
import numpy as np

from labflow.errors import InputError

PITCH_RANGE_M = (1e-10, 1e-4)
MAX_SIDE_PX = 32768
MIN_SIDE_PX = 16


def pitch_pair(pitch: float | tuple[float, float], what: str) -> tuple[float, float]:
    """A pitch as ``(dy, dx)`` in metres, refusing values no AFM or layout grid can have.

    Parameters
    ----------
    pitch
        One pitch for both axes, or ``(dy, dx)``, metres.
    what
        Name used in the error message ("scan pitch", "layout pitch").
    """
    pair = np.broadcast_to(np.asarray(pitch, dtype=float), (2,))
    low, high = PITCH_RANGE_M
    if not (np.all(np.isfinite(pair)) and np.all((pair >= low) & (pair <= high))):
        raise InputError(f"{what} (dy, dx) = ({pair[0]:g}, {pair[1]:g}) m is outside "
                         f"{low:g}..{high:g} m; give the pixel size in metres (not µm or nm)")
    return float(pair[0]), float(pair[1])


def resize_matrix(shape_from: tuple[int, int], shape_to: tuple[int, int]) -> np.ndarray:
    """3×3 map between the pixel centres of two grids that span the same area (as cv2.resize).

    Parameters
    ----------
    shape_from, shape_to
        ``(rows, columns)`` of the source and destination grids, pixels.
    """
    sy, sx = shape_to[0] / shape_from[0], shape_to[1] / shape_from[1]
    return np.array([[sx, 0.0, 0.5 * sx - 0.5], [0.0, sy, 0.5 * sy - 0.5], [0.0, 0.0, 1.0]])


def translation(dx: float, dy: float) -> np.ndarray:
    """3×3 matrix adding ``(dx, dy)`` pixels to a point."""
    return np.array([[1.0, 0.0, dx], [0.0, 1.0, dy], [0.0, 0.0, 1.0]])


def resampled_shape(shape: tuple[int, int], scan_pitch: tuple[float, float],
                    layout_pitch: tuple[float, float]) -> tuple[int, int]:
    """Rows and columns of a scan of ``shape`` once resampled to ``layout_pitch`` (both metres)."""
    rows = int(round(shape[0] * scan_pitch[0] / layout_pitch[0]))
    cols = int(round(shape[1] * scan_pitch[1] / layout_pitch[1]))
    if min(rows, cols) < MIN_SIDE_PX or max(rows, cols) > MAX_SIDE_PX:
        raise InputError(f"a {shape[0]}x{shape[1]} scan at pitch {scan_pitch} m becomes "
                         f"{rows}x{cols} px at the layout pitch {layout_pitch} m; it must be "
                         f"{MIN_SIDE_PX}..{MAX_SIDE_PX} px a side: check both pitches")
    return rows, cols


def resize(image: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """``image`` resampled to ``shape`` (rows, columns): area averaging down, linear up."""
    shrink = shape[0] <= image.shape[0] and shape[1] <= image.shape[1]
    mode = cv2.INTER_AREA if shrink else cv2.INTER_LINEAR
    return cv2.resize(image, (shape[1], shape[0]), interpolation=mode)


def resample_to_pitch(scan: np.ndarray, scan_pitch: float | tuple[float, float],
                      layout_pitch: float | tuple[float, float]) -> np.ndarray:
    """A scan resampled from its own pitch to the layout's pitch.

    Parameters
    ----------
    scan
        2-D heights (any unit; float32 or float64), finite.
    scan_pitch
        The scan's pixel size ``(dy, dx)`` or one value, metres (from its metadata).
    layout_pitch
        The layout's pixel size, metres.

    Returns
    -------
    numpy.ndarray
        float32 array with ``round(rows * dy / layout_dy)`` rows (likewise columns). Area
        averaging when the scan shrinks, bilinear interpolation when it grows.
    """
    if scan.ndim != 2:
        raise InputError(f"registration needs a 2-D scan, got shape {scan.shape}")
    shape = resampled_shape(scan.shape, pitch_pair(scan_pitch, "scan pitch"),
                            pitch_pair(layout_pitch, "layout pitch"))
    return resize(np.asarray(scan, dtype=np.float32), shape)


def orient(image: np.ndarray, k90: int, mirror: bool) -> np.ndarray:
    """``image`` mirrored left–right (if ``mirror``), then rotated by ``k90`` × 90° (np.rot90)."""
    return np.rot90(image[:, ::-1] if mirror else image, k90)


def orient_matrix(shape: tuple[int, int], k90: int, mirror: bool) -> np.ndarray:
    """3×3 map from pixels of an image of ``shape`` to the same pixels in :func:`orient` of it.

    Built by orienting the coordinate grids themselves, so it follows numpy's definitions.
    """
    rows, cols = shape
    ys, xs = np.mgrid[:rows, :cols]
    src_x, src_y = orient(xs, k90, mirror), orient(ys, k90, mirror)
    h, w = src_x.shape
    dst = np.array([[0, 0], [w - 1, 0], [0, h - 1]], dtype=np.float32)
    src = np.array([[src_x[r, c], src_y[r, c]] for c, r in dst.astype(int)], dtype=np.float32)
    return np.vstack([cv2.getAffineTransform(src, dst), [0.0, 0.0, 1.0]])


def source_coordinates(matrix: np.ndarray, shape: tuple[int, int],
                       row_shift: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """For every pixel of a destination grid, the scan coordinates that land on it.

    The forward model is: scan pixel ``(x, y)`` → ``(x + ux(y), y + uy(y))`` → ``matrix`` →
    destination pixel, with ``row_shift[y] = (ux, uy)`` a per-scan-row correction in scan pixels
    (None = none). The row correction is inverted by fixed-point iteration (it is smooth and
    below one pixel per pixel in slope).

    Parameters
    ----------
    matrix
        3×3 map of scan pixels to destination pixels.
    shape
        ``(rows, columns)`` of the destination grid.
    row_shift
        ``(scan rows, 2)`` array of ``(ux, uy)`` in scan pixels, or None.

    Returns
    -------
    (map_x, map_y)
        float32 arrays of ``shape``: scan column and row of each destination pixel.
    """
    ys, xs = np.ogrid[:shape[0], :shape[1]]
    inv = np.linalg.inv(matrix)
    w = inv[2, 0] * xs + inv[2, 1] * ys + inv[2, 2]
    x = (inv[0, 0] * xs + inv[0, 1] * ys + inv[0, 2]) / w
    y = (inv[1, 0] * xs + inv[1, 1] * ys + inv[1, 2]) / w
    if row_shift is not None:
        rows = np.arange(len(row_shift))
        y_true = y.copy()
        for _ in range(6):
            y_true = y - np.interp(y_true, rows, row_shift[:, 1])
        x = x - np.interp(y_true, rows, row_shift[:, 0])
        y = y_true
    return x.astype(np.float32), y.astype(np.float32)


def apply_points(matrix: np.ndarray, points: np.ndarray,
                 row_shift: np.ndarray | None = None) -> np.ndarray:
    """Scan points ``(n, 2)`` as ``(x, y)`` pixels mapped to destination pixels (see above)."""
    pts = np.asarray(points, dtype=float)
    if row_shift is not None:
        rows = np.arange(len(row_shift))
        pts = pts + np.stack([np.interp(pts[:, 1], rows, row_shift[:, k]) for k in (0, 1)], 1)
    out = matrix @ np.vstack([pts.T, np.ones(len(pts))])
    return (out[:2] / out[2]).T


def remap(image: np.ndarray, maps: tuple[np.ndarray, np.ndarray]) -> np.ndarray:
    """``image`` sampled bilinearly at ``maps`` (from :func:`source_coordinates`); 0 outside."""
    return cv2.remap(np.asarray(image, dtype=np.float32), maps[0], maps[1], cv2.INTER_LINEAR,
                     borderMode=cv2.BORDER_CONSTANT, borderValue=0.0)


def layout_in_scan_frame(layout_z: np.ndarray, matrix: np.ndarray,
                         shape: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """The layout sampled at every scan pixel through ``matrix`` (scan → layout), and its mask."""
    size = (shape[1], shape[0])
    flags = cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP
    image = cv2.warpPerspective(layout_z, matrix, size, flags=flags)
    inside = cv2.warpPerspective(np.ones_like(layout_z), matrix, size, flags=flags) > 0.999
    return image, inside.astype(np.uint8)
