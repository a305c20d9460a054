"""Scalar free-space propagators, batched over wavelengths and distances, differentiable, device-agnostic.

Conventions
-----------
* Time dependence ``exp(-i omega t)``: a plane wave travelling to +z is ``exp(+i k z)``; a converging
  lens is ``exp(-i pi r^2 / (lambda f))`` (see :func:`labflow.optics.thin_element.lens_phase`).
* Fields have shape ``(..., ny, nx)`` on a :class:`~labflow.optics.grid.Grid`. ``wavelength`` and
  ``distance`` (metres; scalars or tensors) broadcast together to a batch shape ``B``, and ``B``
  broadcasts against the field's leading dimensions with torch rules. So an ``(ny, nx)`` field with
  ``(W,)`` wavelengths gives ``(W, ny, nx)``; a ``(W, ny, nx)`` field behind a DOE with ``(W,)``
  wavelengths propagates each slice at its own wavelength; ``(W, 1)`` wavelengths with ``(Z,)``
  distances give ``(W, Z, ny, nx)``.
* Phase arguments (``k z``, chirps, DFT kernels) are formed in float64 and wrapped to ``[0, 2 pi)``
  before the cast to the field's dtype (complex64 by default). Pass wavelength and distance tensors
  in float64: a float32 wavelength is already off by ~4e-8 relative, i.e. 1e-5 rad over 300 rad of k z.
* Each batch item is transformed, filtered and transformed back on its own, so the padded spectra
  never exist all at once: memory is the input, the output and one padded spectrum. Transfer
  functions depend on ``fx^2`` and ``fy^2`` only, so only one quadrant of each is built and kept, and
  the spectrum is multiplied by it in place, block by block. They are cached per (method,
  wavelength, distance, grid, padding, device, dtype) in a bounded LRU (:data:`TRANSFER_CACHE`), one
  entry per batch item so that calls sharing wavelengths share entries; a wavelength or distance that
  requires grad bypasses the cache.

References: K. Matsushima and T. Shimobaba, "Band-limited angular spectrum method for numerical
simulation of free-space propagation in far and near fields", Opt. Express 17, 19662 (2009);
J. W. Goodman, Introduction to Fourier Optics, 3rd ed. (2005), ch. 4.
"""

from __future__ import annotations

import itertools
import math
from collections import OrderedDict
from typing import Callable, Literal

import torch

from labflow.errors import InputError
from labflow.optics.grid import Grid
from labflow.optics.sampling import (
    asm_critical_distance,
    check_band_limit_loss,
    check_single_fft_sampling,
    check_transfer_sampling,
    padded_shape,
)

TWO_PI = 2 * math.pi


class TransferCache:
    """A least-recently-used cache of transfer functions bounded by total bytes and entry count.

    Parameters
    ----------
    max_bytes : int
        Largest total size of the cached tensors, bytes; a tensor larger than this is never cached.
    max_entries : int
        Largest number of cached tensors.
    """

    def __init__(self, max_bytes: int = 1 << 30, max_entries: int = 256) -> None:
        self.max_bytes = max_bytes
        self.max_entries = max_entries
        self._entries: OrderedDict[tuple, torch.Tensor] = OrderedDict()
        self.hits = 0
        self.misses = 0

    @property
    def nbytes(self) -> int:
        """Total size of the cached tensors, bytes."""
        return sum(t.numel() * t.element_size() for t in self._entries.values())

    def __len__(self) -> int:
        return len(self._entries)

    def clear(self) -> None:
        """Drop every entry and reset the hit and miss counts."""
        self._entries.clear()
        self.hits = self.misses = 0

    def get(self, key: tuple, build: Callable[[], torch.Tensor]) -> torch.Tensor:
        """Return the tensor cached under ``key``, building and storing it on a miss."""
        if key in self._entries:
            self.hits += 1
            self._entries.move_to_end(key)
            return self._entries[key]
        self.misses += 1
        value = build()
        size = value.numel() * value.element_size()
        if size <= self.max_bytes and self.max_entries > 0:
            self._entries[key] = value
            while len(self._entries) > self.max_entries or self.nbytes > self.max_bytes:
                self._entries.popitem(last=False)
        return value


