"""Modulation transfer functions: from a PSF (|OTF|) and from a slanted edge (ISO 12233, as sfrmat5).

Frequencies are in cycles per pixel inside; :meth:`MtfCurve.cy_per_mm` converts with the sensor pitch.

The slanted-edge method follows P. D. Burns' sfrmat5 (ISO 12233:2023 reference implementation) step
by step: a horizontal edge is turned vertical; per row, the centroid of the [0.5, -0.5] derivative
under a Tukey (alpha = 1, Hann) window gives the edge location; a polynomial (order 5) is fitted to
the locations, the windows are re-centred on it and the fit repeated; rows are cut to a whole number
of phase cycles of the linear fit; pixels are projected along the fitted edge into 4x oversampled bins
(the ESF); its [0.5, 0, -0.5] derivative (the LSF) is centred on its peak and Tukey-windowed; the
modulus of its DFT, normalised at zero frequency, is divided by the derivative filter's response.
The frequency axis is scaled by the cosine of the edge angle.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from dataclasses import field as dataclass_field
from typing import Any

import numpy as np

from labflow.errors import InputError

LUMINANCE_WEIGHTS = (0.213, 0.715, 0.072)  # sfrmat5's default R, G, B weights
MIN_ANGLE_DEG = 1.0
CLIP_MIN_SHARE = 1e-3
"""Share of an edge region's pixels at the saturation level (or at zero / black) that marks a side clipped.

