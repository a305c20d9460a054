"""Measured refractive-index tables (CSV): ``wavelength_nm`` (or ``_um``, ``_m``) and ``n`` columns.

No torch: a file is read and checked before any optics is imported, so a bad file is refused at
once; numpy is imported only for a table whose text has parsed.
"""

from __future__ import annotations

import csv
import math
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

from labflow.errors import InputError

if TYPE_CHECKING:
    import numpy as np

_WAVELENGTH_UNITS = {"m": 1.0, "um": 1e-6, "µm": 1e-6, "nm": 1e-9}
_OPTICAL = (100e-9, 30e-6)
"""The wavelengths a table may hold, metres: deep UV to thermal IR, where resists and glasses are measured."""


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
    skipped; extra columns are ignored, but every row has as many fields as the header. Each row is
    checked where it stands, so an error names its line: a wavelength between 100 nm and 30 µm (a unit
    slip such as ``wavelength_um`` over nanometre values lands outside it), an index >= 1, and no
    wavelength given twice.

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
        On a missing or unit-less wavelength column, a missing ``n`` column, a row with the wrong number
        of fields, a value that is not a number or not optical, or a repeated wavelength (the message
        gives the line).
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
    lam: list[float] = []
    n: list[float] = []
    first_line: dict[float, int] = {}
    for number, line in lines[1:]:
        row = next(csv.reader([line]))  # one line at a time: a stray quote cannot swallow the next rows
        if len(row) != len(columns):
            fields = f"{len(row)} field{'s' * (len(row) != 1)}"
            raise InputError(f"index CSV line {number} has {fields} but the header (line {header_line}) "
                             f"names {len(columns)}; give one value per column")
        try:
            lam.append(float(row[lam_index]) * _WAVELENGTH_UNITS[unit])
            n.append(float(row[n_index]))
        except ValueError:
            raise InputError(
                f"index CSV line {number}: {row} is not two numbers under {lam_column}, n") from None
        if not (_OPTICAL[0] <= lam[-1] <= _OPTICAL[1] and math.isfinite(n[-1]) and n[-1] >= 1):
            raise InputError(f"index CSV line {number}: {row[lam_index]} {unit}, n = {row[n_index]} is not "
                             f"an optical wavelength (100 nm to 30 um) with an index >= 1; check the "
                             f"value and the column's unit")
        if lam[-1] in first_line:
            raise InputError(f"index CSV lines {first_line[lam[-1]]} and {number} both give "
                             f"{row[lam_index]} {unit}; a table holds one index per wavelength")
        first_line[lam[-1]] = number
    return checked_index_table(lam, n)


def checked_index_table(wavelength: np.ndarray | Sequence[float],
                        n: np.ndarray | Sequence[float]) -> tuple[np.ndarray, np.ndarray]:
    """Wavelengths (metres) and indices as flat float64 arrays, checked to pair up and be physical.

    Raises
    ------
    InputError
        On unequal lengths, wavelengths outside (0, 1 mm) or indices below 1 or not finite.
    """
    import numpy as np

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