TRANSFER_CACHE = TransferCache()
"""The process-wide transfer-function cache (1 GiB, 256 entries); replace its limits to tune."""


def angular_spectrum(
    field: torch.Tensor,
    grid: Grid,
    wavelength: torch.Tensor | float,
    distance: torch.Tensor | float,
    padding: float = 2.0,
    band_limit: bool = True,
    check: bool = True,
    cache: TransferCache | None = TRANSFER_CACHE,
) -> torch.Tensor:
    """Band-limited angular-spectrum propagation (Matsushima & Shimobaba 2009).

    ``U(z) = IFFT[ FFT[U(0)] exp(i 2 pi z sqrt(1/lambda^2 - fx^2 - fy^2)) ]`` on a grid zero-padded by
    ``padding`` per axis (2: a linear convolution over the input window), evanescent waves dropped,
    and frequencies beyond the band limit (where the transfer function would be undersampled) zeroed.
    Exact scalar diffraction (Rayleigh-Sommerfeld first kind) within the band; negative distances
    propagate backwards.

    Parameters
    ----------
    field : torch.Tensor
        Complex field, shape ``(..., ny, nx)``; real input is promoted to complex64.
    grid : Grid
        Grid of ``field`` (pitch in metres); the output is on the same grid.
    wavelength : torch.Tensor or float
        Vacuum wavelengths, metres (see module notes on batching).
    distance : torch.Tensor or float
        Propagation distances, metres.
    padding : float
        Zero-padding factor per axis, >= 1; 1 gives a periodic (circular) propagation.
    band_limit : bool
        Apply the Matsushima-Shimobaba band limit.
    check : bool
        Warn (:class:`~labflow.optics.sampling.SamplingWarning`) when the band limit removes more than
        1e-4 of the field's spectral energy; see :func:`~labflow.optics.sampling.check_band_limit_loss`.
    cache : TransferCache or None
        Transfer-function cache; ``None`` disables caching.

    Returns
    -------
    torch.Tensor
        Propagated field on ``grid``, shape ``broadcast(field.shape[:-2], B) + (ny, nx)``.
    """
    return _transfer_propagate("asm", field, grid, wavelength, distance, padding, band_limit, check, cache)


def fresnel_transfer(
    field: torch.Tensor,
    grid: Grid,
    wavelength: torch.Tensor | float,
    distance: torch.Tensor | float,
    padding: float = 2.0,
    check: bool = True,
    cache: TransferCache | None = TRANSFER_CACHE,
) -> torch.Tensor:
    """Fresnel (paraxial) transfer-function propagation on the input grid.

    ``H = exp(i k z) exp(-i pi lambda z (fx^2 + fy^2))``. Valid for short distances: beyond
    ``z_c = P dx^2 / lambda`` the chirp aliases and, with ``check``, a
    :class:`~labflow.errors.SamplingError` is raised.

    Parameters
    ----------
    field, grid, wavelength, distance, padding, cache
        As for :func:`angular_spectrum` (lengths in metres).
    check : bool
        Raise when the transfer function would alias.

    Returns
    -------
    torch.Tensor
        Propagated field on ``grid``.
    """
    return _transfer_propagate("fresnel", field, grid, wavelength, distance, padding, False, check, cache)


def fresnel_output_grid(grid: Grid, wavelength: float, distance: float) -> Grid:
    """Output grid of a single-FFT Fresnel or Fraunhofer step: centred, pitch ``lambda z / (N d)`` (metres).

    Parameters
    ----------
    grid : Grid
        Input grid, metres.
    wavelength : float
        Vacuum wavelength, metres.
    distance : float
        Propagation distance (or focal length), metres.
    """
    scale = abs(wavelength * distance)
    (ny, nx), (dy, dx) = grid.shape, grid.pitch
    return Grid.centered(grid.shape, (scale / (ny * dy), scale / (nx * dx)))


