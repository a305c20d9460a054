"""RAW mosaic to linear RGB as supplement B.4 (after Brooks et al. 2019), vectorised.

1. Channel packing and level normalisation: each Bayer plane ``c`` of ``R, G1, B, G2`` becomes
   ``P_c = (Y_c - b_c) / (W - b_c)`` clamped to [0, 1] (a dark frame, when given, replaces ``b_c``
   pixel by pixel).
2. White balance: ``g = w / w_G`` multiplies each plane.
3. Bilinear demosaicing: each plane is bilinearly upsampled to the full grid, each from its own
   sample positions in the 2x2 cell, so the colour planes stay registered; ``G`` is the mean of the
   upsampled ``G1`` and ``G2``.
4. Vignetting: division by the shading mask ``M`` of a white reference processed the same way,
   ``M = mean over R, G, B`` normalised to unit mean (so a correctly exposed image stays in range),
   then a clamp to [0, 1].

Planes are ``(H/2, W/2)`` float32; output is ``(3, H, W)`` float32 with channels R, G, B.
"""

from __future__ import annotations

import numpy as np

from labflow.capture.raw import RawFrame
from labflow.errors import InputError
from labflow.robust import robust_sigma

PLANES = ("R", "G1", "B", "G2")


def _offsets(frame: RawFrame) -> list[tuple[int, int]]:
    return [frame.position("R"), frame.position("G"), frame.position("B"), frame.position("G", True)]


