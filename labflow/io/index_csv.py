"""Measured refractive-index tables (CSV): ``wavelength_nm`` (or ``_um``, ``_m``) and ``n`` columns.

numpy only (no torch): a file is read and checked before any optics is imported, so a bad file
is refused at once.
"""

from __future__ import annotations

import csv
import io
from pathlib import Path

import numpy as np

from labflow.errors import InputError

_WAVELENGTH_UNITS = {"m": 1.0, "um": 1e-6, "µm": 1e-6, "nm": 1e-9}


def read_index_csv(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """Read a measured-index CSV file into ``(wavelength, n)`` arrays (see :func:`parse_index_csv`).

    Parameters
    ----------
    path : pathlib.Path
        The CSV file, UTF-8 text.

    Returns
    -------
    wavelength : numpy.ndarray
        Vacuum wavelengths, metres (float64).
    n : numpy.ndarray
        Refractive indices (float64).

    Raises
    ------
    InputError
        Where the file is missing, is not UTF-8 text (an image or other binary file, say) or is not
        such a table.
    """
    if not path.is_file():
        raise InputError(f"index CSV {path} does not exist")
    data = path.read_bytes()
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as e:
        raise InputError(f"index CSV {path} is not a text file (byte {e.start} is not UTF-8); give a CSV "
                         f"with a header 'wavelength_nm,n' and one row per wavelength") from None
    if "\x00" in text:
        raise InputError(f"index CSV {path} is not a text file (it holds NUL bytes); give a CSV with a "
                         f"header 'wavelength_nm,n' and one row per wavelength")
    try:
        return parse_index_csv(text)
    except InputError as e:
        raise InputError(f"{path}: {e}") from None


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
    return checked_index_table(np.array(lam), np.array(n))


def checked_index_table(wavelength: np.ndarray, n: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Wavelengths (metres) and indices as flat float64 arrays, checked to pair up and be physical.

    Raises
    ------
    InputError
        On unequal lengths, wavelengths outside (0, 1 mm) or indices below 1 or not finite.
    """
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