def fresnel_single_fft(
    field: torch.Tensor,
    grid: Grid,
    wavelength: torch.Tensor | float,
    distance: torch.Tensor | float,
    output_grid: Grid | None = None,
    check: bool = True,
) -> torch.Tensor:
    """Fresnel diffraction integral evaluated as one scaled Fourier transform.

    ``U(u) = exp(ikz)/(i lambda z) exp(i pi u^2/(lambda z)) sum U(x) exp(i pi x^2/(lambda z))
    exp(-i 2 pi x.u/(lambda z)) dx dy``. Without ``output_grid`` the transform is an FFT and the output
    pitch is ``lambda z / (N dx)`` (:func:`fresnel_output_grid`), which needs one ``lambda z`` for the
    whole batch; with ``output_grid`` a matrix DFT evaluates the integral on that grid for every
    wavelength, so a broadband PSF lands on one sensor pitch.

    Parameters
    ----------
    field, grid, wavelength, distance
        As for :func:`angular_spectrum` (metres); distances must be positive.
    output_grid : Grid, optional
        Output sampling (metres); default :func:`fresnel_output_grid`.
    check : bool
        Raise :class:`~labflow.errors.SamplingError` where the result would alias: output samples
        beyond the alias window ``|u| <= lambda z / (2 d)``, or an input chirp sampled below Nyquist
        where the field is non-zero (``z < 2 d |x|max / lambda``); see
        :func:`~labflow.optics.sampling.check_single_fft_sampling`.

    Returns
    -------
    torch.Tensor
        Field on the output grid, shape ``broadcast(field.shape[:-2], B) + output_grid.shape``.
    """
    return _scaled_transform(field, grid, wavelength, distance, output_grid, input_chirp=True, check=check)


def fraunhofer(
    field: torch.Tensor,
    grid: Grid,
    wavelength: torch.Tensor | float,
    distance: torch.Tensor | float,
    output_grid: Grid | None = None,
    check: bool = True,
) -> torch.Tensor:
    """Fraunhofer (far-field) diffraction: :func:`fresnel_single_fft` without the input chirp.

    Valid when ``z >> (aperture size)^2 / lambda``; arguments and output as for
    :func:`fresnel_single_fft` (metres); ``check`` refuses output samples beyond the alias window.
    """
    return _scaled_transform(field, grid, wavelength, distance, output_grid, input_chirp=False, check=check)


def focal_plane(
    field: torch.Tensor,
    grid: Grid,
    wavelength: torch.Tensor | float,
    focal_length: torch.Tensor | float,
    output_grid: Grid | None = None,
    check: bool = True,
) -> torch.Tensor:
    """Field in the back focal plane of an ideal thin lens placed right after ``field``.

    The lens phase ``exp(-i pi x^2/(lambda f))`` cancels the Fresnel input chirp, so the focal field is
    exactly (in the paraxial approximation) the Fraunhofer transform at ``z = f``, including its output
    quadratic phase. Pass a sensor ``output_grid`` to sample every wavelength on the same pitch.

    Parameters
    ----------
    field, grid, wavelength
        As for :func:`angular_spectrum` (metres).
    focal_length : torch.Tensor or float
        Focal length, metres (> 0).
    output_grid : Grid, optional
        Output sampling, metres; default :func:`fresnel_output_grid` with ``z = f``.
    check : bool
        Refuse output samples beyond the alias window ``|u| <= lambda f / (2 d)``.

    Returns
    -------
    torch.Tensor
        Focal-plane field, shape ``broadcast(field.shape[:-2], B) + output_grid.shape``.
    """
    return fraunhofer(field, grid, wavelength, focal_length, output_grid, check)


