"""Refractive-index dispersion: Cauchy and Sellmeier models, presets and a registry by name.

Wavelengths are metres everywhere in labflow. Datasheets quote dispersion coefficients for
wavelengths in micrometres, so every model stores its coefficients *in the datasheet's units* (um) and
converts the wavelength explicitly (``lambda_um = wavelength / 1e-6``) before evaluating; a coefficient
copied from a datasheet therefore never needs rescaling by hand.

Models accept numpy arrays, Python floats and torch tensors (evaluate in float64 where the phase
matters) and return the same kind.

Each model checks its wavelengths against its ``valid_range``: outside it, where the curve is an
extrapolation, it warns with :class:`~labflow.errors.OutOfRangeWarning` (make it an error with
``warnings.simplefilter("error", OutOfRangeWarning)``); where the formula has no real index at all
(``n^2 <= 0`` or not finite, e.g. next to a Sellmeier resonance) it raises
:class:`~labflow.errors.InputError`.

Each preset's ``reference`` cites the publication its coefficients come from; a preset for which no
citable source was found says so, starting with ``UNVERIFIED``.
"""

from __future__ import annotations

import difflib
import warnings
from dataclasses import dataclass
from typing import Protocol, TypeVar, Union

import numpy as np
import torch

from labflow.errors import InputError, NotFoundError, OutOfRangeWarning

MICROMETRE = 1e-6
"""Metres per micrometre: the wavelength unit of every datasheet coefficient below."""

ArrayLike = TypeVar("ArrayLike", float, np.ndarray, torch.Tensor)


class Dispersion(Protocol):
    """Anything that gives a refractive index for a vacuum wavelength in metres."""

    name: str

    def n(self, wavelength: ArrayLike) -> ArrayLike:
        """Refractive index (dimensionless) at ``wavelength`` (metres)."""


@dataclass(frozen=True)
class Cauchy:
    """Cauchy (Laurent power-series) dispersion ``n = sum_k c_k * (lambda / 1 um) ** p_k``.

    The default powers ``(0, -2, -4)`` give the three-term Cauchy formula ``A + B/lambda^2 + C/lambda^4``
    with ``B`` in um^2 and ``C`` in um^4, the form used by resist and polymer datasheets.

    Parameters
    ----------
    name : str
        Material name.
    coefficients : tuple of float
        ``c_k`` for wavelengths in micrometres (``c_k`` has unit um^(-p_k)).
    powers : tuple of int
        Exponents ``p_k`` of the wavelength in micrometres.
    reference : str
        Source of the coefficients (publication or datasheet and year).
    valid_range : tuple of float
        Wavelength range ``(min, max)`` the coefficients were fitted over, metres.
    """

    name: str
    coefficients: tuple[float, ...]
    powers: tuple[int, ...] = (0, -2, -4)
    reference: str = ""
    valid_range: tuple[float, float] = (0.0, np.inf)

    def __post_init__(self) -> None:
        if len(self.coefficients) > len(self.powers):
            raise ValueError(f"{self.name}: {len(self.coefficients)} coefficients for powers {self.powers}")

    def n(self, wavelength: ArrayLike) -> ArrayLike:
        """Refractive index (dimensionless) at vacuum ``wavelength`` (metres)."""
        _check_range(self, wavelength)
        lam_um = wavelength / MICROMETRE
        zero = 0 * lam_um  # of the wavelength's type (float, array or tensor), where the sum starts
        n = sum((c * lam_um**p for c, p in zip(self.coefficients, self.powers)), zero)
        return _require_real(self, wavelength, n)


@dataclass(frozen=True)
class Sellmeier:
    """Sellmeier dispersion ``n^2 = 1 + sum_k B_k lambda^2 / (lambda^2 - C_k)`` with lambda in um.

    Parameters
    ----------
    name : str
        Material name.
    b : tuple of float
        Oscillator strengths ``B_k`` (dimensionless).
    c : tuple of float
        Resonance terms ``C_k`` in um^2 (the square of the resonance wavelength in um).
    reference : str
        Source of the coefficients (publication or datasheet and year).
    valid_range : tuple of float
        Wavelength range ``(min, max)`` the coefficients were fitted over, metres.
    """

    name: str
    b: tuple[float, ...]
    c: tuple[float, ...]
    reference: str = ""
    valid_range: tuple[float, float] = (0.0, np.inf)

    def n(self, wavelength: ArrayLike) -> ArrayLike:
        """Refractive index (dimensionless) at vacuum ``wavelength`` (metres)."""
        _check_range(self, wavelength)
        lam2 = (wavelength / MICROMETRE) ** 2
        zero = 0 * lam2  # of the wavelength's type (float, array or tensor), where the sum starts
        n2 = _require_real(self, wavelength, 1 + sum((b * lam2 / (lam2 - c) for b, c in zip(self.b, self.c)),
                                                     zero))
        return n2**0.5


Material = Union[Cauchy, Sellmeier]

FUSED_SILICA = Sellmeier(
    name="fused_silica",
    b=(0.6961663, 0.4079426, 0.8974794),
    c=(0.0684043**2, 0.1162414**2, 9.896161**2),
    reference="I. H. Malitson, 'Interspecimen comparison of the refractive index of fused silica', "
    "J. Opt. Soc. Am. 55, 1205-1209 (1965); three-term Sellmeier at 20 C, 0.21-3.71 um",
    valid_range=(0.21e-6, 3.71e-6),
)
"""Fused silica (Malitson 1965): Sellmeier, resonances 0.0684043, 0.1162414 and 9.896161 um."""

