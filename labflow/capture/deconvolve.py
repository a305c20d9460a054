"""Wiener inverse filtering of a linear-RGB capture, channel by channel (supplement C.2, Fig. S6).

With the image spectrum ``Y = H X + N`` the Wiener estimate is ``X̂ = H* Y / (|H|² + K)``, ``K`` the
noise-to-signal power ratio (a constant over frequency here, as in the paper's inverse filtering).
The PSF is normalised to unit sum and its centre pixel ``(h//2, w//2)`` is taken as the origin, so a
PSF crop centred on its centroid restores without a shift. The capture is extended by mirror
reflection by the PSF's size before the FFT (a real scene is not periodic, and wrap-around would ring
at the borders) unless ``boundary="periodic"``.
"""

from __future__ import annotations

from typing import Literal

import numpy as np

from labflow.errors import InputError


def otf(psf: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """The real-FFT transfer function of a ``(h, w)`` PSF on an image of ``shape``, centre pixel at 0.

    The PSF is normalised to unit sum (so ``OTF(0) = 1``), zero-padded to ``shape`` and rolled so
    that pixel ``(h//2, w//2)`` sits at the origin.
    """
    h, w = psf.shape
    if h > shape[0] or w > shape[1]:
        raise InputError(f"PSF {psf.shape} is larger than the image {shape} it should restore")
    total = psf.sum()
    if not total > 0:
        raise InputError("the PSF used for inverse filtering has no positive energy")
    pad = np.zeros(shape, np.float64)
    pad[:h, :w] = psf / total
    return np.fft.rfft2(np.roll(pad, (-(h // 2), -(w // 2)), axis=(0, 1)))


def blur(image: np.ndarray, psf: np.ndarray) -> np.ndarray:
    """Circular convolution of a ``(H, W)`` image with a PSF (the forward model :func:`wiener` inverts)."""
    return np.fft.irfft2(np.fft.rfft2(image) * otf(psf, image.shape), s=image.shape)


def wiener(image: np.ndarray, psf: np.ndarray, nsr: float,
           boundary: Literal["reflect", "periodic"] = "reflect") -> np.ndarray:
    """Restore one channel: ``X̂ = F⁻¹[H* Y / (|H|² + K)]``.

    Parameters
    ----------
    image
        ``(H, W)`` linear intensities (relative units).
    psf
        ``(h, w)`` PSF on the image's pixel grid, centre pixel ``(h//2, w//2)``.
    nsr
        ``K`` > 0, the noise-to-signal power ratio (dimensionless).
    boundary
        ``reflect`` mirrors the image by the PSF's size on each side first; ``periodic`` takes the
        image as one period (exact for a circularly blurred image).
    """
    if not nsr > 0:
        raise InputError(f"the Wiener noise-to-signal ratio must be > 0; got {nsr}")
    h, w = psf.shape
    py, px = (h, w) if boundary == "reflect" else (0, 0)
    padded = np.pad(np.asarray(image, np.float64), ((py, py), (px, px)), mode="symmetric")
    transfer = otf(psf, padded.shape)
    spectrum = np.fft.rfft2(padded) * np.conj(transfer) / (np.abs(transfer) ** 2 + nsr)
    return np.fft.irfft2(spectrum, s=padded.shape)[py:py + image.shape[0], px:px + image.shape[1]]


def wiener_rgb(image: np.ndarray, psfs: np.ndarray, nsr: float,
               boundary: Literal["reflect", "periodic"] = "reflect") -> np.ndarray:
    """:func:`wiener` of each channel of a ``(C, H, W)`` image with its own PSF of ``(C, h, w)``."""
    if image.ndim != 3 or psfs.ndim != 3 or image.shape[0] != psfs.shape[0]:
        raise InputError(f"inverse filtering needs a (C, H, W) image and (C, h, w) PSFs of the same C; "
                         f"got {image.shape} and {psfs.shape}")
    return np.stack([wiener(i, p, nsr, boundary) for i, p in zip(image, psfs)])


def psnr(a: np.ndarray, b: np.ndarray, peak: float = 1.0) -> float:
    """Peak signal-to-noise ratio between two images, dB: ``10 log10(peak² / mean((a − b)²))``."""
    mse = float(np.mean((np.asarray(a, np.float64) - np.asarray(b, np.float64)) ** 2))
    return float("inf") if mse == 0 else 10 * np.log10(peak**2 / mse)


def restore_both(image: np.ndarray, measured: np.ndarray, simulated: np.ndarray,
                 nsr: float) -> tuple[np.ndarray, np.ndarray, float]:
    """A scene inverse-filtered with the measured and with the simulated PSFs (Fig. S6).

    Parameters
    ----------
    image : numpy.ndarray
        (C, H, W) linear image, full scale 1.
    measured, simulated : numpy.ndarray
        (C, h, w) PSFs, one per channel, each of unit sum.
    nsr : float
        Wiener noise-to-signal ratio.

    Returns
    -------
    (with_measured, with_simulated, psnr_db)
        The two restorations clipped to [0, 1], and their PSNR (dB, peak 1) against each other.
    """
    with_measured = np.clip(wiener_rgb(image, measured, nsr), 0, 1)
    with_simulated = np.clip(wiener_rgb(image, simulated, nsr), 0, 1)
    return with_measured, with_simulated, psnr(with_measured, with_simulated)