A clipped side of an edge is a plateau covering a large part of the region (tens of %); an exposure
that only reaches a limit in noise touches it at isolated pixels (the real sfrmat5 edges reach their
own maximum at 0.01-0.02 % of their pixels), so 0.1 % separates the two. A clipped side flattens the
edge-spread function and raises the MTF (+83 % at MTF50 for a bright side cut at 60 % of its step)."""


@dataclass(frozen=True)
class MtfCurve:
    """One MTF curve with its 50 % and 10 % frequencies (cycles/pixel; ``nan`` if never reached)."""

    frequencies_cy_per_px: np.ndarray
    mtf: np.ndarray
    mtf50_cy_per_px: float
    mtf10_cy_per_px: float

    def cy_per_mm(self, pitch_m: float) -> np.ndarray:
        """The frequency axis in cycles/mm for a sensor pitch in metres."""
        return self.frequencies_cy_per_px / (pitch_m * 1e3)

    def as_dict(self, pitch_m: float | None = None) -> dict[str, object]:
        """JSON-ready: the four fields, plus cycles/mm values where ``pitch_m`` (metres) is given."""
        out: dict[str, object] = {
            "mtf50_cy_per_px": _json_float(self.mtf50_cy_per_px),
            "mtf10_cy_per_px": _json_float(self.mtf10_cy_per_px),
            "frequencies_cy_per_px": [float(f) for f in self.frequencies_cy_per_px],
            "mtf": [float(m) for m in self.mtf]}
        if pitch_m is not None:
            out["mtf50_cy_per_mm"] = _json_float(self.mtf50_cy_per_px / (pitch_m * 1e3))
            out["mtf10_cy_per_mm"] = _json_float(self.mtf10_cy_per_px / (pitch_m * 1e3))
        return out


def _json_float(x: float) -> float | None:
    return float(x) if np.isfinite(x) else None


def mtf_crossing(frequencies: np.ndarray, mtf: np.ndarray, level: float) -> float:
    """Frequency where the MTF first falls below ``level``, linearly interpolated (``nan`` if never)."""
    below = np.nonzero(np.asarray(mtf) < level)[0]
    if not below.size or below[0] == 0:
        return float("nan")
    i = int(below[0])
    f0, f1, m0, m1 = frequencies[i - 1], frequencies[i], mtf[i - 1], mtf[i]
    return float(f0 + (m0 - level) * (f1 - f0) / (m0 - m1))


def _curve(freq: np.ndarray, mtf: np.ndarray) -> MtfCurve:
    return MtfCurve(freq, mtf, mtf_crossing(freq, mtf, 0.5), mtf_crossing(freq, mtf, 0.1))


# ---------------------------------------------------------------------------------------------------
# MTF from a PSF


@dataclass(frozen=True)
class PsfMtf:
    """The MTF of a sampled PSF: the 2-D |OTF| and its x cut, y cut and azimuthal average."""

    otf: np.ndarray  # |OTF|, (rows, columns), zero frequency at [0, 0]
    x: MtfCurve
    y: MtfCurve
    radial: MtfCurve
    pitch_m: float | None = None
    pixel_aperture_corrected: bool = False

    def per_mm(self, cy_per_px: float) -> float:
        """A frequency in cycles/pixel as cycles/mm, from the carried sensor pitch."""
        if self.pitch_m is None:
            raise InputError("this MTF has no sensor pitch; pass pitch_m to psf_mtf for cycles/mm")
        return cy_per_px / (self.pitch_m * 1e3)


def psf_mtf(psf: np.ndarray, pitch_m: float | None = None, pixel_aperture: bool = False,
            size: int | None = None) -> PsfMtf:
    """MTF of a PSF: ``|FFT(psf)|`` normalised at zero frequency.

    Parameters
    ----------
    psf
        2-D intensity PSF sampled on the sensor grid (background removed).
    pitch_m
        Sensor pitch, metres; carried for conversions to cycles/mm.
    pixel_aperture
        Divide by the square pixel's aperture response ``|sinc(fx) sinc(fy)|`` (f in cycles/pixel),
        giving the optics' MTF without the pixel's integration.
    size
        Zero-pad to ``size`` x ``size`` before the FFT for a finer frequency grid.

    Returns
    -------
    PsfMtf
        The x and y cuts run from 0 to 0.5 cycles/pixel in steps of ``1/N``; the azimuthal average
        bins ``|f|`` in steps of ``1/N`` and reports each bin at the mean ``|f|`` of its samples.
    """
    p = np.asarray(psf, dtype=np.float64)
    if p.ndim != 2 or min(p.shape) < 4:
        raise InputError(f"PSF for an MTF must be 2-D and at least 4x4 pixels, got shape {p.shape}")
    if not np.all(np.isfinite(p)) or not p.sum() > 0:
        raise InputError("PSF for an MTF must be finite with a positive sum")
    shape = (size, size) if size else p.shape
    if shape[0] < p.shape[0] or shape[1] < p.shape[1]:
        raise InputError(f"MTF padding size {size} is smaller than the PSF {p.shape}")
    otf = np.abs(np.fft.fft2(p, s=shape))
    otf /= otf[0, 0]
    fy = np.fft.fftfreq(shape[0])
    fx = np.fft.fftfreq(shape[1])
    if pixel_aperture:
        otf /= np.abs(np.sinc(fy)[:, None] * np.sinc(fx)[None, :])
    nx, ny = shape[1] // 2 + 1, shape[0] // 2 + 1
    x = _curve(np.abs(fx[:nx]) if shape[1] % 2 else np.r_[fx[:nx - 1], 0.5], otf[0, :nx])
    y = _curve(np.abs(fy[:ny]) if shape[0] % 2 else np.r_[fy[:ny - 1], 0.5], otf[:ny, 0])
    r = np.hypot(fy[:, None], fx[None, :])
    step = 1.0 / max(shape)
    index = np.rint(r / step).astype(int).ravel()
    keep = index <= max(shape) // 2
    counts = np.bincount(index[keep])
    good = counts > 0
    f_mean = np.bincount(index[keep], r.ravel()[keep])[good] / counts[good]
    m_mean = np.bincount(index[keep], otf.ravel()[keep])[good] / counts[good]
    return PsfMtf(otf, x, y, _curve(f_mean, m_mean), pitch_m, pixel_aperture)


# ---------------------------------------------------------------------------------------------------
# Slanted edge (ISO 12233, sfrmat5)


@dataclass(frozen=True)
class EdgeChannel:
    """The e-SFR of one channel of a slanted-edge image."""

    curve: MtfCurve
    edge_angle_deg: float  # from the pixel column axis for a near-vertical edge; +90 when turned
    edge_fit: np.ndarray  # polynomial coefficients (highest first): column = f(row) after turning
    location_px: float  # fitted edge location at the middle row (turned image), pixels


@dataclass(frozen=True)
class EdgeSfr:
    """Slanted-edge SFR per channel (``R, G, B, L`` for colour, ``L`` for one channel)."""

    channels: dict[str, EdgeChannel]
    rotated: bool  # the edge was near horizontal and the image was turned 90 degrees
    oversampling: int
    esf_sampling_px: float  # del2: ESF bin width normal to the edge, pixels
    rows_used: int
    clipping: dict[str, dict[str, int]] = dataclass_field(default_factory=dict)
    """Per clipped channel, pixels at the saturation level (``bright_px``) and at zero / black
    (``dark_px``); only channels with a side clipped (:data:`CLIP_MIN_SHARE`)."""

    @property
    def warnings(self) -> list[str]:
        """One line per clipped channel: which side, how many pixels, and what it does to the MTF."""
        out = []
        for name, c in self.clipping.items():
            sides = [f"{side} side at {level} in {c[key]} px" for side, level, key in
                     (("bright", "the saturation level", "bright_px"), ("dark", "zero/black", "dark_px"))
                     if c[key]]
            out.append(f"channel {name}: edge clipped ({'; '.join(sides)}): its MTF is biased high; "
                       f"expose the edge so neither side reaches a limit")
        return out

    def as_dict(self, pitch_m: float | None = None) -> dict[str, Any]:
        """The JSON shape of ``labflow capture edge-mtf``."""
        channels = {}
        for name, ch in self.channels.items():
            d = ch.curve.as_dict(pitch_m)
            d["edge_angle_deg"] = float(ch.edge_angle_deg)
            channels[name] = d
        out: dict[str, Any] = {"channels": channels, "esf_sampling_px": self.esf_sampling_px,
                                  "rows_used": self.rows_used, "oversampling": self.oversampling,
                                  "clipping": self.clipping, "warnings": self.warnings}
        if pitch_m is not None:
            out["pitch_m"] = pitch_m
        return out


def _round(x: np.ndarray | float) -> np.ndarray:
    """MATLAB's round: halves away from zero."""
    x = np.asarray(x, dtype=np.float64)
    return np.sign(x) * np.floor(np.abs(x) + 0.5)