def _transfer_propagate(
    method: Literal["asm", "fresnel"],
    field: torch.Tensor,
    grid: Grid,
    wavelength: torch.Tensor | float,
    distance: torch.Tensor | float,
    padding: float,
    band_limit: bool,
    check: bool,
    cache: TransferCache | None,
) -> torch.Tensor:
    field = _complex_field(field, grid)
    lam, z = _batch(wavelength, distance, field.device)
    if check and method == "fresnel":
        check_transfer_sampling(grid, lam, z, method, padding)
    shape = padded_shape(grid, padding)
    real = torch.float64 if field.dtype == torch.complex128 else torch.float32
    lam_b, z_b = torch.broadcast_tensors(lam, z)
    batch, (ny, nx) = lam_b.shape, grid.shape
    if check and band_limit and method == "asm" and (
        z.abs().max() > asm_critical_distance(grid, float(lam.max()), padding)
    ):
        with torch.no_grad():
            power = sum(torch.fft.fft2(u, s=shape).abs() ** 2 for u in field.reshape(-1, ny, nx))
        check_band_limit_loss(power, grid, lam, z, padding)
    out_batch = torch.broadcast_shapes(field.shape[:-2], batch)
    source = field.expand(out_batch + (ny, nx))
    out = field.new_empty(out_batch + (ny, nx))
    lead = (slice(None),) * (len(out_batch) - len(batch))
    # one padded spectrum per batch item, so memory does not grow with the number of wavelengths;
    # a field shared by every item is transformed once
    shared_field = all(f == 1 for f, b in zip(reversed(field.shape[:-2]), reversed(batch)) if b > 1)
    shared: torch.Tensor | None = None
    last = lam_b.numel() - 1
    for k, (index, lam_i, z_i) in enumerate(zip(itertools.product(*map(range, batch)), lam_b.reshape(-1),
                                                 z_b.reshape(-1))):
        item = lead + tuple(i if b > 1 else slice(None) for i, b in zip(index, batch))
        if shared_field:
            if shared is None:
                shared = torch.fft.fft2(source[item], s=shape)
            # the last item (the only one, at a single wavelength) may consume the shared spectrum
            spectrum = shared if k == last else shared.clone()
        else:
            spectrum = torch.fft.fft2(source[item], s=shape)

        def build(lam_i: torch.Tensor = lam_i, z_i: torch.Tensor = z_i) -> torch.Tensor:
            return _quadrant(method, grid, shape, lam_i, z_i, band_limit, real)

        if cache is None or lam.requires_grad or z.requires_grad:
            quadrant = build()
        else:
            key = (method, float(lam_i), float(z_i), grid.shape, grid.pitch, shape, band_limit,
                   str(field.device), real)
            with torch.no_grad():
                quadrant = cache.get(key, build)
        if quadrant.requires_grad:
            spectrum = spectrum * _unfold(quadrant, shape)
        else:
            _multiply_by_quadrant_(spectrum, quadrant, shape)
        out[item] = torch.fft.ifft2(spectrum)[..., :ny, :nx]
    return out


