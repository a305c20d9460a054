"""A measured PSF against its simulation: the simulation on the sensor's pixels, aligned, compared.

The simulated intensity is taken as piecewise constant over its cells (each sample is the energy of
one ``pitch × pitch`` cell: a ``simulation`` record's intensity sums to 1 over its window), and each
sensor pixel receives the exact area integral of it over the pixel's square (box integration, no
interpolation), so energy is conserved to rounding wherever the sensor window covers the simulation.
The sensor grid is placed so that the resampled PSF's centroid falls on the measured one, to a small
fraction of a pixel; where the measured PSF was demosaiced from a Bayer mosaic the simulated one is
sampled and demosaiced the same way (:func:`bayer_sampled`). Both PSFs are then normalised to unit
sum and compared channel by channel: MTF (both include the pixel aperture and the demosaicing, so
like is compared with like), MTF50, peak ratio, encircled energy and normalised cross-correlation,
and across channels with the consistency terms of supplement B.3.

Positions are in metres measured from the lower edge of the first cell of an image; pixel ``k`` spans
``[k p, (k + 1) p)`` and its centre is ``(k + ½) p``.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from labflow.capture.mtf import mtf_crossing, psf_mtf
from labflow.capture.psf import centroid
from labflow.errors import InputError

EPS = 1e-8
"""ε of the B.3 consistency terms (dimensionless; the PSFs compared each sum to 1)."""

BANDS_M: dict[str, tuple[float, float]] = {"R": (590e-9, 700e-9), "G": (500e-9, 590e-9),
                                           "B": (400e-9, 500e-9)}
"""Default wavelength band [low, high) of each camera channel, metres: a simulated channel is the
equal-energy mean of the simulated wavelengths inside its band."""


def _integrate_axis(a: np.ndarray, axis: int, pitch_in: float, n_out: int, pitch_out: float,
                    offset: float) -> np.ndarray:
    """Exact integral over output pixels along one axis, from the cumulative energy at their edges.

    The cumulative energy of piecewise-constant cells is piecewise linear, so its value at each
    output edge is an exact linear interpolation, and a pixel's energy is the difference at its two
    edges. Only the input cells the output spans are summed (bounded work for big inputs).
    """
    a = np.moveaxis(a, axis, -1)
    edges = np.clip((offset + np.arange(n_out + 1) * pitch_out) / pitch_in, 0, a.shape[-1])
    lo, hi = int(np.floor(edges[0])), int(min(a.shape[-1], np.ceil(edges[-1])))
    if hi <= lo:
        return np.moveaxis(np.zeros(a.shape[:-1] + (n_out,)), -1, axis)
    cum = np.concatenate([np.zeros(a.shape[:-1] + (1,)), np.cumsum(a[..., lo:hi], axis=-1)], axis=-1)
    e = edges - lo
    i = np.minimum(e.astype(int), hi - lo - 1)       # the cell each edge falls in (the last one at its end)
    at_edges = cum[..., i] + (e - i) * (cum[..., i + 1] - cum[..., i])
    return np.moveaxis(np.diff(at_edges, axis=-1), -1, axis)


def pixel_integrate(image: np.ndarray, pitch_in: tuple[float, float], shape_out: tuple[int, int],
                    pitch_out: tuple[float, float], offset: tuple[float, float]) -> np.ndarray:
    """Integrate cell energies exactly over each pixel of a coarser (or finer) grid.

    Parameters
    ----------
    image
        ``(..., h, w)`` energy of each input cell (piecewise-constant intensity times cell area).
    pitch_in, pitch_out
        ``(dy, dx)`` of the input cells and of the output pixels, metres.
    shape_out
        ``(H, W)`` of the output.
    offset
        ``(y, x)`` of the lower corner of output pixel ``(0, 0)`` in the input's coordinates, metres.

    Returns
    -------
    np.ndarray
        ``(..., H, W)`` energy in each output pixel; pixels outside the input receive nothing.
    """
    a = np.asarray(image, np.float64)
    a = _integrate_axis(a, a.ndim - 2, pitch_in[0], shape_out[0], pitch_out[0], offset[0])
    return _integrate_axis(a, a.ndim - 1, pitch_in[1], shape_out[1], pitch_out[1], offset[1])


def _position(image: np.ndarray, pitch: tuple[float, float],
              centre_px: tuple[float, float] | None = None) -> np.ndarray:
    """Centroid ``(y, x)`` of an image (or the given one, pixels) in metres from its first pixel's edge."""
    return (np.asarray(centroid(image) if centre_px is None else centre_px) + 0.5) * np.asarray(pitch)