@functools.lru_cache(maxsize=4096)
def _tukey_full(n: int, alpha: float) -> np.ndarray:
    """Symmetric n-point Tukey window (sfrmat5's ``tukey``), read-only (cached)."""
    if n == 1 or alpha == 0:
        w = np.ones(n)
        w.flags.writeable = False
        return w
    m = (n - 1) / 2.0
    kk = np.minimum(np.arange(n), n - 1 - np.arange(n)).astype(np.float64)
    w = np.where(kk <= alpha * m, 0.5 * (1 + np.cos(np.pi * (kk / (alpha * m) - 1))), 1.0)
    w.flags.writeable = False
    return w


def _tukey_slices(n: int, alpha: float, mid: np.ndarray) -> list[tuple[np.ndarray, np.ndarray]]:
    """sfrmat5's asymmetric Tukey window (``tukey2``) for centres ``mid`` (1-based), grouped.

    Each window is a slice of the symmetric window of length ``2 max(mid, n - mid)``; returns
    ``(row indices, window)`` for every distinct window.
    """
    mid = np.atleast_1d(np.asarray(mid, dtype=np.float64))
    if n < 3:
        return [(np.arange(mid.size), np.ones(n))]
    n2 = _round(2 * np.maximum(mid, n - mid)).astype(int)
    start = np.where(mid >= n / 2, 0, n2 - n)
    keys, inverse = np.unique(np.stack([n2, start]), axis=1, return_inverse=True)
    inverse = inverse.ravel()
    order = np.argsort(inverse, kind="stable")
    bounds = np.searchsorted(inverse[order], np.arange(keys.shape[1] + 1))
    return [(order[bounds[k]:bounds[k + 1]], _tukey_full(int(length), alpha)[first:first + n])
            for k, (length, first) in enumerate(keys.T)]


