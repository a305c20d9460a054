"""Fit Cauchy or Sellmeier coefficients to measured (wavelength, index) pairs.

The fit is pure: arrays in, a :class:`DispersionFit` out. :func:`labflow.io.index_csv.parse_index_csv`
turns the text of a measurement CSV into arrays; storing the calibration record is the recipe's job.
"""

from __future__ import annotations

import warnings
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from labflow.errors import InputError
from labflow.io.index_csv import checked_index_table as _validated
from labflow.optics.materials import MICROMETRE, Cauchy, Material, Sellmeier


@dataclass(frozen=True)
class DispersionFit:
    """The result of a dispersion fit; falsy when the fit failed.

    Attributes
    ----------
    model : Cauchy or Sellmeier or None
        The fitted model (``None`` on failure).
    rms_residual : float
        Root-mean-square of ``n_model - n_measured`` over the points (dimensionless); ``nan`` on failure.
    max_residual : float
        Largest absolute residual (dimensionless); ``nan`` on failure.
    method : str
        How the coefficients were found, e.g. ``"cauchy-3 linear least squares"``.
    n_points : int
        Number of measured points used.
    message : str
        Why the fit failed, or ``""``.
    """

    model: Material | None
    rms_residual: float
    max_residual: float
    method: str
    n_points: int
    message: str = ""

    def __bool__(self) -> bool:
        return self.model is not None


def fit_cauchy(
    wavelength: np.ndarray, n: np.ndarray, terms: int = 3, name: str = "fitted_cauchy"
) -> DispersionFit:
    """Least-squares Cauchy fit ``n = A + B/lambda^2 + C/lambda^4 (+ ...)`` with lambda in um.

    Parameters
    ----------
    wavelength : array_like
        Vacuum wavelengths, metres.
    n : array_like
        Measured refractive indices (dimensionless), same length.
    terms : int
        Number of Cauchy terms (1 to 4): powers ``0, -2, -4, -6`` of the wavelength in um.
    name : str
        Name given to the fitted model.

    Returns
    -------
    DispersionFit
        Falsy with a message when there are fewer points than terms.
    """
    fit = _cauchy(*_validated(wavelength, n), terms, name)
    warn_of_an_outlier(fit, wavelength, n, lambda lam, n: _cauchy(lam, n, terms, name))
    return fit


def _cauchy(lam: np.ndarray, n: np.ndarray, terms: int, name: str) -> DispersionFit:
    if not 1 <= terms <= 4:
        raise InputError(f"Cauchy fit takes 1 to 4 terms, got {terms}")
    method = f"cauchy-{terms} linear least squares"
    if lam.size < terms:
        return _failed(method, lam.size, f"{lam.size} points cannot fix {terms} Cauchy coefficients")
    powers = tuple(-2 * k for k in range(terms))
    lam_um = lam / MICROMETRE
    design = np.stack([lam_um**p for p in powers], axis=1)
    coefficients, *_ = np.linalg.lstsq(design, n, rcond=None)
    model = Cauchy(name, tuple(float(c) for c in coefficients), powers, reference=f"labflow {method}",
                   valid_range=(float(lam.min()), float(lam.max())))
    return _result(model, lam, n, method)


def fit_sellmeier(
    wavelength: np.ndarray, n: np.ndarray, terms: int = 2, name: str = "fitted_sellmeier"
) -> DispersionFit:
    """Nonlinear least-squares Sellmeier fit with ``terms`` oscillators (lambda in um, C in um^2).

    The start point puts one resonance in the UV (0.1 um) and, for two or more terms, one in the IR
    (10 um), which is where glasses and polymers have them; ``B`` and ``C`` are kept >= 0 (physical
    oscillators).

    Parameters
    ----------
    wavelength : array_like
        Vacuum wavelengths, metres.
    n : array_like
        Measured refractive indices (dimensionless), same length.
    terms : int
        Number of Sellmeier oscillators (1 to 3).
    name : str
        Name given to the fitted model.

    Returns
    -------
    DispersionFit
        Falsy with a message when there are too few points or the optimiser does not converge.
    """
    fit = _sellmeier(*_validated(wavelength, n), terms, name)
    warn_of_an_outlier(fit, wavelength, n, lambda lam, n: _sellmeier(lam, n, terms, name))
    return fit


