"""Registration of an AFM scan to the layout it imaged (pure numpy/OpenCV, no file I/O).

Pipeline: the scan is levelled (plane, and optionally each line's median) and robustly
normalised; :func:`coarse_placement` finds orientation (8 dihedral ones: a nanoimprint replica
is a mirror of its master), a small rotation, scale (piezo error, ±8 % by default), polarity
and shift by normalised cross-correlation on downsampled images; :func:`refine` then fits an
affine map (or a homography) by ECC (``cv2.findTransformECC``) over a Gaussian pyramid, with a
mask of the valid scan pixels, re-levelling the scan against the registered layout between
rounds, and can add a smooth per-line correction for slow drift
(:mod:`labflow.afm.register_drift`), kept only where it raises the correlation.

Conventions
-----------
A point is ``(x, y)``: x = column, y = row, in pixels, with pixel *centres* at integer
coordinates. ``Registration.matrix`` is the 3×3 map of homogeneous scan pixels
``[x, y, 1]`` (of the scan array as given, at its own pitch) to layout pixels. Scan rows are the
slow-scan axis. Heights keep whatever unit they come in (metres in labflow); only shapes matter.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Any

import cv2
import numpy as np

from labflow.afm.register_coarse import ORIENTATIONS, Placement, coarse_placement
from labflow.afm.register_drift import fit_row_shift
from labflow.afm.register_grid import (
    apply_points,
    layout_in_scan_frame,
    pitch_pair,
    remap,
    resample_to_pitch,
    resampled_shape,
    resize,
    resize_matrix,
    source_coordinates,
    translation,
)
from labflow.afm.register_prep import normalise, prepare_layout, prepare_scan, relevel
from labflow.errors import InputError

__all__ = ["ORIENTATIONS", "Placement", "Registration", "coarse_placement", "corner_error",
           "map_points", "overlay", "refine", "register", "resample_to_pitch", "warp_to_layout"]

MOTIONS = {"affine": cv2.MOTION_AFFINE, "homography": cv2.MOTION_HOMOGRAPHY}
MIN_OVERLAP = 0.25
RELEVEL_ROUNDS = 2
ECC_CRITERIA = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-6)


@dataclass(frozen=True, eq=False)
class Registration:
    """Outcome of :func:`register` / :func:`refine`; falsy when registration failed.

    Attributes
    ----------
    matrix
        3×3 map of scan pixels (x = column, y = row, centres at integers; the scan as given) to
        layout pixels. With ``row_shift``, scan pixel ``(x, y)`` is first moved to
        ``(x + ux(y), y + uy(y))``.
    k90, mirror
        Orientation found by the coarse search: the scan mirrored left–right if ``mirror``, then
        ``np.rot90(·, k90)``, looks like the layout.
    polarity
        +1 if scan height rises with the layout value, −1 if it falls.
    scale
        The scan's true pitch over its nominal pitch (geometric mean of both axes).
    ncc
        Pearson correlation of layout and warped scan (levelled, normalised, times polarity) over
        the overlap.
    residual
        RMS difference of the two, each robustly normalised over the overlap (dimensionless).
    overlap
        Layout pixels covered by the scan over the smaller of the two areas (0..1).
    converged
        Whether ECC converged (False when OpenCV gave up; then ``message`` says why).
    method
        The steps that produced ``matrix``, e.g. ``"ncc-coarse+ecc-affine+rows"``.
    message
        Why it failed, or a one-line summary on success.
    coarse_ncc
        Peak correlation of the coarse search.
    row_shift
        ``(scan rows, 2)`` per-line correction ``(ux, uy)`` in scan pixels, or None.
    drift_gain
        NCC with the per-line correction minus NCC without it (None if not attempted); the
        correction is kept only when this is positive.
    success
        True when ECC converged with enough overlap and ``ncc >= min_ncc``.
    """

    matrix: np.ndarray
    k90: int
    mirror: bool
    polarity: int
    scale: float
    ncc: float
    residual: float
    overlap: float
    converged: bool
    method: str
    message: str
    coarse_ncc: float
    row_shift: np.ndarray | None = None
    drift_gain: float | None = None
    success: bool = False

    def __bool__(self) -> bool:
        return self.success


def pyramid(image: np.ndarray, levels: int) -> list[np.ndarray]:
    """``image`` and ``levels − 1`` successive ``cv2.pyrDown`` halvings (level ℓ ↔ factor 2^ℓ)."""
    out = [image]
    for _ in range(levels - 1):
        out.append(cv2.pyrDown(out[-1]))
    return out


def ecc_pyramid(template: np.ndarray, image: np.ndarray, mask: np.ndarray, warp: np.ndarray,
                motion: int, levels: int, finest: int = 0) -> tuple[np.ndarray, float]:
    """ECC from the coarsest pyramid level down to level ``finest``; raises cv2.error if it fails.

    Parameters
    ----------
    template
        Normalised layout (float32); the frame the warp starts from.
    image
        Normalised scan at the layout pitch (float32).
    mask
        uint8, non-zero on valid pixels of ``image``.
    warp
        3×3 initial map of template pixels to image pixels.
    motion
        ``cv2.MOTION_AFFINE`` or ``cv2.MOTION_HOMOGRAPHY``.
    levels
        Pyramid levels; pyrDown maps pixel x of level ℓ+1 to 2x of level ℓ.
    finest
        Last level fitted (0 = full resolution).

    Returns
    -------
    (warp, correlation)
        Refined 3×3 map at full resolution and ECC's final correlation.
    """
    templates, images = pyramid(template, levels), pyramid(image, levels)
    masks = [(m > 0.999).astype(np.uint8) for m in pyramid(mask.astype(np.float32), levels)]
    cc = 0.0
    for level in range(levels - 1, finest - 1, -1):
        scale = np.diag([2.0 ** level, 2.0 ** level, 1.0])
        local = (np.linalg.inv(scale) @ warp @ scale).astype(np.float32)
        local = local if motion == cv2.MOTION_HOMOGRAPHY else local[:2]
        cc, local = cv2.findTransformECC(templates[level], images[level], local, motion,
                                         ECC_CRITERIA, masks[level], 5)
        warp = scale @ np.vstack([local, [0, 0, 1]])[:3].astype(float) @ np.linalg.inv(scale)
    return warp, float(cc)


def footprint_box(matrix: np.ndarray, scan_shape: tuple[int, int], layout_shape: tuple[int, int],
                  margin: float) -> tuple[int, int, int, int] | None:
    """``(x0, y0, x1, y1)`` layout pixels around the scan's mapped corners, widened, clipped;
    None if less than 16 × 16 pixels of the layout are left."""
    rows, cols = scan_shape
    corners = apply_points(matrix, np.array([[0, 0], [cols - 1, 0], [0, rows - 1],
                                             [cols - 1, rows - 1]]))
    low, high = corners.min(axis=0), corners.max(axis=0)
    pad = margin * (high - low) + 8
    x0, y0 = np.clip(np.floor(low - pad), 0, None).astype(int)
    x1, y1 = np.minimum(np.ceil(high + pad).astype(int) + 1, [layout_shape[1], layout_shape[0]])
    return (int(x0), int(y0), int(x1), int(y1)) if min(x1 - x0, y1 - y0) >= 16 else None


def ecc_fit(scan_z: np.ndarray, valid: np.ndarray, layout_z: np.ndarray, matrix: np.ndarray,
            full: tuple[int, int], box: tuple[int, int, int, int], motion: int,
            levels: int, finest: int) -> np.ndarray:
    """``matrix`` (scan → layout pixels) refined by pyramid ECC; raises cv2.error on failure.

    The scan is resampled to the layout pitch (``full`` = its shape there) and the layout is
    cropped to ``box`` = ``(x0, y0, x1, y1)`` around the scan's footprint.
    """
    to_full = resize_matrix(scan_z.shape, full)
    x0, y0, x1, y1 = box
    crop = translation(x0, y0)
    start = to_full @ np.linalg.inv(matrix) @ crop
    warp, _ = ecc_pyramid(np.ascontiguousarray(layout_z[y0:y1, x0:x1]), resize(scan_z, full),
                          resize(valid.astype(np.float32), full), start, motion, levels, finest)
    out = crop @ np.linalg.inv(warp) @ to_full
    return out / out[2, 2]


def quality(scan_z: np.ndarray, valid: np.ndarray, layout_z: np.ndarray, matrix: np.ndarray,
            row_shift: np.ndarray | None) -> tuple[float, float, int]:
    """NCC, robust RMS residual and covered layout pixels of a warped normalised scan."""
    maps = source_coordinates(matrix, layout_z.shape, row_shift)
    warped = remap(scan_z, maps)
    covered = remap(valid.astype(np.float32), maps) > 0.999
    if covered.sum() < 16:
        return 0.0, np.inf, int(covered.sum())
    a, b = layout_z[covered], warped[covered]
    ncc = float(np.corrcoef(a, b)[0, 1]) if a.std() > 0 and b.std() > 0 else 0.0
    diff = normalise(layout_z, covered, "layout overlap") - normalise(warped, covered, "scan overlap")
    return ncc, float(np.sqrt(np.mean(diff[covered] ** 2))), int(covered.sum())


def footprint_area(matrix: np.ndarray, scan_shape: tuple[int, int]) -> float:
    """Area, in layout pixels², of the quadrilateral the scan's corners map to (shoelace)."""
    rows, cols = scan_shape
    x, y = apply_points(matrix, np.array([[0, 0], [cols, 0], [cols, rows], [0, rows]]) - 0.5).T
    return float(0.5 * abs(np.dot(x, np.roll(y, 1)) - np.dot(y, np.roll(x, 1))))