def _tukey(n: int, alpha: float, mid: float) -> np.ndarray:
    """One sfrmat5 ``tukey2`` window of ``n`` points centred at ``mid`` (1-based)."""
    return _tukey_slices(n, alpha, np.array([mid]))[0][1]


def _deriv(a: np.ndarray, three_tap: bool) -> np.ndarray:
    """sfrmat5's ``deriv1`` along the last axis: [0.5, -0.5] or [0.5, 0, -0.5], end values copied."""
    out = np.empty_like(a)
    if three_tap:
        out[..., 1:-1] = 0.5 * (a[..., 2:] - a[..., :-2])
    else:
        out[..., :-1] = 0.5 * (a[..., 1:] - a[..., :-1])
    out[..., 0] = out[..., 1]
    out[..., -1] = out[..., -2]
    return out


def _fit(loc: np.ndarray, order: int) -> np.ndarray:
    """Polynomial coefficients (highest first) of ``loc`` against row index 0..n-1, fitted scaled."""
    rows = np.arange(loc.size, dtype=np.float64)
    return np.polynomial.Polynomial.fit(rows, loc, order).convert().coef[::-1]


def _locations(c: np.ndarray, alpha: float, mid: np.ndarray) -> np.ndarray:
    """Per-row centroid (1-based, minus the half-pixel FIR phase) of derivative rows ``c`` under
    sfrmat5's stabilised windows ``0.95 tukey2 + 0.05`` centred at ``mid`` (one per row, 1-based)."""
    idx = np.arange(1, c.shape[1] + 1, dtype=np.float64)
    loc = np.empty(c.shape[0])
    mid = np.broadcast_to(np.asarray(mid, dtype=np.float64), (c.shape[0],))
    for rows, window in _tukey_slices(c.shape[1], alpha, mid):
        w = 0.95 * window + 0.05
        block = c if rows.size == c.shape[0] else c[rows]
        loc[rows] = (block @ (w * idx)) / (block @ w) - 0.5
    return loc


def _fir_correction(n: int) -> np.ndarray:
    """sfrmat5's ``fir2fix(n, 3)``: inverse response of the 3-tap derivative, limited to 10."""
    i = np.arange(1, n + 1, dtype=np.float64)
    arg = np.pi * i * 2 / (2 * (n + 1))
    corr = np.minimum(np.abs(arg / np.sin(arg)), 10.0)
    corr[0] = 1.0
    return corr


def _project(a: np.ndarray, fit: np.ndarray, nbin: int) -> np.ndarray:
    """sfrmat5's ``project2``: mean of pixels in ``1/nbin`` px bins of distance along the fitted edge."""
    nlin, npix = a.shape
    nn = npix * nbin
    slope = 1.0 / fit[-2]
    offset = float(_round(nbin * (0 - (nlin - 1) / slope)))
    spread = abs(offset)
    offset = min(offset, 0.0)
    bwidth = int(nn + spread + 150)
    p2 = np.polyval(fit, np.arange(nlin)) - fit[-1]
    x = np.arange(npix, dtype=np.float64)
    ling = np.subtract(x[None, :], p2[:, None])
    ling *= nbin
    np.ceil(ling, out=ling)
    ling += 1 - offset
    np.clip(ling, 1, bwidth, out=ling)
    ling = ling.astype(np.intp).ravel()
    ling -= 1
    counts = np.bincount(ling, minlength=bwidth).astype(np.float64)
    sums = np.bincount(ling, a.ravel(), minlength=bwidth)
    start = int(_round(0.5 * spread))
    for i in np.nonzero(counts[start:start + nn] == 0)[0] + start:  # empty bins only (rare)
        lo, hi = (i + 1, i + 1) if i == 0 else (i - 1, i - 1) if i == start + nn - 1 else (i - 1, i + 1)
        counts[i] = (counts[lo] + counts[hi]) / 2
        sums[i] = (sums[lo] + sums[hi]) / 2
    return sums[start:start + nn] / counts[start:start + nn]


