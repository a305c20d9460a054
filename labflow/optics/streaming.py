"""Band-limited angular-spectrum propagation of a field larger than memory, through a scratch array.

The zero-padded 2-D FFT of :func:`~labflow.optics.propagation.angular_spectrum` is separable, so it
streams in three passes over a ``(W, ny, Px)`` complex64 scratch array (an h5py dataset on disk,
or anything sliceable and writable like it), W wavelengths, ``(Py, Px)`` the padded shape:

1. row strips of the field: FFT along x (zero-padded to Px) into the scratch;
2. column strips of the scratch: FFT along y (zero-padded to Py), times the transfer function,
   inverse FFT along y, its first ``ny`` rows back into the scratch;
3. row strips of the scratch: inverse FFT along x, its first ``nx`` columns to the caller's sink.

These are the operations of the in-memory propagator in another order (the same padding at the
end of each axis and crop to ``[:ny, :nx]``), so the results agree to float32 rounding. Strips
are cut by :func:`~labflow.optics.tiling.tiles`. Memory is one strip and its transforms, at most
about ``strip_bytes`` whatever the field's size; disk is the scratch, ``8 W ny Px`` bytes.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Callable, Iterable
from typing import Any

import torch

from labflow.errors import InputError
from labflow.optics.grid import Grid
from labflow.optics.propagation import _batch, transfer_at
from labflow.optics.sampling import SamplingWarning, asm_band_limit, asm_critical_distance, padded_shape
from labflow.optics.tiling import tiles

COMPLEX_BYTES = 8
# bytes per complex sample, in units of 8: a strip, its transform, its copy written out, its power (band
# check) and the transfer function's float64 temporaries (one wavelength at a time)
WORK_COPIES = 12
ALIGN = 64  # strips are whole multiples of this many rows/columns where they can be (HDF5 chunks)


def strip_size(length: int, n_wavelengths: int, budget: int) -> int:
    """Rows (or columns) per strip so that strips of ``length`` complex samples per wavelength fit ``budget``.

    Parameters
    ----------
    length : int
        Samples along the strip (the padded row or column length), pixels.
    n_wavelengths : int
        Wavelengths propagated together.
    budget : int
        Working memory for one strip and its transforms, bytes.

    Returns
    -------
    int
        At least 1; a multiple of 64 where the budget allows.
    """
    n = max(1, budget // (length * n_wavelengths * COMPLEX_BYTES * WORK_COPIES))
    return n - n % ALIGN if n >= ALIGN else n


def strip_shape(grid: Grid, n_wavelengths: int, padding: float, budget: int) -> tuple[int, int]:
    """``(rows, columns)`` of the row and column strips :func:`angular_spectrum_streamed` uses.

    A scratch array chunked in ``(1, min(rows, 64), min(columns, 64))`` is read and written whole
    chunks at a time by both passes.

    Parameters
    ----------
    grid : Grid
        Grid of the field.
    n_wavelengths : int
        Wavelengths propagated together.
    padding : float
        Zero-padding factor per axis.
    budget : int
        Working memory, bytes.
    """
    py, px = padded_shape(grid, padding)
    return strip_size(px, n_wavelengths, budget), strip_size(py, n_wavelengths, budget)


def angular_spectrum_streamed(
    strips: Iterable[tuple[slice, torch.Tensor]],
    sink: Callable[[slice, torch.Tensor], None],
    scratch: Any,
    grid: Grid,
    wavelength: torch.Tensor,
    distance: float,
    padding: float = 2.0,
    band_limit: bool = True,
    check: bool = True,
    strip_bytes: int = 256 << 20,
) -> None:
    """:func:`~labflow.optics.propagation.angular_spectrum` (band-limited), streamed in strips.

    Parameters
    ----------
    strips : iterable of (slice, torch.Tensor)
        The input field by row strips in order, covering rows ``0..ny`` once: ``(rows, u)`` with ``u``
        complex of shape ``(W, len(rows), nx)`` (or ``(len(rows), nx)``, the same for every wavelength).
    sink : callable
        ``sink(rows, u)`` receives the propagated field by row strips in order, ``u`` complex64
        ``(W, len(rows), nx)`` on ``grid``.
    scratch : array-like
        Writable ``(W, ny, Px)`` complex64 array with numpy slicing (an h5py dataset chunked as
        :func:`strip_shape` says keeps both passes cheap); ``Px`` from
        :func:`~labflow.optics.sampling.padded_shape`.
    grid : Grid
        Grid of the field, metres.
    wavelength : torch.Tensor
        ``(W,)`` vacuum wavelengths, metres (float64).
    distance : float
        Propagation distance, metres.
    padding, band_limit : float, bool
        As for :func:`~labflow.optics.propagation.angular_spectrum`.
    check : bool
        Warn (:class:`~labflow.optics.sampling.SamplingWarning`) when the band limit removes more than
        1e-4 of the field's spectral energy, as the in-memory propagator does.
    strip_bytes : int
        Working memory for one strip and its transforms, bytes.
    """
    lam, z = _batch(wavelength.reshape(-1), distance, torch.device("cpu"))
    n_lam, (ny, nx) = lam.numel(), grid.shape
    py, px = padded_shape(grid, padding)
    if tuple(scratch.shape) != (n_lam, ny, px):
        raise InputError(f"scratch has shape {tuple(scratch.shape)}; {n_lam} wavelengths on a {grid.shape} "
                         f"grid padded {padding}x need {(n_lam, ny, px)}")
    rows_per, cols_per = strip_shape(grid, n_lam, padding, strip_bytes)
    covered = 0
    for rows, u in strips:  # pass 1: FFT along x
        if rows.start != covered or u.shape[-2:] != (rows.stop - rows.start, nx):
            raise InputError(f"field strip rows {rows.start}..{rows.stop} of shape {tuple(u.shape)} does not "
                             f"continue rows 0..{covered} of a {grid.shape} field")
        covered = rows.stop
        spectrum = torch.fft.fft(u.to(torch.complex64).expand(n_lam, -1, -1), n=px, dim=-1)
        scratch[:, rows, :] = spectrum.numpy()
    if covered != ny:
        raise InputError(f"field strips cover rows 0..{covered} of {ny}")
    fy = torch.arange(py // 2 + 1, dtype=torch.float64) / (py * grid.pitch[0])  # |fy|: the transfer
    row_of = _mirror(py).long()  # function depends on fy^2, so half its rows give all of them
    fx = _mirror(px) / (px * grid.pitch[1])
    lost = _BandLimitLoss(grid, lam, float(z), padding, fy[row_of]) if check and band_limit else None
    for t in tiles((ny, px), (ny, cols_per)):  # pass 2: along y, filter
        cols = t.core[1]
        spectrum = torch.fft.fft(torch.from_numpy(scratch[:, :, cols]), n=py, dim=-2)
        if lost is not None:
            lost.add(spectrum, fx[cols])
        for k in range(n_lam):
            spectrum[k] *= transfer_at("asm", grid, (py, px), fy, fx[cols], lam[k], z, band_limit,
                                       torch.float32)[row_of]
        scratch[:, :, cols] = torch.fft.ifft(spectrum, dim=-2)[:, :ny].numpy()
        del spectrum
    if lost is not None:
        lost.report()
    for t in tiles((ny, px), (rows_per, px)):  # pass 3: inverse FFT along x
        rows = t.core[0]
        sink(rows, torch.fft.ifft(torch.from_numpy(scratch[:, rows, :]), dim=-1)[..., :nx])


def _mirror(p: int) -> torch.Tensor:
    """``|k|`` of each FFT-ordered frequency index of a length-``p`` axis, float64."""
    i = torch.arange(p, dtype=torch.float64)
    return torch.minimum(i, p - i)


class _BandLimitLoss:
    """Spectral energy the band limit removes, summed over column strips (cf. ``check_band_limit_loss``)."""

    def __init__(self, grid: Grid, lam: torch.Tensor, z: float, padding: float, fy: torch.Tensor) -> None:
        self.grid, self.padding, self.z = grid, padding, abs(z)
        self.lams = sorted({float(v) for v in lam if self.z > asm_critical_distance(grid, float(v), padding)})
        self.limits = [asm_band_limit(grid, v, self.z, padding) for v in self.lams]
        self.rows = [(fy < ly).to(torch.float64) for ly, _ in self.limits]
        self.total, self.kept = 0.0, [0.0] * len(self.lams)

    def add(self, spectrum: torch.Tensor, fx: torch.Tensor) -> None:
        if not self.lams:
            return
        power = spectrum.abs().square().sum(0).to(torch.float64)
        self.total += float(power.sum())
        for i, (row, (_, lx)) in enumerate(zip(self.rows, self.limits)):
            self.kept[i] += float(row @ power @ (fx < lx).to(torch.float64))

    def report(self) -> None:
        for lam, kept, (_, lx) in zip(self.lams, self.kept, self.limits):
            lost = 1 - kept / self.total if self.total > 0 else 0.0
            if lost > 1e-4 and math.isfinite(lost):
                warnings.warn(
                    f"band-limited ASM drops {lost:.3%} of the field's spectral energy at "
                    f"z = {self.z:.6g} m, lambda = {lam:.6g} m (band limit {lx:.6g} cycles/m along x, "
                    f"critical distance "
                    f"{asm_critical_distance(self.grid, lam, self.padding):.6g} m); "
                    "pad more or use a Fresnel/Fraunhofer propagator", SamplingWarning, stacklevel=3)