@dataclass(frozen=True)
class Cells:
    """A simulated channel PSF as :func:`align_to` uses it: its size, energy and centroid, and its
    cell energies by region, so that a simulation larger than memory is read only where the sensor
    window falls (:func:`labflow.capture.sim_cells.streamed_cells`).

    Attributes
    ----------
    shape
        ``(h, w)`` cells of the whole simulated channel.
    total
        Its energy (the sum of its cells).
    centroid_px
        Its intensity-weighted centre ``(y, x)``, cells.
    region
        ``region(rows, cols)`` → the ``float64`` cell energies of that block (slices within ``shape``).
    """

    shape: tuple[int, int]
    total: float
    centroid_px: tuple[float, float]
    region: Callable[[slice, slice], np.ndarray]

    @classmethod
    def of(cls, image: np.ndarray) -> Cells:
        """The cells of an image held in memory."""
        a = np.asarray(image, np.float64)
        return cls((a.shape[0], a.shape[1]), float(a.sum()), centroid(a), lambda rows, cols: a[rows, cols])


def _span(n: int, pitch_in: float, n_out: int, pitch_out: float, offset: float) -> slice:
    """The input cells that output pixels ``0 .. n_out - 1`` starting at ``offset`` overlap (as
    :func:`_integrate_axis` clips them)."""
    lo = min(max(offset / pitch_in, 0.0), n)
    hi = min(max((offset + n_out * pitch_out) / pitch_in, 0.0), n)
    return slice(int(np.floor(lo)), max(int(np.floor(lo)), int(min(n, np.ceil(hi)))))


def _integrate_cells(cells: Cells, pitch_in: tuple[float, float], shape_out: tuple[int, int],
                     pitch_out: tuple[float, float], offset: tuple[float, float]) -> np.ndarray:
    """:func:`pixel_integrate` of ``cells``, reading only the block the output pixels overlap."""
    rows, cols = (_span(n, p, m, q, o) for n, p, m, q, o in zip(cells.shape, pitch_in, shape_out,
                                                                pitch_out, offset))
    local = (offset[0] - rows.start * pitch_in[0], offset[1] - cols.start * pitch_in[1])
    return pixel_integrate(cells.region(rows, cols), pitch_in, shape_out, pitch_out, local)


def align_to(simulated: np.ndarray | Cells, pitch_sim: tuple[float, float], measured: np.ndarray,
             pitch_sensor: tuple[float, float], centre_px: tuple[float, float] | None = None,
             iterations: int = 4) -> tuple[np.ndarray, float]:
    """One simulated channel on the measured channel's pixels, its centroid on the measured centroid.

    The first placement puts the simulation's centroid on the measured one; each further iteration
    moves the grid by the remaining offset between the two pixel centroids (pixel integration
    biases a narrow PSF's centroid by a fraction of a pixel, and the same way in both).

    Parameters
    ----------
    simulated
        ``(h, w)`` cell energies of the simulation, pitch ``pitch_sim`` (metres), or its
        :class:`Cells` (only the cells under the measured window are read).
    measured
        ``(H, W)`` measured PSF (background removed), pitch ``pitch_sensor`` (metres).
    centre_px
        The measured centroid ``(y, x)`` in the crop's pixels, where the extraction found it (a
        noise-robust estimate); default the plain centroid of ``measured``.

    Returns
    -------
    (resampled, coverage)
        The simulation integrated over the measured grid, and the fraction of its energy the
        measured window holds (1 when the window covers all of it).
    """
    cells = simulated if isinstance(simulated, Cells) else Cells.of(simulated)
    target = _position(measured, pitch_sensor, centre_px)
    offset = (np.asarray(cells.centroid_px) + 0.5) * np.asarray(pitch_sim) - target  # as _position
    for _ in range(max(1, iterations)):
        out = _integrate_cells(cells, pitch_sim, measured.shape, pitch_sensor, tuple(offset))
        if out.sum() <= 0:
            break
        offset = offset + (_position(out, pitch_sensor) - target)
    out = _integrate_cells(cells, pitch_sim, measured.shape, pitch_sensor, tuple(offset))
    return out, float(out.sum() / cells.total) if cells.total > 0 else 0.0