SODA_LIME = Cauchy(
    name="soda_lime",
    coefficients=(1.5130, -0.003169, 0.003962),
    powers=(0, 2, -2),
    reference="M. Rubin, 'Optical properties of soda lime silica glasses', Solar Energy Materials 12, "
    "275-288 (1985); n = 1.5130 - 0.003169 lambda^2 + 0.003962 lambda^-2 (lambda in um), 0.31-4.6 um",
    valid_range=(0.31e-6, 4.6e-6),
)
"""Soda-lime float glass, the substrate of the masters and replicas (Rubin 1985)."""

ORMOCOMP = Cauchy(
    name="ormocomp",
    coefficients=(1.50948, 0.0036492),
    powers=(0, -2),
    reference="UNVERIFIED: two-term Cauchy through n(589 nm) = 1.520 and n(1550 nm) = 1.511 (A = 1.50948, "
    "B = 0.0036492 um^2), indices quoted for cured OrmoComp that could not be traced to a datasheet or "
    "paper; replace with the manufacturer's values or a measurement (labflow calibrate material)",
    valid_range=(0.589e-6, 1.55e-6),
)
"""OrmoComp (cured), the NIL replica polymer: **unverified** placeholder dispersion.

A two-term Cauchy through two indices of unknown origin (1.520 at 589 nm, 1.511 at 1550 nm, given to
three decimals); nothing published was found to confirm either point, so the accuracy of ``n`` is
unknown. ``valid_range`` is the span of the two points; outside it the curve is an extrapolation.
"""

AZ_4562 = Cauchy(
    name="az4562",
    coefficients=(1.594, 0.01152),
    powers=(0, -2),
    reference="UNVERIFIED: n = 1.594 + 0.01152 / lambda^2 (lambda in um), a two-term Cauchy said to fit "
    "the AZ 4562 dispersion plotted in Fig. S8 of Xiao et al., Light Sci. Appl. 11, 323 (2022) (mean "
    "n ~ 1.63 over 400-1100 nm), not checked against it; not the Cauchy constants N1, N2, N3 of "
    "MicroChemicals' 'Optical Parameters of Photoresists' (rev. 2010), which should replace it",
    valid_range=(0.4e-6, 1.1e-6),
)
"""AZ 4562 positive resist, the grayscale master material: **unverified** placeholder dispersion.

A two-term Cauchy of third-party origin, not a manufacturer's or a paper's published coefficients,
and for an unstated resist state (unexposed or bleached); replace it with the datasheet's Cauchy
constants for the bleached resist or with a measurement.
"""

_REGISTRY: dict[str, Material] = {m.name: m for m in (FUSED_SILICA, SODA_LIME, ORMOCOMP, AZ_4562)}


def material_names() -> list[str]:
    """Names of the registered materials, sorted."""
    return sorted(_REGISTRY)


def get_material(name: str) -> Material:
    """Return the registered material called ``name`` (case, spaces, ``-`` and ``_`` ignored).

    Raises
    ------
    NotFoundError
        If no material has that name; the message lists the closest names.
    """
    key = _normalise(name)
    for registered, material in _REGISTRY.items():
        if _normalise(registered) == key:
            return material
    close = difflib.get_close_matches(key, [_normalise(n) for n in _REGISTRY], n=3, cutoff=0.5)
    close = [n for n in _REGISTRY if _normalise(n) in close]
    hint = (f"did you mean {', '.join(repr(c) for c in close)}?" if close
            else f"known: {', '.join(material_names())}")
    raise NotFoundError(f"unknown material {name!r}; {hint}")


def register_material(material: Material) -> None:
    """Add ``material`` to the registry under ``material.name``.

    Raises
    ------
    ValueError
        If a different material is already registered under that name.
    """
    existing = _REGISTRY.get(material.name)
    if existing is not None and existing != material:
        raise ValueError(f"material {material.name!r} is already registered as {existing!r}")
    _REGISTRY[material.name] = material


def _check_range(material: Material, wavelength: ArrayLike) -> None:
    """Warn (:class:`OutOfRangeWarning`) if any ``wavelength`` (metres) lies outside ``valid_range``."""
    lam = _numpy(wavelength)
    lo, hi = material.valid_range
    if lam.size and (lam.min() < lo or lam.max() > hi):  # NaN fails both: _require_real refuses it
        warnings.warn(
            f"{material.name}: n(lambda) evaluated at {lam.min() * 1e9:.4g}..{lam.max() * 1e9:.4g} nm, "
            f"outside the {lo * 1e9:.4g}..{hi * 1e9:.4g} nm its coefficients hold for, so the index is an "
            "extrapolation; use wavelengths inside that range or a material calibrated there "
            "(labflow calibrate material)", OutOfRangeWarning, stacklevel=3)


def _require_real(material: Material, wavelength: ArrayLike, value: ArrayLike) -> ArrayLike:
    """``value`` (n, or n^2 for Sellmeier) if finite and positive at every wavelength; else raise."""
    v = _numpy(value)
    bad = np.ones(v.shape, bool) if np.iscomplexobj(v) else ~(np.isfinite(v) & (v > 0))
    if bad.any():
        lam = np.broadcast_to(_numpy(wavelength), bad.shape)[bad]
        lam = lam[np.isfinite(lam)]
        where = f"{lam.min() * 1e9:.6g} nm" if lam.size else "a wavelength of NaN"
        raise InputError(
            f"{material.name} has no real refractive index at {where} (its dispersion "
            f"formula gives n^2 <= 0, NaN or infinity there, as next to a resonance); the model holds for "
            f"{material.valid_range[0] * 1e9:.4g}..{material.valid_range[1] * 1e9:.4g} nm")
    return value


def _numpy(x: ArrayLike) -> np.ndarray:
    return np.asarray(x.detach().cpu().numpy() if isinstance(x, torch.Tensor) else x)


def _normalise(name: str) -> str:
    return "".join(ch for ch in name.lower() if ch.isalnum())