def _sellmeier(lam: np.ndarray, n: np.ndarray, terms: int, name: str) -> DispersionFit:
    if not 1 <= terms <= 3:
        raise InputError(f"Sellmeier fit takes 1 to 3 terms, got {terms}")
    method = f"sellmeier-{terms} trust-region least squares"
    if lam.size < 2 * terms:
        return _failed(method, lam.size, f"{lam.size} points cannot fix {2 * terms} Sellmeier coefficients")
    from scipy.optimize import least_squares  # deferred: scipy.optimize costs ~0.3 s to import

    lam2 = (lam / MICROMETRE) ** 2
    start_c = [0.01, 100.0, 0.02][:terms]
    start_b = [max(float(np.mean(n**2)) - 1, 0.1)] + [0.5] * (terms - 1)

    def residual(params: np.ndarray) -> np.ndarray:
        b, c = params[:terms], params[terms:]
        n2 = 1 + (b[None, :] * lam2[:, None] / (lam2[:, None] - c[None, :])).sum(axis=1)
        return np.sqrt(np.abs(n2)) - n

    solution = least_squares(residual, np.array(start_b + start_c), bounds=(0, np.inf), method="trf",
                             x_scale="jac")
    if not solution.success:
        return _failed(method, lam.size, f"optimiser stopped: {solution.message}")
    b, c = solution.x[:terms], solution.x[terms:]
    n2 = 1 + (b[None, :] * lam2[:, None] / (lam2[:, None] - c[None, :])).sum(axis=1)
    if not np.all(np.isfinite(n2) & (n2 > 0)):
        return _failed(method, lam.size, "the fitted oscillators put a resonance among the measured "
                       "wavelengths; check the table for a bad row, or fit the Cauchy model")
    model = Sellmeier(name, tuple(map(float, b)), tuple(map(float, c)), reference=f"labflow {method}",
                      valid_range=(float(lam.min()), float(lam.max())))
    return _result(model, lam, n, method)


OUTLIER_INDEX = 5e-3
"""Index units. Ellipsometers and refractometers give n to a few 1e-4 and a good model follows a
glass or polymer to ~1e-4 over the visible, but a model short of terms misses by ~1e-3 at the ends of
a wide range; a point 5e-3 (1 % of n - 1) from what its neighbours predict is a slipped digit or a
value under the wrong wavelength, and moves a fitted 2 pi height by about 1 %."""
_SUSPECTS = 64
"""Points left out in turn, the worst-fitting first: all of a typical table (a model with enough terms
can bend to fit a bad point as well as the good ones, so its residual alone does not find it)."""


def warn_of_an_outlier(fit: DispersionFit, wavelength: np.ndarray, n: np.ndarray,
                       refit: Callable[[np.ndarray, np.ndarray], DispersionFit]) -> None:
    """Warn, naming the point, where the worst-fitting measurement is far from what the others predict.

    Each point of ``fit`` (up to :data:`_SUSPECTS`, the worst-fitting first) is left out in turn and the
    same model fitted to the rest; the first point that lies more than :data:`OUTLIER_INDEX` and ten
    times the others' RMS residual from their fit is named, where that fit follows the others to 1e-3
    rms (a model short of terms extrapolates to an end point badly and proves nothing). A leave-one-out
    test, because a single bad point drags a least-squares fit towards itself and hides in its own
    residual, sometimes behind a good point.

    Parameters
    ----------
    fit : DispersionFit
        The fit to all points (nothing is checked when it failed).
    wavelength, n : numpy.ndarray
        The measured points: metres and dimensionless.
    refit : callable
        ``refit(wavelength, n)``: the same fit on other points.
    """
    lam, n = _validated(wavelength, n)
    if not fit or fit.model is None:
        return
    for point in np.argsort(-np.abs(fit.model.n(lam) - n))[:_SUSPECTS]:  # worst first
        rest = np.arange(lam.size) != point
        others = refit(lam[rest], n[rest])
        if not others or others.model is None or others.rms_residual > OUTLIER_INDEX / 5:
            continue  # a model that misses the good points by 1e-3 cannot judge one point
        with warnings.catch_warnings():  # a left-out end point lies outside the others' range
            warnings.simplefilter("ignore")
            try:
                off = abs(float(np.asarray(others.model.n(lam[point:point + 1]))[0]) - n[point])
            except InputError:  # the others' oscillators resonate at this point: no prediction there
                continue
        if off > max(OUTLIER_INDEX, 10 * others.rms_residual):
            warnings.warn(f"the measured n = {n[point]:.6g} at {lam[point] * 1e9:.6g} nm is {off:.2g} from "
                          f"what the other {rest.sum()} points give ({others.method}); check that row of "
                          "the table", stacklevel=3)
            return


def _result(model: Material, lam: np.ndarray, n: np.ndarray, method: str) -> DispersionFit:
    residual = model.n(lam) - n
    return DispersionFit(model, float(np.sqrt(np.mean(residual**2))), float(np.max(np.abs(residual))),
                         method, lam.size)


def _failed(method: str, n_points: int, message: str) -> DispersionFit:
    return DispersionFit(None, float("nan"), float("nan"), method, n_points, message)