def bayer_sampled(image: np.ndarray, colour: str, pattern: str, origin_px: tuple[int, int]) -> np.ndarray:
    """One colour channel as a Bayer sensor and B.4's bilinear demosaicing deliver it.

    The channel is kept only at its own colour sites of the 2x2 pattern and bilinearly upsampled
    from them (G: the mean of the two green planes), exactly as :func:`labflow.capture.linear.demosaic`
    does, so a simulated PSF is low-passed the way the measured one was.

    Parameters
    ----------
    image
        ``(H, W)`` one channel on the sensor's pixels (a crop).
    colour
        ``"R"``, ``"G"`` or ``"B"``.
    pattern
        The sensor's 2x2 pattern, e.g. ``"RGGB"``.
    origin_px
        ``(row, column)`` of the crop's first pixel on the sensor (its parity sets the pattern's phase).
    """
    from labflow.capture.linear import upsample
    from labflow.capture.raw import RawFrame

    r0, c0 = origin_px
    shifted = "".join(pattern[((r0 + a) % 2) * 2 + (c0 + b) % 2] for a in (0, 1) for b in (0, 1))
    cell = RawFrame(np.zeros((2, 2), np.uint16), shifted, (0.0,) * 4, 1.0, (1.0,) * 4)
    h, w = image.shape
    even = np.pad(np.asarray(image, np.float64), ((0, h % 2), (0, w % 2)), mode="edge")
    sites = [cell.position("G"), cell.position("G", True)] if colour == "G" else [cell.position(colour)]
    planes = [upsample(even[r::2, c::2], (r, c)) for r, c in sites]
    out = np.asarray(np.mean(planes, axis=0, dtype=np.float64))
    return out[:h, :w]


def channel_psfs(intensity: np.ndarray, wavelengths_m: Sequence[float],
                 bands_m: Mapping[str, tuple[float, float]] = BANDS_M) -> dict[str, np.ndarray]:
    """The simulated PSF of each camera channel: the mean of the wavelengths inside its band.

    Parameters
    ----------
    intensity
        ``(L, h, w)`` (or ``(h, w)`` for one wavelength) simulated intensity, each wavelength's
        summing to 1.
    wavelengths_m
        The ``L`` wavelengths, metres.
    bands_m
        ``{channel: (low, high)}`` band of each channel, metres; channels with no simulated
        wavelength inside are left out.
    """
    stack = intensity[None] if intensity.ndim == 2 else intensity
    return {name: channel_mean(stack, inside)
            for name, inside in band_members(stack.shape[0], wavelengths_m, bands_m).items()}


def channel_mean(stack: np.ndarray, inside: np.ndarray) -> np.ndarray:
    """The equal-energy mean of the ``(L, h, w)`` PSFs selected by ``inside``, float64."""
    return stack[inside].astype(np.float64).mean(axis=0)


def band_members(n_psfs: int, wavelengths_m: Sequence[float],
                 bands_m: Mapping[str, tuple[float, float]] = BANDS_M) -> dict[str, np.ndarray]:
    """``{channel: mask}`` of the simulated wavelengths inside each channel's band (channels with
    none are left out).

    Raises
    ------
    InputError
        When the simulation holds another number of PSFs than it lists wavelengths.
    """
    lam = np.asarray(wavelengths_m, np.float64)
    if n_psfs != lam.size:
        raise InputError(f"the simulation holds {n_psfs} PSF(s) but lists {lam.size} wavelength(s)")
    masks = {name: (lam >= lo) & (lam < hi) for name, (lo, hi) in bands_m.items()}
    return {name: inside for name, inside in masks.items() if inside.any()}


def encircled_energy(psf: np.ndarray, pitch: tuple[float, float], radii_m: np.ndarray,
                     centre_px: tuple[float, float] | None = None, subdivide: int = 5) -> np.ndarray:
    """Fraction of a PSF's energy within each radius of its centroid.

    Each pixel is split into ``subdivide²`` equal parts, each at its own distance from the
    centroid, so the curve is resolved well below a pixel.

    Parameters
    ----------
    psf
        ``(H, W)`` energies per pixel.
    pitch
        ``(dy, dx)`` metres.
    radii_m
        Increasing radii, metres.
    centre_px
        ``(y, x)`` centre in pixels; default the centroid.
    """
    centre = _position(psf, pitch, centre_px)
    sub = (np.arange(subdivide) + 0.5) / subdivide
    y = ((np.arange(psf.shape[0])[:, None] + sub[None, :]).ravel() * pitch[0] - centre[0])
    x = ((np.arange(psf.shape[1])[:, None] + sub[None, :]).ravel() * pitch[1] - centre[1])
    r = np.hypot(y[:, None], x[None, :])
    weight = np.repeat(np.repeat(psf, subdivide, 0), subdivide, 1) / subdivide**2
    order = np.argsort(r, axis=None)
    cumulative = np.cumsum(weight.ravel()[order])
    index = np.searchsorted(r.ravel()[order], radii_m, side="right")
    return np.where(index > 0, cumulative[np.maximum(index - 1, 0)], 0.0) / psf.sum()


