"""Measures of a point-spread function: extraction from a capture, centroid, radial profile, dark ring."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from labflow.robust import robust_sigma
from labflow.validate import check_pitch


def centroid(image: np.ndarray) -> tuple[float, float]:
    """Intensity-weighted centre ``(y, x)`` of a 2-D image, in pixels."""
    total = image.sum()
    y, x = np.indices(image.shape)
    return float((y * image).sum() / total), float((x * image).sum() / total)


def radial_profile(image: np.ndarray, pitch: float, centre: tuple[float, float] | None = None,
                   bin_width: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Azimuthal mean of ``image`` around ``centre`` (pixels; default the peak).

    Parameters
    ----------
    image
        2-D intensity.
    pitch
        Pixel spacing, metres (square pixels).
    centre
        ``(y, x)`` in pixels; default the brightest pixel.
    bin_width
        Radial bin width, metres; default half a pixel.

    Returns
    -------
    (radius, mean)
        Bin centres in metres and the mean intensity in each bin.
    """
    if centre is None:
        cy, cx = np.unravel_index(int(np.argmax(image)), image.shape)
        centre = (float(cy), float(cx))
    y, x = np.indices(image.shape)
    r = np.hypot(y - centre[0], x - centre[1]) * pitch
    width = bin_width or pitch / 2
    index = (r / width).astype(int)
    counts = np.bincount(index.ravel())
    sums = np.bincount(index.ravel(), image.ravel())
    keep = counts > 0
    return (np.nonzero(keep)[0] + 0.5) * width, sums[keep] / counts[keep]


def first_minimum_radius(radius: np.ndarray, profile: np.ndarray) -> float:
    """Radius of the first local minimum of a radial profile (metres), refined by a parabola.

    Returns ``nan`` when the profile falls monotonically to its end.
    """
    d = np.diff(profile)
    rising = np.nonzero((d[:-1] < 0) & (d[1:] >= 0))[0]
    if not rising.size:
        return float("nan")
    i = int(rising[0]) + 1
    y0, y1, y2 = profile[i - 1:i + 2]
    denom = y0 - 2 * y1 + y2
    shift = 0.5 * (y0 - y2) / denom if denom > 0 else 0.0
    return float(radius[i] + shift * (radius[i + 1] - radius[i]))


@dataclass(frozen=True)
class MeasuredPsf:
    """A PSF cut from a capture: background removed, centred crop, each channel summing to 1.

    Attributes
    ----------
    image
        (channels, size, size) float64, each channel normalised to unit sum.
    channels
        Channel names, e.g. ``("R", "G", "B")``.
    pitch_m
        Sensor pixel pitch, metres.
    centroid_px
        Sub-pixel centroid ``(y, x)`` of each channel in the capture's pixel coordinates.
    origin_px
        Capture pixel ``(row, column)`` of the crop's first pixel.
    background, noise
        Per channel: the border-annulus median and robust sigma (1.4826 MAD), in capture units.
    peak_snr
        Per channel: (peak - background) / noise.
    saturated
        Per channel: number of clipped pixels inside the crop (0 when none or unknown).
    """

    image: np.ndarray
    channels: tuple[str, ...]
    pitch_m: float
    centroid_px: tuple[tuple[float, float], ...]
    origin_px: tuple[int, int]
    background: tuple[float, ...]
    noise: tuple[float, ...]
    peak_snr: tuple[float, ...]
    saturated: tuple[int, ...]

    @property
    def clipped(self) -> bool:
        """Whether any channel's core has clipped pixels (its MTF and peak are then biased)."""
        return any(self.saturated)

    def channel(self, name: str) -> np.ndarray:
        """The normalised PSF of one channel (size, size)."""
        return self.image[self.channels.index(name)]

    @property
    def centroids_in_crop(self) -> dict[str, tuple[float, float]]:
        """Each channel's centroid ``(y, x)`` in the crop's pixel coordinates (crop pixel (0, 0) at 0)."""
        y0, x0 = self.origin_px
        return {c: (y - y0, x - x0) for c, (y, x) in zip(self.channels, self.centroid_px)}


def _annulus(shape: tuple[int, int], inner: float) -> np.ndarray:
    """Pixels whose normalised distance from the centre exceeds ``inner`` (of the half size)."""
    y, x = np.indices(shape)
    ry = (y - (shape[0] - 1) / 2) / (shape[0] / 2)
    rx = (x - (shape[1] - 1) / 2) / (shape[1] / 2)
    return np.maximum(np.abs(ry), np.abs(rx)) >= inner