def linear_scale(matrix: np.ndarray, scan_pitch: tuple[float, float],
                 layout_pitch: tuple[float, float]) -> float:
    """Geometric-mean magnification of ``matrix`` over the nominal pitch ratio."""
    nominal = np.sqrt(scan_pitch[0] * scan_pitch[1] / (layout_pitch[0] * layout_pitch[1]))
    return float(np.sqrt(abs(np.linalg.det(matrix[:2, :2]))) / nominal)


class RegistrationFailed(Exception):
    """Raised inside the refinement when it cannot go on; :func:`refine` turns it into a result."""


def fit_global(scan_z: np.ndarray, valid: np.ndarray, layout_z: np.ndarray, matrix: np.ndarray,
               full: tuple[int, int], motion: int, levels: int,
               line_level: bool) -> tuple[np.ndarray, np.ndarray]:
    """Alternate ECC and re-levelling of the scan against the layout (``RELEVEL_ROUNDS`` times).

    The first ECC runs from the top of a ``levels`` pyramid down to half resolution, the
    re-levelled rounds at half resolution, and the last one at full resolution only.

    Returns
    -------
    (matrix, scan_z)
        The refined 3×3 map (scan → layout pixels) and the re-levelled normalised scan.
    """
    half = 1 if levels > 1 else 0
    schedule = [(levels, half)] + [(half + 1, half)] * (RELEVEL_ROUNDS - 1) + [(1, 0)]
    for round_, (top, finest) in enumerate(schedule):
        box = footprint_box(matrix, scan_z.shape, layout_z.shape, 0.1)
        if box is None:
            raise RegistrationFailed(f"the scan's footprint falls outside the "
                                     f"{layout_z.shape[0]}x{layout_z.shape[1]} layout")
        try:
            matrix = ecc_fit(scan_z, valid, layout_z, matrix, full, box, motion, top, finest)
        except cv2.error as err:
            raise RegistrationFailed(f"ECC did not converge ({err.err})") from err
        if round_ < RELEVEL_ROUNDS:
            target, inside = layout_in_scan_frame(layout_z, matrix, scan_z.shape)
            scan_z = relevel(scan_z, valid, target, inside, line_level)
    return matrix, scan_z