def ncc(a: np.ndarray, b: np.ndarray) -> float:
    """Normalised (zero-mean) cross-correlation of two images at zero shift, in [-1, 1]."""
    a, b = a - a.mean(), b - b.mean()
    denom = np.sqrt((a * a).sum() * (b * b).sum())
    return float((a * b).sum() / denom) if denom > 0 else float("nan")


def energy_consistency(stack: np.ndarray, centre: tuple[int, int] | None = None, eps: float = EPS) -> float:
    """B.3 ``L_energy_cst = (1/C) Σ_c |I_c(h0, w0) − μ_cen| / (μ_cen + ε)``; centre default (H//2, W//2)."""
    h0, w0 = (stack.shape[1] // 2, stack.shape[2] // 2) if centre is None else centre
    centres = stack[:, h0, w0]
    mu = centres.mean()
    return float(np.abs(centres - mu).mean() / (mu + eps))


def channel_consistency(stack: np.ndarray, eps: float = EPS) -> list[float]:
    """B.3 ``L_channel_cst`` of each channel c: ``Σ_hw |Ī − I_c| / (Σ_hw Ī + ε)``, Ī the channel mean."""
    mean = stack.mean(axis=0)
    return [float(np.abs(mean - c).sum() / (mean.sum() + eps)) for c in stack]


@dataclass(frozen=True)
class ChannelComparison:
    """One channel: both PSFs on the sensor's pixels (unit sum) and what differs between them.

    Frequencies are in cycles/mm, radii in metres; ``mtf50_difference_cy_per_mm`` is measured
    minus simulated and ``peak_ratio`` measured over simulated peak.
    """

    channel: str
    measured: np.ndarray
    simulated: np.ndarray
    frequency_cy_per_mm: np.ndarray
    mtf_measured: np.ndarray
    mtf_simulated: np.ndarray
    radius_m: np.ndarray
    ee_measured: np.ndarray
    ee_simulated: np.ndarray
    mtf50_measured_cy_per_mm: float
    mtf50_simulated_cy_per_mm: float
    peak_ratio: float
    ncc: float
    coverage: float

    @property
    def mtf50_difference_cy_per_mm(self) -> float:
        return self.mtf50_measured_cy_per_mm - self.mtf50_simulated_cy_per_mm

    def ee_radius_m(self, fraction: float, simulated: bool = False) -> float:
        """Radius holding ``fraction`` of the energy (metres), interpolated on the curve."""
        ee = self.ee_simulated if simulated else self.ee_measured
        return mtf_crossing(self.radius_m, -ee, -fraction)   # first radius where ee exceeds fraction

    def metrics(self) -> dict[str, float | None]:
        """The scalar results, named with their units; ``None`` where undefined (an MTF never at 0.5)."""
        values = {"mtf50_measured_cy_per_mm": self.mtf50_measured_cy_per_mm,
                "mtf50_simulated_cy_per_mm": self.mtf50_simulated_cy_per_mm,
                "mtf50_difference_cy_per_mm": self.mtf50_difference_cy_per_mm,
                "peak_ratio": self.peak_ratio, "ncc": self.ncc,
                "ee50_radius_measured_m": self.ee_radius_m(0.5),
                "ee50_radius_simulated_m": self.ee_radius_m(0.5, simulated=True),
                "ee80_radius_measured_m": self.ee_radius_m(0.8),
                "ee80_radius_simulated_m": self.ee_radius_m(0.8, simulated=True),
                "simulated_energy_in_window": self.coverage}
        return {k: v if np.isfinite(v) else None for k, v in values.items()}


@dataclass(frozen=True)
class Comparison:
    """All channels compared, the B.3 consistency of each set, and what the reader must be told."""

    channels: list[ChannelComparison]
    pitch_m: tuple[float, float]
    consistency: dict[str, dict[str, float | list[float]]]
    warnings: list[str] = field(default_factory=list)

    def metrics(self) -> dict:
        """Plain JSON data: per-channel scalars, the consistency terms, the warnings."""
        return {"pitch_m": list(self.pitch_m),
                "channels": {c.channel: c.metrics() for c in self.channels},
                "consistency": self.consistency, "warnings": list(self.warnings)}


def compare(measured: Mapping[str, np.ndarray], pitch_m: float,
            simulated: Mapping[str, np.ndarray | Cells], pitch_sim: tuple[float, float],
            centroids_px: Mapping[str, tuple[float, float]] | None = None,
            bayer: tuple[str, tuple[int, int]] | None = None) -> Comparison:
    """Compare measured PSFs with simulated ones, channel by channel.

    Parameters
    ----------
    measured
        ``{channel: (H, W)}`` measured PSFs, background removed, all on one crop of square
        pixels of side ``pitch_m`` (metres).
    simulated
        ``{channel: (h, w)}`` simulated cell energies (see :func:`channel_psfs`) or their
        :class:`Cells`, pitch ``pitch_sim`` (metres). Only the channels present in both are compared.
    centroids_px
        ``{channel: (y, x)}`` measured centroids in the crop's pixels (from the extraction);
        default each crop's plain centroid. B.3's centre pixel ``(h0, w0)`` is their mean, rounded.
    bayer
        ``(pattern, crop origin on the sensor)`` where the measured PSFs were demosaiced from a Bayer
        mosaic: the simulated ones then go through the same sampling (:func:`bayer_sampled`).

    Raises
    ------
    InputError
        When no channel is in both, or a measured PSF has no positive energy.
    """
    names = [c for c in measured if c in simulated]
    if not names:
        raise InputError(f"no channel to compare: measured {sorted(measured)}, simulated {sorted(simulated)} "
                         f"(a simulated channel needs a wavelength inside its band)")
    warnings = [f"channel {c} was not simulated (no simulated wavelength in its band): not compared"
                for c in measured if c not in simulated]
    pitch_sensor = (pitch_m, pitch_m)
    shape = next(iter(measured.values())).shape
    radii = np.linspace(0, 0.5 * min(shape[0] * pitch_sensor[0], shape[1] * pitch_sensor[1]), 200)
    out, centres = [], []
    for name in names:
        meas = np.asarray(measured[name], np.float64)
        if meas.sum() <= 0:
            raise InputError(f"measured PSF channel {name} has no positive energy after background removal")
        y, x = centroid(meas) if centroids_px is None else centroids_px[name]
        centre = (float(y), float(x))
        centres.append(centre)
        source = simulated[name]
        cells = source if isinstance(source, Cells) else Cells.of(source)
        if cells.total <= 0:
            raise InputError(f"simulated PSF channel {name} has no energy; simulate it again")
        sim, coverage = align_to(cells, pitch_sim, meas, pitch_sensor, centre)
        if bayer is not None and name in "RGB":
            sim = bayer_sampled(sim, name, *bayer)
        if coverage < 0.99:
            warnings.append(f"channel {name}: the measured window holds only {coverage:.1%} of the simulated "
                            f"energy; the comparison sees the PSF's core only")
        meas, sim = meas / meas.sum(), sim / sim.sum()
        mtf_m, mtf_s = psf_mtf(meas, pitch_m).radial, psf_mtf(sim, pitch_m).radial
        out.append(ChannelComparison(
            name, meas, sim, mtf_m.cy_per_mm(pitch_m), mtf_m.mtf, mtf_s.mtf, radii,
            encircled_energy(meas, pitch_sensor, radii, centre),
            encircled_energy(sim, pitch_sensor, radii, centre),
            mtf_m.mtf50_cy_per_px / (pitch_m * 1e3), mtf_s.mtf50_cy_per_px / (pitch_m * 1e3),
            float(meas.max() / sim.max()), ncc(meas, sim), coverage))
    consistency: dict[str, dict[str, float | list[float]]] = {}
    if len(out) > 1:
        h0, w0 = (int(np.clip(np.rint(v), 0, n - 1)) for v, n in zip(np.mean(centres, axis=0), shape))
        for label, stack in (("measured", np.stack([c.measured for c in out])),
                             ("simulated", np.stack([c.simulated for c in out]))):
            per = channel_consistency(stack)
            consistency[label] = {"energy_cst": energy_consistency(stack, (h0, w0)),
                                  "channel_cst": float(np.mean(per)),
                                  "channel_cst_per_channel": per}
    else:
        warnings.append("one channel only: the B.3 consistency terms across channels are not defined")
    return Comparison(out, pitch_sensor, consistency, warnings)