def pack(frame: RawFrame, dark: np.ndarray | None = None,
         gains: np.ndarray | None = None) -> np.ndarray:
    """Step 1 (and 2 where ``gains`` are given): the Bayer planes ``R, G1, B, G2``, shape (4, H/2, W/2).

    Each plane is ``clip((Y - b) / (W - b), 0, 1)``, times its gain when ``gains`` (4,) are given
    (computed in one pass as ``clip((Y - b) g / (W - b), 0, g)``, the same numbers).

    Parameters
    ----------
    frame
        The RAW frame.
    dark
        Optional dark frame (H, W), DN, subtracted instead of the black levels.
    gains
        Optional white-balance gains of the four planes (:func:`wb_gains`).
    """
    y = np.asarray(frame.mosaic)
    if dark is not None:
        dark = np.asarray(dark, dtype=np.float32)
        if dark.shape != y.shape:
            raise InputError(f"dark frame is {dark.shape[0]}x{dark.shape[1]} but the capture "
                             f"{frame.source_name} is {y.shape[0]}x{y.shape[1]}; use a dark frame of "
                             f"the same camera mode")
    black = dict(zip(((0, 0), (0, 1), (1, 0), (1, 1)), frame.black_level))
    g = np.ones(4) if gains is None else np.asarray(gains, dtype=np.float64)
    out = np.empty((4, y.shape[0] // 2, y.shape[1] // 2), np.float32)
    for k, (r, c) in enumerate(_offsets(frame)):
        b = black[(r, c)]
        base = dark[r::2, c::2] if dark is not None else np.float32(b)
        np.subtract(y[r::2, c::2], base, out=out[k], dtype=np.float32)
        out[k] *= np.float32(g[k] / (frame.white_level - b))
        np.clip(out[k], 0.0, np.float32(g[k]), out=out[k])
    return out


def wb_gains(frame: RawFrame) -> np.ndarray:
    """Step 2: the gains ``w / w_G`` for the planes ``R, G1, B, G2`` (G1 and G2 both by G)."""
    w = np.asarray(frame.white_balance, dtype=np.float64)
    return np.array([w[0], w[1], w[2], w[3]]) / w[1]


def upsample(plane: np.ndarray, offset: tuple[int, int], out: np.ndarray | None = None) -> np.ndarray:
    """Bilinear upsampling of one Bayer plane to the full grid from its samples at ``offset``.

    Sample ``(i, j)`` of the plane sits at full-grid pixel ``(2 i + dr, 2 j + dc)``; values between
    samples are bilinear, beyond the outermost samples they repeat the edge. ``out``: an optional
    contiguous float32 (2h, 2w) array to write into.
    """
    import cv2

    h, w = plane.shape
    dr, dc = offset
    m = np.array([[0.5, 0.0, -0.5 * dc], [0.0, 0.5, -0.5 * dr]])  # full grid -> plane coordinates
    return cv2.warpAffine(np.ascontiguousarray(plane, dtype=np.float32), m, (2 * w, 2 * h), dst=out,
                          flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP, borderMode=cv2.BORDER_REPLICATE)


def demosaic(planes: np.ndarray, frame: RawFrame) -> np.ndarray:
    """Step 3: bilinear demosaicing of white-balanced planes ``(4, H/2, W/2)`` to RGB ``(3, H, W)``."""
    off = _offsets(frame)
    h, w = planes.shape[1:]
    rgb = np.empty((3, 2 * h, 2 * w), np.float32)
    import cv2

    upsample(planes[0], off[0], rgb[0])
    upsample(planes[2], off[2], rgb[2])
    half = np.float32(0.5)  # G = (U{G1} + U{G2}) / 2, the halving done on the quarter-size planes
    upsample(planes[1] * half, off[1], rgb[1])
    cv2.add(rgb[1], upsample(planes[3] * half, off[3]), dst=rgb[1])
    return rgb


def linear_rgb(frame: RawFrame, white: np.ndarray | None = None, dark: np.ndarray | None = None,
               hot_pixels: np.ndarray | None = None, eps: float = 1e-6) -> np.ndarray:
    """RAW frame to linear RGB in [0, 1], shape (3, H, W) float32, exactly as B.4.

    Parameters
    ----------
    frame
        The RAW frame.
    white
        Shading mask (H, W) from :func:`shading_mask` of a white reference; ``None`` skips step 4.
    dark
        Dark frame (H, W), DN, subtracted in place of the black levels.
    hot_pixels
        Boolean (H, W) mask of defective pixels (:func:`find_hot_pixels`), repaired before step 1 by
        the median of their same-colour neighbours (in the dark frame too).
    eps
        The small constant of ``X / (M + eps)``.

    Raises
    ------
    InputError
        For references of another size, a white mask with a dead region (:func:`check_white_mask`)
        or a dark frame brighter than the capture (:func:`check_dark`).
    """
    if hot_pixels is not None:
        frame = repair_hot_pixels(frame, hot_pixels)
        if dark is not None:
            dark = _median_fill(np.asarray(dark, np.float32), np.asarray(hot_pixels, bool))
    if dark is not None:
        check_dark(np.asarray(dark), frame)
    rgb = demosaic(pack(frame, dark, wb_gains(frame)), frame)
    if white is not None:
        white = np.asarray(white, dtype=np.float32)
        if white.shape != rgb.shape[1:]:
            raise InputError(f"white reference is {white.shape[0]}x{white.shape[1]} but the capture "
                             f"{frame.source_name} is {rgb.shape[1]}x{rgb.shape[2]}; use a white "
                             f"reference taken in the same camera mode")
        check_white_mask(white, "white reference")
        rgb /= np.maximum(white, 0.0) + np.float32(eps)
    return np.minimum(rgb, 1.0, out=rgb)  # every value is already >= 0


def shading_mask(white_frame: RawFrame, dark: np.ndarray | None = None) -> np.ndarray:
    """B.4 step 4 mask: the mean of R, G, B of a white reference after steps 1-3, over its mean.

    Steps 1-3 end without a clamp, so a white-balanced channel above full scale keeps its shading.

    Returns
    -------
    ndarray
        (H, W) float32 with unit mean.

    Raises
    ------
    InputError
        For a white reference with no signal.
    """
    rgb = demosaic(pack(white_frame, dark, wb_gains(white_frame)), white_frame)
    m = rgb.mean(axis=0)
    level = float(m.mean())
    if not level > 1e-3:
        raise InputError(f"white reference {white_frame.source_name} has no signal (mean {level:.2e} "
                         f"of full scale); expose a uniform white target")
    return m / np.float32(level)


def find_hot_pixels(dark: np.ndarray, threshold: float = 8.0) -> np.ndarray:
    """Hot or stuck pixels of a dark frame (H, W): beyond ``threshold`` robust sigmas of the local median.

    The comparison is within each Bayer plane (3x3 same-colour neighbours); sigma is 1.4826 times the
    median absolute deviation of the plane's residual.
    """
    import cv2

    d = np.asarray(dark, dtype=np.float32)
    mask = np.zeros(d.shape, bool)
    for r in (0, 1):
        for c in (0, 1):
            p = np.ascontiguousarray(d[r::2, c::2])
            res = p - cv2.medianBlur(p, 3)
            sigma = robust_sigma(res)
            mask[r::2, c::2] = np.abs(res) > threshold * max(sigma, 0.5)
    return mask


def repair_hot_pixels(frame: RawFrame, mask: np.ndarray) -> RawFrame:
    """A copy of ``frame`` with the masked pixels replaced by the median of same-colour neighbours."""
    import dataclasses

    mask = np.asarray(mask, bool)
    if mask.shape != frame.mosaic.shape:
        raise InputError(f"hot-pixel mask {mask.shape} does not match the capture {frame.mosaic.shape}")
    return dataclasses.replace(frame, mosaic=_median_fill(np.asarray(frame.mosaic, np.float32), mask))


def _median_fill(y: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """``y`` (H, W) with masked pixels set to the 3x3 same-colour median (a new array)."""
    import cv2

    if mask.shape != y.shape:
        raise InputError(f"hot-pixel mask {mask.shape} does not match the frame {y.shape}")
    y = y.copy()
    for r in (0, 1):
        for c in (0, 1):
            p = np.ascontiguousarray(y[r::2, c::2])
            m = mask[r::2, c::2]
            p[m] = cv2.medianBlur(p, 3)[m]
            y[r::2, c::2] = p
    return y


def clipped(frame: RawFrame, fraction: float = 0.999) -> np.ndarray:
    """Which RGB pixels (3, H, W) draw on a raw sample at or above ``fraction`` of the white level."""
    y = np.asarray(frame.mosaic)
    planes = np.stack([(y[r::2, c::2] >= fraction * frame.white_level).astype(np.float32)
                       for r, c in _offsets(frame)])
    return demosaic(planes, frame) > 0


def floored(frame: RawFrame) -> np.ndarray:
    """Which RGB pixels (3, H, W) draw on a raw sample at or below its black level (clipped to 0)."""
    y = np.asarray(frame.mosaic)
    black = dict(zip(((0, 0), (0, 1), (1, 0), (1, 1)), frame.black_level))
    planes = np.stack([(y[r::2, c::2] <= black[(r, c)]).astype(np.float32) for r, c in _offsets(frame)])
    return demosaic(planes, frame) > 0


WHITE_MAX_CLIPPED = 1e-3
"""Largest share of a white reference's pixels that may sit at the white level (else its mask is false)."""


def dark_reference(frame: RawFrame) -> tuple[np.ndarray, dict[str, float]]:
    """A dark frame's hot-pixel map (:func:`find_hot_pixels`) and its quality: hot pixels, mean DN."""
    hot = find_hot_pixels(frame.mosaic)
    return hot, {"hot_pixels": int(hot.sum()), "mean_dn": float(np.mean(frame.mosaic))}


def white_reference(frame: RawFrame, clipped: int) -> tuple[np.ndarray, dict[str, float]]:
    """A white frame's B.4 shading mask (:func:`shading_mask`) and its range (``mask_min``, ``mask_max``).

    Parameters
    ----------
    frame : RawFrame
        The white (flat-field) reference, frames averaged.
    clipped : int
        Pixels at the white level in any of its frames (:func:`labflow.capture.raw.clipped_count`).

    Raises
    ------
    InputError
        If more than :data:`WHITE_MAX_CLIPPED` of the pixels are clipped: the mask would flatten there;
        if the mask has a dead region (:func:`check_white_mask`).
    """
    if clipped > WHITE_MAX_CLIPPED * frame.mosaic.size:
        raise InputError(f"white reference {frame.source_name} is clipped in {clipped} pixels; "
                         f"expose it below saturation so its shading mask is true")
    mask = shading_mask(frame)
    check_white_mask(mask, f"white reference {frame.source_name}")
    return mask, {"mask_min": float(mask.min()), "mask_max": float(mask.max())}


WHITE_DEAD_LEVEL = 0.2
"""Lowest shading-mask value, relative to the mask's median, of a usable white reference.

A lens's vignetting, even wide open, darkens the corners by at most about 2 EV (0.25 of the centre;
cos^4 of a 30 degree field is 0.56), so a flat field below 0.2 of its median is not shading but a
dead region (dust, an obstruction, a covered area) where dividing by the mask would amplify the
capture five times or more, up to the clamp."""
WHITE_DEAD_MAX_PIXELS = 16
"""Pixels below :data:`WHITE_DEAD_LEVEL` a white reference may have (isolated dead pixels, not a region)."""


def check_white_mask(mask: np.ndarray, what: str) -> None:
    """Refuse a shading mask with a dead region (see :data:`WHITE_DEAD_LEVEL`).

    Parameters
    ----------
    mask
        Shading mask (H, W), unit mean, dimensionless.
    what
        The reference's name, for the message.

    Raises
    ------
    InputError
        When more than :data:`WHITE_DEAD_MAX_PIXELS` pixels lie below ``WHITE_DEAD_LEVEL`` times
        its median, or the mask is not finite.
    """
    m = np.asarray(mask, np.float64)
    median = float(np.median(m))
    if not (np.all(np.isfinite(m)) and median > 0):
        raise InputError(f"{what}: its shading mask is not finite and positive (median {median:g}); "
                         f"ingest the white reference again")
    dead = int(np.count_nonzero(m < WHITE_DEAD_LEVEL * median))
    if dead > WHITE_DEAD_MAX_PIXELS:
        share = 100 * dead / m.size
        raise InputError(f"{what} has a dead region: {dead} pixels ({share:.2g}%) below "
                         f"{WHITE_DEAD_LEVEL:g} of its median (lowest {float(m.min()) / median:.3g}); "
                         f"lens shading never falls that far, so take a white reference of a uniform "
                         f"target filling the frame")


DARK_NOISE_SIGMAS = 3.0
"""How many robust sigmas of the dark frame its median may lie above the capture's median."""


def check_dark(dark: np.ndarray, frame: RawFrame) -> None:
    """Refuse a dark frame brighter than the capture it is subtracted from.

    A capture is the dark signal plus light, so in each Bayer plane its median is at or above the
    dark frame's median except for noise. The dark frame's median may exceed the capture's by at
    most :data:`DARK_NOISE_SIGMAS` robust sigmas of that plane of the dark frame (1.4826 MAD: its
    read noise and fixed pattern) and at least 1 DN; more means the frame is not this capture's dark
    (a lit frame, another exposure or gain), and subtracting it would clip the capture to zero.

    Parameters
    ----------
    dark
        Dark frame (H, W), DN.
    frame
        The capture, DN.

    Raises
    ------
    InputError
        Naming the plane, both medians and the margin.
    """
    d, y = np.asarray(dark, np.float64), np.asarray(frame.mosaic)
    for (r, c), name in zip(_offsets(frame), PLANES):
        plane = d[r::2, c::2].ravel()
        step = max(1, plane.size // 250_000)  # a regular subsample gives the same medians
        sample = plane[::step]
        dark_median = float(np.median(sample))
        capture_median = float(np.median(y[r::2, c::2].ravel()[::step]))
        margin = max(DARK_NOISE_SIGMAS * robust_sigma(sample, dark_median), 1.0)
        if dark_median > capture_median + margin:
            raise InputError(f"dark frame is brighter than the capture {frame.source_name}: its {name} "
                             f"median is {dark_median:.1f} DN against {capture_median:.1f} DN (more than "
                             f"{margin:.1f} DN, {DARK_NOISE_SIGMAS:g} sigma of the dark frame); use a dark "
                             f"frame taken with the capture's exposure and gain, lens covered")