def _windowed_centroid(signal: np.ndarray, sigma: float, iterations: int = 5) -> tuple[float, float]:
    """Centroid ``(y, x)`` of a background-free spot, refined inside a circle that follows it.

    It starts from the pixels above 3 sigma; the circle (radius three RMS radii of those pixels,
    at least 4 px) keeps far noise from pulling the estimate towards the crop centre.
    """
    core = np.where(signal > 3 * sigma, signal, 0.0)
    cy, cx = centroid(core)
    y, x = np.indices(signal.shape)
    rms = np.sqrt((core * ((y - cy) ** 2 + (x - cx) ** 2)).sum() / core.sum())
    radius = max(4.0, 3.0 * float(rms))
    for _ in range(iterations):
        inside = np.where((y - cy) ** 2 + (x - cx) ** 2 <= radius**2, signal, 0.0)
        cy, cx = centroid(inside)
    return cy, cx


def extract_psf(image: np.ndarray, pitch_m: float, size: int = 64, channels: tuple[str, ...] | None = None,
                clipped: np.ndarray | None = None, min_snr: float = 10.0,
                annulus: float = 0.8) -> MeasuredPsf:
    """Find, centre, crop and normalise the PSF in a capture of a point source.

    Parameters
    ----------
    image
        Linear capture (H, W) or (C, H, W) (e.g. :func:`labflow.capture.linear.linear_rgb`).
    pitch_m
        Sensor pixel pitch, metres.
    size
        Side of the square crop, pixels.
    channels
        Channel names; default ``("R", "G", "B")`` for three channels, ``("L",)`` for one.
    clipped
        Optional boolean map of clipped pixels, same shape as ``image``
        (:func:`labflow.capture.linear.clipped`); counted inside the crop and reported.
    min_snr
        A channel whose peak is not this many noise sigmas above the background is refused.
    annulus
        Border region of the crop used for the background: pixels beyond this fraction of the half
        size (Chebyshev distance from the centre).

    Raises
    ------
    InputError
        For a crop larger than the image, a bad pitch, or a channel with no peak above the noise.
    """
    from labflow.errors import InputError

    stack = np.asarray(image, dtype=np.float64)
    stack = stack[None] if stack.ndim == 2 else stack
    if stack.ndim != 3:
        raise InputError(f"PSF capture must be (rows, columns) or (channels, rows, columns), "
                         f"got {stack.shape}")
    names = channels or (("R", "G", "B") if stack.shape[0] == 3 else
                         tuple(f"C{i}" for i in range(stack.shape[0])) if stack.shape[0] > 1 else ("L",))
    if len(names) != stack.shape[0]:
        raise InputError(f"{len(names)} channel names {names} for {stack.shape[0]} channels")
    check_pitch(pitch_m, "sensor pitch", "e.g. --pitch 3.45um")
    h, w = stack.shape[1:]
    if not 8 <= size <= min(h, w):
        raise InputError(f"PSF crop of {size} px must be between 8 and the capture's {min(h, w)} px")
    if clipped is not None:
        clipped = np.asarray(clipped, bool)
        clipped = clipped[None] if clipped.ndim == 2 else clipped
        if clipped.shape != stack.shape:
            raise InputError(f"clipped-pixel map {clipped.shape} does not match the capture {stack.shape}")
    # Coarse location: the brightest pixel of the channel sum, after a 3x3 mean (robust to one hot pixel).
    total = stack.sum(axis=0)
    smooth = (total + np.roll(total, 1, 0) + np.roll(total, -1, 0)) / 3
    smooth = (smooth + np.roll(smooth, 1, 1) + np.roll(smooth, -1, 1)) / 3
    py, px = np.unravel_index(int(np.argmax(smooth)), smooth.shape)
    r0 = int(np.clip(py - size // 2, 0, h - size))
    c0 = int(np.clip(px - size // 2, 0, w - size))
    crop = stack[:, r0:r0 + size, c0:c0 + size]
    border = _annulus((size, size), annulus)
    out = np.empty_like(crop)
    cents, bgs, sigmas, snrs, sats = [], [], [], [], []
    for k, name in enumerate(names):
        ring = crop[k][border]
        bg = float(np.median(ring))
        sigma = robust_sigma(ring, bg)
        signal = crop[k] - bg
        peak = float(signal.max())
        floor = max(sigma, 1e-12 * max(abs(peak), 1.0))
        snr = peak / floor
        if not snr >= min_snr:
            raise InputError(f"PSF channel {name}: peak {peak:.3g} is only {snr:.1f} noise sigmas "
                             f"({sigma:.3g}) above the background; no point source found")
        cy, cx = _windowed_centroid(signal, sigma)
        cents.append((cy + r0, cx + c0))
        out[k] = signal / signal.sum()
        bgs.append(bg)
        sigmas.append(sigma)
        snrs.append(snr)
        sats.append(int(clipped[k, r0:r0 + size, c0:c0 + size].sum()) if clipped is not None else 0)
    return MeasuredPsf(out, tuple(names), float(pitch_m), tuple(cents), (r0, c0), tuple(bgs),
                       tuple(sigmas), tuple(snrs), tuple(sats))
