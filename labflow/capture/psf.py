"""Measures of a point-spread function: centroid, radial profile, first dark ring."""

from __future__ import annotations

import numpy as np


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
        centre = np.unravel_index(int(np.argmax(image)), image.shape)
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