def refine(scan: np.ndarray, layout: np.ndarray, scan_pitch: float | tuple[float, float],
           layout_pitch: float | tuple[float, float], placement: Placement, *,
           motion: str = "affine", drift: bool = False, line_level: bool = True,
           min_ncc: float = 0.5) -> Registration:
    """Refine a coarse placement by pyramid ECC, optionally with a per-line drift correction.

    The scan's plane (and, with ``line_level``, each line's offset) is re-fitted twice with
    the registered layout as a regressor, each time followed by ECC again (see
    :func:`fit_global`): a background fitted to the scan alone absorbs part of the pattern and
    biases the fit by tenths of a pixel.

    Parameters
    ----------
    scan, layout, scan_pitch, layout_pitch, line_level
        As for :func:`coarse_placement` (pitches in metres).
    placement
        Result of :func:`coarse_placement` for the same scan and layout.
    motion
        ``"affine"`` (6 parameters) or ``"homography"`` (8).
    drift
        Also fit a smooth per-line correction (slow-scan drift, piezo creep); it is kept only
        if it raises the NCC.
    min_ncc
        Correlation below which the result counts as a failure.

    Returns
    -------
    Registration
        Falsy with a ``message`` if ECC did not converge, the overlap is below a quarter of
        the smaller image, or the NCC is below ``min_ncc``.
    """
    if motion not in MOTIONS:
        raise InputError(f"motion {motion!r} is not one of {sorted(MOTIONS)}")
    scan_p, layout_p = pitch_pair(scan_pitch, "scan pitch"), pitch_pair(layout_pitch, "layout pitch")
    scan_z, valid = prepare_scan(scan, line_level=False)
    layout_z = prepare_layout(layout)
    full = resampled_shape(scan.shape, scan_p, layout_p)
    start: dict[str, Any] = dict(k90=placement.k90, mirror=placement.mirror,
                                 polarity=placement.polarity, coarse_ncc=placement.ncc)
    method = f"ncc-coarse+ecc-{motion}"
    try:
        matrix, scan_z = fit_global(placement.polarity * scan_z, valid, layout_z, placement.matrix,
                                    full, MOTIONS[motion], int(np.log2(placement.factor)) + 1,
                                    line_level)
    except RegistrationFailed as err:
        return failure(placement.matrix, start, method,
                       f"{err}; coarse placement ncc {placement.ncc:.2f} is kept")
    row_shift, gain, (ncc, residual, covered) = None, None, quality(scan_z, valid, layout_z,
                                                                      matrix, None)
    if drift:
        shift = fit_row_shift(scan_z, layout_z, matrix)
        if shift is not None:
            with_rows = quality(scan_z, valid, layout_z, matrix, shift)
            gain = with_rows[0] - ncc
            if gain > 0:
                row_shift, (ncc, residual, covered), method = shift, with_rows, method + "+rows"
    overlap = covered / min(footprint_area(matrix, scan.shape), layout.size)
    return judge(Registration(matrix, scale=linear_scale(matrix, scan_p, layout_p), ncc=ncc,
                              residual=residual, overlap=overlap, converged=True, method=method,
                              message="", row_shift=row_shift, drift_gain=gain, **start), min_ncc)