def _centre(c: np.ndarray, centre: float) -> np.ndarray:
    """sfrmat5's ``cent``: shift so that 1-based ``centre`` lands at ``round((n + 1) / 2)``, zero fill."""
    n = c.size
    shift = int(_round(centre - _round((n + 1) / 2)))
    out = np.zeros_like(c)
    if shift > 0:
        out[:n - shift] = c[shift:]
    elif shift < 0:
        out[-shift:] = c[:n + shift]
    else:
        out[:] = c
    return out


def edge_clipping(saturated: np.ndarray | None, floored: np.ndarray | None) -> dict[str, dict[str, int]]:
    """Channels of an edge image with a side clipped: pixels at saturation and at zero / black.

    Parameters
    ----------
    saturated, floored
        Boolean maps, (rows, columns) or (rows, columns, 3), of pixels at the saturation level and at
        zero / the black level; ``None`` where unknown. ``L`` of a colour image counts a pixel where
        any of R, G, B is at the limit.

    Returns
    -------
    dict
        ``{channel: {"bright_px": n, "dark_px": m}}`` for channels where either count reaches
        :data:`CLIP_MIN_SHARE` of the pixels.
    """
    maps = [np.asarray(m, bool) for m in (saturated, floored) if m is not None]
    if not maps:
        return {}
    shape = maps[0].shape
    empty = np.zeros(shape, bool)
    hi = empty if saturated is None else np.asarray(saturated, bool)
    lo = empty if floored is None else np.asarray(floored, bool)
    if len(shape) == 3:
        planes = {"R": (hi[..., 0], lo[..., 0]), "G": (hi[..., 1], lo[..., 1]), "B": (hi[..., 2], lo[..., 2]),
                  "L": (hi.any(axis=2), lo.any(axis=2))}
    else:
        planes = {"L": (hi, lo)}
    out = {}
    for name, (h, low) in planes.items():
        counts = {"bright_px": int(h.sum()), "dark_px": int(low.sum())}
        limit = CLIP_MIN_SHARE * h.size
        counts = {k: (v if v >= limit else 0) for k, v in counts.items()}
        if any(counts.values()):
            out[name] = counts
    return out


