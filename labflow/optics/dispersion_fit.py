"""Fit Cauchy or Sellmeier coefficients to measured (wavelength, index) pairs.

The fit is pure: arrays in, a :class:`DispersionFit` out. :func:`parse_index_csv` turns the text of a
measurement CSV into arrays; opening the file and storing the calibration record is the recipe's job.
"""

from __future__ import annotations

import csv
import io
from dataclasses import dataclass

import numpy as np

from labflow.errors import InputError
from labflow.optics.materials import MICROMETRE, Cauchy, Material, Sellmeier

_WAVELENGTH_UNITS = {"m": 1.0, "um": 1e-6, "µm": 1e-6, "nm": 1e-9}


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
    lam, n = _validated(wavelength, n)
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
    lam, n = _validated(wavelength, n)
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
    model = Sellmeier(name, tuple(map(float, b)), tuple(map(float, c)), reference=f"labflow {method}",
                      valid_range=(float(lam.min()), float(lam.max())))
    return _result(model, lam, n, method)


def parse_index_csv(text: str) -> tuple[np.ndarray, np.ndarray]:
    """Parse a measured-index CSV into ``(wavelength, n)`` arrays.

    The header must name the wavelength column with its unit, ``wavelength_nm``, ``wavelength_um`` or
    ``wavelength_m``, and the index column ``n``. Blank lines and lines starting with ``#`` are
    skipped; extra columns are ignored.

    Parameters
    ----------
    text : str
        The CSV file's content.

    Returns
    -------
    wavelength : numpy.ndarray
        Vacuum wavelengths, metres (float64).
    n : numpy.ndarray
        Refractive indices (float64).

    Raises
    ------
    InputError
        On a missing or unit-less wavelength column, a missing ``n`` column, or a value that is not a
        number (the message gives the line).
    """
    lines = [(i, line) for i, line in enumerate(text.splitlines(), 1)
             if line.strip() and not line.lstrip().startswith("#")]
    if not lines:
        raise InputError("index CSV is empty; expected a header 'wavelength_nm,n' and rows")
    header_line, header = lines[0]
    columns = [c.strip().lower() for c in next(csv.reader([header]))]
    units = {c: c.split("_", 1)[1] for c in columns if c.startswith("wavelength_")}
    if len(units) != 1 or next(iter(units.values())) not in _WAVELENGTH_UNITS or "n" not in columns:
        raise InputError(
            f"index CSV header (line {header_line}) is {columns}; expected a 'wavelength_nm', "
            "'wavelength_um' or 'wavelength_m' column and an 'n' column"
        )
    (lam_column, unit), = units.items()
    lam_index, n_index = columns.index(lam_column), columns.index("n")
    rows = csv.reader(io.StringIO("\n".join(line for _, line in lines[1:])))
    lam, n = [], []
    for (number, _), row in zip(lines[1:], rows):
        try:
            lam.append(float(row[lam_index]) * _WAVELENGTH_UNITS[unit])
            n.append(float(row[n_index]))
        except (ValueError, IndexError):
            raise InputError(
                f"index CSV line {number}: {row} is not two numbers under {lam_column}, n") from None
    return _validated(np.array(lam), np.array(n))


def _validated(wavelength: np.ndarray, n: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    lam = np.asarray(wavelength, dtype=np.float64).ravel()
    n = np.asarray(n, dtype=np.float64).ravel()
    if lam.shape != n.shape:
        raise InputError(f"{lam.size} wavelengths but {n.size} indices; give one index per wavelength")
    if lam.size and not (np.all(np.isfinite(lam)) and np.all(lam > 0) and np.all(lam < 1e-3)):
        raise InputError(
            f"wavelengths must be in metres, between 0 and 1 mm; got {lam.min():.6g} to {lam.max():.6g} "
            "(convert nm or um to metres)"
        )
    if n.size and not (np.all(np.isfinite(n)) and np.all(n >= 1)):
        raise InputError(f"refractive indices must be finite and >= 1; got {n.min():.6g} to {n.max():.6g}")
    return lam, n


def _result(model: Material, lam: np.ndarray, n: np.ndarray, method: str) -> DispersionFit:
    residual = model.n(lam) - n
    return DispersionFit(model, float(np.sqrt(np.mean(residual**2))), float(np.max(np.abs(residual))),
                         method, lam.size)


def _failed(method: str, n_points: int, message: str) -> DispersionFit:
    return DispersionFit(None, float("nan"), float("nan"), method, n_points, message)