def failure(matrix: np.ndarray, start: dict, method: str, message: str) -> Registration:
    """A falsy :class:`Registration` carrying the coarse matrix and the reason."""
    return Registration(matrix, scale=np.nan, ncc=np.nan, residual=np.nan, overlap=0.0,
                        converged=False, method=method, message=message, **start)


def judge(result: Registration, min_ncc: float) -> Registration:
    """``result`` with ``success`` and ``message`` set from its NCC and overlap."""
    summary = (f"ncc {result.ncc:.3f}, overlap {result.overlap:.2f}, scale {result.scale:.4f}, "
               f"k90 {result.k90}, mirror {result.mirror}, polarity {result.polarity:+d}")
    if result.overlap < MIN_OVERLAP:
        message = (f"registration failed: the scan covers only {result.overlap:.0%} of the smaller "
                   f"image (need {MIN_OVERLAP:.0%}); {summary}")
    elif not result.ncc >= min_ncc:
        message = (f"registration failed: ncc {result.ncc:.3f} < min_ncc {min_ncc}; the scan may "
                   f"not show this layout, or give the right pitch; {summary}")
    else:
        return replace(result, success=True, message=summary)
    return replace(result, message=message)


def register(scan: np.ndarray, layout: np.ndarray, scan_pitch: float | tuple[float, float],
             layout_pitch: float | tuple[float, float], *, motion: str = "affine",
             drift: bool = False, max_scale_error: float = 0.08, scale_step: float = 0.02,
             max_angle_deg: float = 6.0, orientations=ORIENTATIONS, polarity: int | None = None,
             line_level: bool = True, min_ncc: float = 0.5) -> Registration:
    """Register an AFM scan to its layout: coarse NCC search, then ECC refinement.

    Parameters
    ----------
    scan
        2-D heights (metres or any unit), rows = slow-scan axis, NaN where not measured.
    layout
        2-D layout (levels or heights), larger or smaller than the scan's footprint.
    scan_pitch
        Nominal scan pixel size ``(dy, dx)`` or one value, metres (from the scan's metadata).
    layout_pitch
        Layout pixel size ``(dy, dx)`` or one value, metres.
    motion, drift, min_ncc
        See :func:`refine`.
    max_scale_error, scale_step, max_angle_deg, orientations, polarity, line_level
        See :func:`coarse_placement`.

    Returns
    -------
    Registration
        Falsy with a ``message`` on failure; never raises for a scan that does not match.
    """
    placement = coarse_placement(scan, layout, scan_pitch, layout_pitch,
                                 max_scale_error=max_scale_error, scale_step=scale_step,
                                 max_angle_deg=max_angle_deg, orientations=orientations,
                                 polarity=polarity, line_level=line_level)
    return refine(scan, layout, scan_pitch, layout_pitch, placement, motion=motion, drift=drift,
                  line_level=line_level, min_ncc=min_ncc)