def edge_sfr(image: np.ndarray, npol: int = 5, nbin: int = 4, alpha: float = 1.0,
             weights: tuple[float, float, float] = LUMINANCE_WEIGHTS, saturated: np.ndarray | None = None,
             floored: np.ndarray | None = None) -> EdgeSfr:
    """ISO 12233 slanted-edge SFR of an edge region, as sfrmat5 computes it.

    Parameters
    ----------
    image
        The region of interest: (rows, columns) or (rows, columns, 3) RGB, linear or not (the SFR is
        of the values given). The edge must cross two opposite sides of the region.
    npol
        Order of the polynomial fitted to the edge locations (1-5).
    nbin
        Oversampling of the edge-spread function.
    alpha
        Tukey window parameter (1 = Hann).
    weights
        R, G, B weights of the luminance channel ``L`` of a colour image.
    saturated, floored
        Optional boolean maps of ``image``'s shape: pixels at the saturation level and at zero /
        black (:func:`edge_clipping`); a clipped side is reported in ``clipping`` and ``warnings``.

    Returns
    -------
    EdgeSfr
        Per channel the SFR from 0 to about 1 cycle/pixel (sfrmat5's output range), MTF50 and MTF10
        (first crossings, linearly interpolated) and the edge angle; the channels with a clipped side.

    Raises
    ------
    InputError
        For a region with no edge (contrast under 5 %), an edge that does not cross the region, or an
        edge within 1 degree of the pixel axes.
    """
    a = np.asarray(image, dtype=np.float64)
    for what, m in (("saturated", saturated), ("floored", floored)):
        if m is not None and np.shape(m) != a.shape:
            raise InputError(f"{what}-pixel map {np.shape(m)} does not match the edge image {a.shape}")
    clipping = edge_clipping(saturated, floored)
    names: tuple[str, ...]
    if a.ndim == 3 and a.shape[2] == 3:
        lum = a @ np.asarray(weights, dtype=np.float64)
        stack, names = np.concatenate([np.moveaxis(a, 2, 0), lum[None]]), ("R", "G", "B", "L")
    elif a.ndim == 2:
        stack, names = a[None], ("L",)
    else:
        raise InputError(f"slanted-edge image must be (rows, columns) or (rows, columns, 3), got {a.shape}")
    if min(stack.shape[1:]) < 20 or not np.all(np.isfinite(stack)):
        raise InputError(f"slanted-edge region {stack.shape[1]}x{stack.shape[2]} must be finite and at "
                         f"least 20 px on each side")
    if not 1 <= npol <= 5:
        raise InputError(f"edge polynomial order {npol} must be 1 to 5")
    # Turn a horizontal edge vertical (tested on G of colour images, as sfrmat5's rotatev2).
    test = stack[1] if len(names) > 1 else stack[0]
    testv = abs(test[-4].mean() - test[2].mean())
    testh = abs(test[:, -4].mean() - test[:, 2].mean())
    rotated = bool(testv > testh)
    if rotated:
        stack = np.stack([np.rot90(s) for s in stack])
    nlin, npix = stack.shape[1:]
    tleft = stack[0][:, :5].sum()
    tright = stack[0][:, npix - 6:].sum()
    left, right = stack[0][:, :5].mean(), stack[0][:, npix - 6:].mean()  # sfrmat5 sums 5 and 6 columns
    contrast = abs(left - right) / max(abs(left + right), 1e-300)
    if not contrast >= 0.05:
        raise InputError(f"no edge in the {nlin}x{npix} region: the two sides differ by "
                         f"{100 * contrast:.1f}% (sfrmat5 needs a clear edge, 20% or more)")
    sign = -1.0 if tleft > tright else 1.0
    fits, lines = [], []
    for s in stack:
        c = sign * _deriv(s, three_tap=False)
        loc = _locations(c, alpha, np.full(nlin, (npix + 1) / 2))
        fit = _fit(loc, npol)
        place = np.polyval(fit, np.arange(nlin))
        loc = _locations(c, alpha, place)
        fits.append(_fit(loc, npol))
        lines.append(_fit(loc, 1))
        if not (0 <= place.min() and place.max() <= npix - 1):
            raise InputError(f"the edge does not cross the {nlin}x{npix} region (fitted location "
                             f"{place.min():.1f} to {place.max():.1f} px); choose a region it runs through")
    slope = lines[-1][0]
    angle = float(np.degrees(np.arctan(abs(slope))))
    if angle < MIN_ANGLE_DEG:
        raise InputError(f"edge is {angle:.2f} deg from the pixel {'rows' if rotated else 'columns'}, "
                         f"within {MIN_ANGLE_DEG:g} deg: the oversampled ESF needs a slanted edge "
                         f"(2-10 deg); tilt the target")
    nlin1 = int(_round(np.floor(nlin * abs(slope)) / abs(slope)))
    stack = stack[:, :nlin1]
    del2 = float(np.cos(np.arctan(slope)) / nbin)
    nn = npix * nbin
    nn2 = nn // 2 + 1
    dcorr = _fir_correction(nn2)
    nn2out = int(_round(nn2 / 2))
    freq = np.arange(nn) / (del2 * nn)
    channels: dict[str, EdgeChannel] = {}
    for name, s, fit, line in zip(names, stack, fits, lines):
        esf = _project(s, fit, nbin)
        c = sign * _deriv(esf[None, :], three_tap=True)[0]
        if c[0] == 0:
            c[0] = c[1]
        elif c[-1] == 0:
            c[-1] = c[-2]
        peak = float(np.mean(np.nonzero(c == c.max())[0] + 1))
        c = _centre(c, peak) * _tukey(nn, alpha, nn / 2)
        spectrum = np.abs(np.fft.fft(c))
        mtf = spectrum[:nn2] / spectrum[0] * dcorr
        f, m = freq[:nn2out], mtf[:nn2out]
        ch_angle = float(np.degrees(np.arctan(-line[0]))) + (90.0 if rotated else 0.0)
        channels[name] = EdgeChannel(_curve(f, m), ch_angle, fit, float(np.polyval(fit, (nlin - 1) / 2)))
    return EdgeSfr(channels, rotated, nbin, del2, nlin1, clipping)