def _quadrant(
    method: str,
    grid: Grid,
    shape: tuple[int, int],
    lam: torch.Tensor,
    z: torch.Tensor,
    band_limit: bool,
    real: torch.dtype,
) -> torch.Tensor:
    """Transfer function at ``|f| = k / (P d)``, ``k = 0..P//2``, per axis: shape ``(P0//2+1, P1//2+1)``.

    Every transfer function here depends on ``fx^2`` and ``fy^2`` only, so this quarter of the
    spectrum determines the rest (:func:`_unfold`, :func:`_multiply_by_quadrant_`) at a quarter of
    the cost to build and to keep.
    """
    fy, fx = (torch.arange(p // 2 + 1, dtype=torch.float64, device=lam.device) / (p * d)
              for p, d in zip(shape, grid.pitch))
    return transfer_at(method, grid, shape, fy, fx, lam, z, band_limit, real)


def transfer_at(
    method: str,
    grid: Grid,
    shape: tuple[int, int],
    fy: torch.Tensor,
    fx: torch.Tensor,
    lam: torch.Tensor,
    z: torch.Tensor,
    band_limit: bool,
    real: torch.dtype,
) -> torch.Tensor:
    """Transfer function ``(len(fy), len(fx))`` at frequency moduli ``fy``, ``fx`` (cycles/m, float64).

    ``method`` is ``"asm"`` or ``"fresnel"``; ``shape`` the padded FFT shape (it sets the band limit);
    ``lam``, ``z`` one wavelength and distance (metres, float64 0-d tensors); ``real`` the real dtype of
    the result's parts. A block of any transfer function here, for streamed propagation.
    """
    if method == "fresnel":
        # separable chirp: exp(i k z) exp(-i pi lambda z fy^2) exp(-i pi lambda z fx^2)
        phase = (TWO_PI * z / lam - math.pi * lam * z * fy**2)[:, None] - (math.pi * lam * z * fx**2)[None, :]
        return _phasor(phase, real)
    f2 = fy[:, None] ** 2 + fx[None, :] ** 2
    kz = torch.sqrt(torch.clamp(lam**-2 - f2, min=0.0))
    keep = f2 < lam**-2
    if band_limit:
        limits = [1 / (lam * torch.sqrt((2 * z.abs() / (p * d)) ** 2 + 1)) for p, d in zip(shape, grid.pitch)]
        keep = keep & (fy[:, None] < limits[0]) & (fx[None, :] < limits[1])
    return _phasor(TWO_PI * z * kz, real) * keep


def _mirror(p: int, device: torch.device) -> torch.Tensor:
    """Quadrant index ``min(i, P - i)`` of each FFT-ordered frequency index ``i`` of a length-``P`` axis."""
    i = torch.arange(p, device=device)
    return torch.minimum(i, p - i)


def _unfold(quadrant: torch.Tensor, shape: tuple[int, int]) -> torch.Tensor:
    """Full FFT-ordered transfer function ``(..., P0, P1)`` from its quadrant (differentiable)."""
    rows, cols = (_mirror(p, quadrant.device) for p in shape)
    return quadrant[..., rows, :][..., cols]


def _multiply_by_quadrant_(
    spectrum: torch.Tensor, quadrant: torch.Tensor, shape: tuple[int, int], strip: int | None = None
) -> None:
    """Multiply an FFT-ordered ``(..., P0, P1)`` spectrum in place by the transfer function of ``quadrant``.

    Row ``i`` of the spectrum takes quadrant row ``min(i, P0 - i)``, and likewise for columns. The
    mirrored rows and columns are flipped ``strip`` rows at a time. Single-threaded, strips of 256
    rows keep each flipped copy in cache (4096^2: 114 ms against 122 ms unstripped); with more threads
    every strip is a parallel region whose barrier waits for the slowest thread, so the default is one
    strip (2 threads on a loaded 2-core machine: 202 ms against 783 ms in strips of 256).
    """
    if strip is None:
        strip = 256 if torch.get_num_threads() == 1 else shape[0]
    (h0, h1), (m0, m1) = ((p // 2 for p in shape), (p - p // 2 for p in shape))
    left, right = slice(0, h1 + 1), slice(h1 + 1, None)
    spectrum[..., : h0 + 1, left].mul_(quadrant)
    for r0 in range(0, h0 + 1, strip):  # upper rows, mirrored columns
        rows = slice(r0, min(r0 + strip, h0 + 1))
        spectrum[..., rows, right].mul_(quadrant[rows, 1:m1].flip(-1))
    for k0 in range(0, m0 - 1, strip):  # lower rows h0 + 1 + k take quadrant rows m0 - 1 - k
        k1 = min(k0 + strip, m0 - 1)
        mirrored = quadrant[m0 - k1 : m0 - k0].flip(0)
        rows = slice(h0 + 1 + k0, h0 + 1 + k1)
        spectrum[..., rows, left].mul_(mirrored)
        spectrum[..., rows, right].mul_(mirrored[:, 1:m1].flip(-1))


def _scaled_transform(
    field: torch.Tensor,
    grid: Grid,
    wavelength: torch.Tensor | float,
    distance: torch.Tensor | float,
    output_grid: Grid | None,
    input_chirp: bool,
    check: bool,
) -> torch.Tensor:
    field = _complex_field(field, grid)
    lam, z = _batch(wavelength, distance, field.device)
    if bool((z <= 0).any()):
        raise InputError(f"single-FFT Fresnel/Fraunhofer needs distances > 0 m, got {z.min().item():.6g} m")
    if check:
        grid_out = output_grid or fresnel_output_grid(grid, float(lam.reshape(-1)[0]),
                                                      float(z.reshape(-1)[0]))
        support = _support(field, grid) if input_chirp else None
        if support is not None or output_grid is not None:  # the default FFT grid is the alias window
            check_single_fft_sampling(grid, lam, z, grid_out, support)
    real = torch.float64 if field.dtype == torch.complex128 else torch.float32
    lam_b, z_b = torch.broadcast_tensors(lam, z)
    lz = lam_b * z_b  # metres^2, shape B
    lz_ = lz[..., None, None]
    y_in = torch.as_tensor(grid.y, dtype=torch.float64, device=field.device)
    x_in = torch.as_tensor(grid.x, dtype=torch.float64, device=field.device)
    if input_chirp:
        field = field * _phasor(math.pi * (y_in[:, None] ** 2 + x_in[None, :] ** 2) / lz_, real)
    if output_grid is None:
        if lz.numel() and not torch.allclose(lz, lz.reshape(-1)[0], rtol=1e-12, atol=0):
            raise InputError(
                f"lambda*z varies over the batch ({lz.min().item():.6g} to {lz.max().item():.6g} m^2), "
                "so the FFT output pitch would too; pass output_grid to sample all on one pitch"
            )
        output_grid = fresnel_output_grid(grid, float(lam_b.reshape(-1)[0]), float(z_b.reshape(-1)[0]))
        y_out = torch.as_tensor(output_grid.y, dtype=torch.float64, device=field.device)
        x_out = torch.as_tensor(output_grid.x, dtype=torch.float64, device=field.device)
        # sum_j U_j exp(-i 2 pi x_j u_m / (lambda z)) with x_j = x_0 + j dx, u_m = (m - N//2) du
        shift = _phasor(-TWO_PI * (y_in[0] * y_out[:, None] + x_in[0] * x_out[None, :]) / lz_, real)
        spectrum = torch.fft.fftshift(torch.fft.fft2(field), dim=(-2, -1)) * shift
    else:
        y_out = torch.as_tensor(output_grid.y, dtype=torch.float64, device=field.device)
        x_out = torch.as_tensor(output_grid.x, dtype=torch.float64, device=field.device)
        dft_y = _phasor(-TWO_PI * y_out[:, None] * y_in[None, :] / lz_, real)  # B + (my, ny)
        dft_x = _phasor(-TWO_PI * x_in[:, None] * x_out[None, :] / lz_, real)  # B + (nx, mx)
        spectrum = dft_y @ field @ dft_x
    piston = TWO_PI * z_b / lam_b  # k z, radians
    chirp = math.pi * (y_out[:, None] ** 2 + x_out[None, :] ** 2) / lz_ + piston[..., None, None]
    prefactor = grid.pitch[0] * grid.pitch[1] / lz_  # 1 / (i lambda z) dx dy, modulus
    return spectrum * _phasor(chirp - math.pi / 2, real) * prefactor.to(real)


def _support(field: torch.Tensor, grid: Grid, threshold: float = 1e-4) -> tuple[float, float] | None:
    """Largest ``(|y|, |x|)`` (metres) of samples above ``threshold`` of the peak amplitude; None if all 0."""
    with torch.no_grad():
        amplitude = field.detach().abs().reshape(-1, *grid.shape).amax(0)
        peak = float(amplitude.max()) if amplitude.numel() else 0.0
        if peak == 0:
            return None
        rows, cols = (torch.nonzero(amplitude > threshold * peak).cpu().numpy().T)
    return float(abs(grid.y[rows]).max()), float(abs(grid.x[cols]).max())


def _phasor(phase: torch.Tensor, real: torch.dtype) -> torch.Tensor:
    wrapped = torch.remainder(phase, TWO_PI).to(real)
    return torch.polar(torch.ones_like(wrapped), wrapped)


def _complex_field(field: torch.Tensor, grid: Grid) -> torch.Tensor:
    if not isinstance(field, torch.Tensor):
        raise InputError(f"field must be a torch.Tensor, got {type(field).__name__}")
    grid.require_shape(field.shape, "field")
    if not field.is_complex():
        field = field.to(torch.complex128 if field.dtype == torch.float64 else torch.complex64)
    return field


def _batch(wavelength: torch.Tensor | float, distance: torch.Tensor | float,
           device: torch.device) -> tuple[torch.Tensor, torch.Tensor]:
    lam = torch.as_tensor(wavelength, dtype=torch.float64, device=device)
    z = torch.as_tensor(distance, dtype=torch.float64, device=device)
    if bool((lam <= 0).any()) or bool((lam > 1e-3).any()):
        raise InputError(
            "wavelengths must be in metres between 0 and 1 mm, "
            f"got {lam.min().item():.6g} to {lam.max().item():.6g}"
        )
    try:
        torch.broadcast_shapes(lam.shape, z.shape)
    except RuntimeError:
        raise InputError(f"wavelength shape {tuple(lam.shape)} and distance shape {tuple(z.shape)} "
                         "do not broadcast") from None
    return lam, z