def map_points(result: Registration | Placement, points: np.ndarray) -> np.ndarray:
    """Scan points ``(n, 2)`` as ``(x, y)`` scan pixels → ``(n, 2)`` layout pixels."""
    return apply_points(result.matrix, points, getattr(result, "row_shift", None))


def warp_to_layout(scan: np.ndarray, result: Registration,
                   layout_shape: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """The scan resampled (bilinear) onto the layout grid through ``result``.

    Parameters
    ----------
    scan
        The 2-D scan that was registered, any unit.
    result
        Its :class:`Registration`.
    layout_shape
        ``(rows, columns)`` of the layout grid, pixels.

    Returns
    -------
    (warped, valid)
        float64 heights in the scan's unit on the layout grid (NaN where the scan does not
        reach) and the boolean mask of the covered pixels.
    """
    z = np.asarray(scan, dtype=np.float64)
    finite = np.isfinite(z)
    maps = source_coordinates(result.matrix, (layout_shape[0], layout_shape[1]), result.row_shift)
    warped = cv2.remap(np.where(finite, z, 0.0), *maps, cv2.INTER_LINEAR,
                       borderMode=cv2.BORDER_CONSTANT, borderValue=0.0)
    valid = remap(finite.astype(np.float32), maps) > 0.999
    return np.where(valid, warped, np.nan), valid


def refined(result: Registration, factor: int) -> Registration:
    """``result`` re-expressed for a layout grid ``factor`` times finer (pitch / ``factor``).

    With pixel centres at integers, layout pixel ``x`` sits at fine pixel ``factor·x + (factor−1)/2``;
    warping through the returned registration onto ``factor``× the layout shape samples the scan
    at the finer pitch instead of interpolating an already-warped image.
    """
    if int(factor) != factor or factor < 1:
        raise InputError(f"grid refinement factor must be an integer >= 1; got {factor!r}")
    k, c = float(factor), (factor - 1) / 2
    to_fine = np.array([[k, 0.0, c], [0.0, k, c], [0.0, 0.0, 1.0]])
    return replace(result, matrix=to_fine @ np.asarray(result.matrix))


@dataclass(frozen=True)
class OnLayout:
    """A registered scan sampled on its layout's grid, or on one ``factor`` times finer.

    ``height``: (factor·rows, factor·columns) in the scan's unit, 0 where the scan does not reach;
    ``valid``: where it does; ``coarse``: the samples averaged back onto the layout's own pixels
    (NaN where any is missing), for the :func:`overlay`; ``pitch`` (dy, dx) and ``origin`` (the
    centre of pixel (0, 0), None when the layout has none) of the sampled grid, metres.
    """

    height: np.ndarray
    valid: np.ndarray
    coarse: np.ndarray
    pitch: tuple[float, float]
    origin: tuple[float, float] | None


def sample_on_layout(scan: np.ndarray, result: Registration, layout_shape: tuple[int, int],
                     layout_pitch: tuple[float, float], layout_origin: tuple[float, float] | None = None,
                     factor: int = 1) -> OnLayout:
    """The scan warped through ``result`` onto the layout grid refined ``factor`` times (:func:`refined`).

    Parameters
    ----------
    scan : numpy.ndarray
        The 2-D scan that was registered, any unit.
    result : Registration
        Its registration to the layout.
    layout_shape : (int, int)
        ``(rows, columns)`` of the layout.
    layout_pitch : (float, float)
        The layout's pitch, metres; the samples are ``factor`` times finer.
    layout_origin : (float, float), optional
        Centre of the layout's pixel (0, 0), metres; the fine grid's first centre is
        ``(factor − 1) / 2`` fine pixels before it.
    factor : int
        Grid refinement, >= 1.
    """
    rows, cols = layout_shape
    warped, valid = warp_to_layout(scan, refined(result, factor), (rows * factor, cols * factor))
    pitch = (layout_pitch[0] / factor, layout_pitch[1] / factor)
    origin = None if layout_origin is None else (layout_origin[0] - (factor - 1) / 2 * pitch[0],
                                                 layout_origin[1] - (factor - 1) / 2 * pitch[1])
    coarse = warped.reshape(rows, factor, cols, factor).mean(axis=(1, 3))
    return OnLayout(np.where(valid, warped, 0.0), valid, coarse, pitch, origin)


SAMPLE_BYTES_PER_PIXEL = 32
"""Peak memory of :func:`sample_on_layout` per pixel of the refined grid, bytes: the float64
coordinates of every pixel (x, y and the homogeneous w) and their float32 maps
(:func:`~labflow.afm.register_grid.source_coordinates`, 3 × 8 + 2 × 4 B); the float64 warp, its
masked copy and the mask that follow fit in the same."""
DRIFT_BYTES_PER_PIXEL = 16
"""More per refined pixel where a drift correction is applied: two float64 arrays of the
fixed-point inversion of the per-row shift."""
SCAN_BYTES_PER_PIXEL = 13
"""Per pixel of the scan: its float64 copy with non-finite values zeroed, the boolean mask of
finite values and that mask as float32 (8 + 1 + 4 B)."""


def sample_on_layout_bytes(scan_shape: tuple[int, ...], layout_shape: tuple[int, int], factor: int = 1,
                           drift: bool = False) -> int:
    """Memory :func:`sample_on_layout` needs at its peak, bytes (an upper bound).

    Parameters
    ----------
    scan_shape : (int, int)
        ``(rows, columns)`` of the scan, pixels (the scan itself, already in memory, is not counted).
    layout_shape : (int, int)
        ``(rows, columns)`` of the layout, pixels.
    factor : int
        Grid refinement (the recipe's ``upsample``); the refined grid has ``factor²`` times the
        layout's pixels.
    drift : bool
        Whether the registration carries a per-row drift correction.

    Returns
    -------
    int
        :data:`SAMPLE_BYTES_PER_PIXEL` (+ :data:`DRIFT_BYTES_PER_PIXEL` with drift) per refined
        pixel, plus :data:`SCAN_BYTES_PER_PIXEL` per scan pixel.
    """
    refined_px = layout_shape[0] * layout_shape[1] * factor**2
    per_px = SAMPLE_BYTES_PER_PIXEL + (DRIFT_BYTES_PER_PIXEL if drift else 0)
    return per_px * refined_px + SCAN_BYTES_PER_PIXEL * scan_shape[0] * scan_shape[1]


def corner_error(result: Registration | Placement, true_matrix: np.ndarray,
                 scan_shape: tuple[int, int]) -> np.ndarray:
    """Distance, in layout pixels, between where ``result`` and ``true_matrix`` put each of the
    four corner pixel centres of a scan of ``scan_shape`` (order: TL, TR, BL, BR)."""
    rows, cols = scan_shape
    corners = np.array([[0, 0], [cols - 1, 0], [0, rows - 1], [cols - 1, rows - 1]], dtype=float)
    return np.linalg.norm(map_points(result, corners) - apply_points(true_matrix, corners), axis=1)


def overlay(layout: np.ndarray, warped: np.ndarray, polarity: int = 1) -> np.ndarray:
    """An RGB check image: layout in magenta, warped scan in green (grey where they agree).

    Parameters
    ----------
    layout
        2-D layout, any unit.
    warped
        Scan on the layout grid (from :func:`warp_to_layout`; NaN where absent, shown as pure
        magenta).
    polarity
        The registration's polarity; −1 shows the scan's heights flipped.

    Returns
    -------
    numpy.ndarray
        uint8 array ``(rows, columns, 3)``; each image is stretched between its 1st and 99th
        percentile over the pixels the scan covers.
    """
    if layout.shape != warped.shape:
        raise InputError(f"overlay needs equal shapes: layout {layout.shape} vs warped {warped.shape}")
    covered = np.isfinite(warped)
    magenta = stretch(np.asarray(layout, dtype=float), covered)
    green = np.where(covered, stretch(polarity * np.nan_to_num(warped), covered), 0).astype(np.uint8)
    return np.stack([magenta, green, magenta], axis=-1)


def stretch(image: np.ndarray, where: np.ndarray) -> np.ndarray:
    """``image`` mapped to 0..255 (uint8) between its 1st and 99th percentile over ``where``."""
    low, high = np.percentile(image[where], [1, 99]) if where.any() else (0.0, 1.0)
    return np.round(np.clip((image - low) / ((high - low) or 1.0), 0, 1) * 255).astype(np.uint8)
