"""Levelling of AFM height maps as a list of replayable steps (pure numpy).

Each step is a small frozen dataclass: a ``name``, its parameters, ``apply(z, mask=None)`` and
``to_dict()``/``from_dict()``. :func:`level` applies a list and returns the provenance (a list of
plain dicts); :func:`replay` rebuilds the steps from that list and gives a bit-identical result.

Conventions: ``z`` is a 2-D float array of heights in metres, rows = slow-scan axis (y),
columns = fast-scan axis (x). ``mask`` is a boolean array of the same shape, **True on
background / reference pixels** (the ones fits and references may use); ``None`` means all
pixels. Non-finite pixels are never used in a fit and stay non-finite. Fits use coordinates
normalised to [-1, 1] and a Legendre basis, so they stay well conditioned at any order and size.
"""

from __future__ import annotations

import abc
import dataclasses
import difflib
from dataclasses import dataclass
from typing import Annotated, ClassVar

import numpy as np

from labflow.choices import RowAlignMethod, ZeroReferenceMethod
from labflow.errors import InputError
from labflow.robust import MAD_TO_SIGMA
from labflow.validate import LENGTH, POSITIVE, Range, check_fields, fill

Order = Annotated[int, Range(0, 10)]
"""Total degree of a background polynomial."""


def _usable(z: np.ndarray, mask: np.ndarray | None) -> np.ndarray:
    """Pixels a fit may use: finite, and inside ``mask`` where one is given."""
    if z.ndim != 2:
        raise InputError(f"levelling needs a 2-D height map, got shape {z.shape}")
    usable = np.isfinite(z)
    if mask is not None:
        if mask.shape != z.shape:
            raise InputError(f"levelling mask has shape {mask.shape}, heights {z.shape}; "
                             f"they must match")
        usable &= mask.astype(bool)
    return usable


def _median_of(values: np.ndarray, usable: np.ndarray, what: str) -> float:
    if not usable.any():
        raise InputError(f"{what}: no usable pixel (all masked out or non-finite); "
                         f"widen the mask")
    return float(np.median(values[usable]))


def polynomial_background(z: np.ndarray, order: int, usable: np.ndarray) -> np.ndarray:
    """Least-squares 2-D polynomial of total degree ``order`` fitted to ``z[usable]``.

    Parameters
    ----------
    z
        Heights, metres, shape (rows, columns).
    order
        Total degree n: terms P_i(v) P_j(u) with i + j <= n (Legendre P, u, v in [-1, 1]).
    usable
        Boolean array, True on pixels the fit uses.

    Returns
    -------
    numpy.ndarray
        The fitted background over the whole grid, metres.
    """
    rows, cols = z.shape
    terms = [(i, j) for i in range(order + 1) for j in range(order + 1 - i)]
    if usable.sum() < len(terms):
        raise InputError(f"polynomial of order {order} needs {len(terms)} usable pixels, "
                         f"{int(usable.sum())} are left; lower the order or widen the mask")
    vy = np.polynomial.legendre.legvander(np.linspace(-1, 1, rows), order)
    vx = np.polynomial.legendre.legvander(np.linspace(-1, 1, cols), order)
    # Normal equations accumulated separably (never the pixels × terms design matrix):
    # gram[(i,j),(k,l)] = sum_y Py_i Py_k sum_x w Px_j Px_l, rhs[(i,j)] = sum_y,x Py_i Px_j w z.
    weight = usable.astype(np.float64)
    pairs = (vx[:, :, None] * vx[:, None, :]).reshape(cols, -1)
    per_row = (weight @ pairs).reshape(rows, order + 1, order + 1)
    gram = np.einsum("yi,yk,yjl->ijkl", vy, vy, per_row)
    rhs = vy.T @ np.where(usable, z, 0.0) @ vx
    index = tuple(np.array(terms).T)
    system = gram[index[0][:, None], index[1][:, None], index[0][None, :], index[1][None, :]]
    coef = np.linalg.lstsq(system, rhs[index], rcond=None)[0]
    table = np.zeros((order + 1, order + 1))
    table[index] = coef
    return vy @ table @ vx.T


@dataclass(frozen=True)
class Step(abc.ABC):
    """Base of the levelling steps: (de)serialisation and parameter checks (by their type hints)."""

    name: ClassVar[str] = ""

    def __post_init__(self) -> None:
        check_fields(self, f"levelling step {self.name!r}")

    @abc.abstractmethod
    def apply(self, z: np.ndarray, mask: np.ndarray | None = None) -> np.ndarray:
        """Return the levelled copy of ``z`` (metres); ``mask`` True on background pixels."""

    def to_dict(self) -> dict:
        """``{"name": ..., <parameter>: <value>, ...}``, JSON-serialisable."""
        return {"name": self.name, **dataclasses.asdict(self)}

    @classmethod
    def from_dict(cls, spec: dict) -> Step:
        """Rebuild a step from :meth:`to_dict` output; refuses unknown names and keys."""
        spec = dict(spec)
        step_name = spec.pop("name", None)
        if step_name not in STEPS:
            close = difflib.get_close_matches(str(step_name), STEPS, n=1)
            hint = f"; did you mean {close[0]!r}?" if close else ""
            raise InputError(f"unknown levelling step {step_name!r}; known: "
                             f"{', '.join(STEPS)}{hint}")
        target = STEPS[step_name]
        if cls is not Step and target is not cls:
            raise InputError(f"levelling step dict names {step_name!r}, not {cls.name!r}")
        return fill(f"levelling step {step_name!r}", target, spec)


@dataclass(frozen=True)
class Polynomial(Step):
    """Subtract a least-squares 2-D polynomial background of total degree ``order``.

    Attributes
    ----------
    order
        Total degree, 0 (offset) to 10.
    """

    name: ClassVar[str] = "polynomial"
    order: Order = 2

    def apply(self, z: np.ndarray, mask: np.ndarray | None = None) -> np.ndarray:
        """Return ``z`` minus its polynomial background fitted on ``mask`` (metres)."""
        return z - polynomial_background(z, self.order, _usable(z, mask))


@dataclass(frozen=True)
class Plane(Polynomial):
    """Subtract a least-squares plane (a polynomial of order 1)."""

    name: ClassVar[str] = "plane"
    order: Annotated[int, Range(1, 1, text="1 (a plane)")] = 1


@dataclass(frozen=True)
class MaskedPolynomial(Step):
    """Fit a polynomial on the background only, excluding features found by a threshold.

    Starting from ``mask`` (or all pixels), each iteration fits the polynomial, then keeps as
    background the pixels whose residual lies within ``threshold`` of the residuals' median;
    ``threshold`` is ``k_sigma`` robust standard deviations (1.4826 × MAD) unless given in metres.

    Attributes
    ----------
    order
        Total degree of the background, 0..10.
    k_sigma
        Feature threshold in robust standard deviations of the residual (used when
        ``threshold`` is None).
    threshold
        Feature threshold, metres; None to use ``k_sigma``.
    iterations
        Number of fit–threshold rounds (1..20).
    """

    name: ClassVar[str] = "masked_polynomial"
    order: Order = 1
    k_sigma: Annotated[float, POSITIVE] = 3.0
    threshold: Annotated[float, LENGTH] | None = None
    iterations: Annotated[int, Range(1, 20)] = 3

    def background_mask(self, z: np.ndarray, mask: np.ndarray | None = None) -> np.ndarray:
        """The background pixels the last fit used (True = background)."""
        start = _usable(z, mask)
        used = start
        for _ in range(self.iterations):
            residual = z - polynomial_background(z, self.order, used)
            centre = np.median(residual[used])
            spread = np.abs(residual - centre)
            limit = self.threshold or self.k_sigma * MAD_TO_SIGMA * np.median(spread[used])
            used = start & (spread <= limit)
        return used

    def apply(self, z: np.ndarray, mask: np.ndarray | None = None) -> np.ndarray:
        """Return ``z`` minus the polynomial fitted on the thresholded background (metres)."""
        return z - polynomial_background(z, self.order, self.background_mask(z, mask))


@dataclass(frozen=True)
class RowAlign(Step):
    """Remove a constant offset per scan line (row).

    Attributes
    ----------
    method
        ``"median"``: subtract each row's median (of background pixels); robust when features
        cover less than half of every row. ``"median_of_differences"``: the offset between
        neighbouring rows is the median of their pixel-wise difference, accumulated from the
        first row; robust while fewer than half of the pixels change between neighbouring rows
        (features continuing across rows, however wide, except along an edge wider than half a
        row). Its per-row error (≈ 1.25·√2·σ/√columns for noise σ) accumulates as a random walk;
        a later polynomial fit removes most of it, a masked ``"median"`` pass the rest.
    """

    name: ClassVar[str] = "row_align"
    method: RowAlignMethod = "median_of_differences"

    def apply(self, z: np.ndarray, mask: np.ndarray | None = None) -> np.ndarray:
        """Return ``z`` with row offsets removed (metres); rows without usable pixels keep 0."""
        usable = _usable(z, mask)
        masked = np.where(usable, z, np.nan)
        if self.method == "median":
            offsets = _nanmedian_rows(masked)
        else:
            steps = _nanmedian_rows(masked[1:] - masked[:-1])
            offsets = np.concatenate([[0.0], np.cumsum(steps)])
        return z - offsets[:, None]


def _nanmedian_rows(values: np.ndarray) -> np.ndarray:
    """Median of each row over finite values; 0 for a row with none."""
    finite = np.isfinite(values)
    out = np.zeros(values.shape[0])
    for i in np.nonzero(finite.any(axis=1))[0]:
        out[i] = np.median(values[i, finite[i]])
    return out


@dataclass(frozen=True)
class ScarRemoval(Step):
    """Replace scars: pixels that jump away from both vertical neighbours, in the same sense.

    A pixel is a scar when its differences to the rows above and below have the same sign and
    both exceed ``k_sigma`` robust standard deviations of the vertical differences; it is
    replaced by the mean of those two neighbours. First and last rows are left as they are.

    Attributes
    ----------
    k_sigma
        Detection threshold in robust standard deviations (1.4826 × MAD) of row-to-row steps.
    """

    name: ClassVar[str] = "scar_removal"
    k_sigma: Annotated[float, POSITIVE] = 5.0

    def apply(self, z: np.ndarray, mask: np.ndarray | None = None) -> np.ndarray:
        """Return ``z`` with scar pixels replaced (metres); ``mask`` is not used."""
        _usable(z, mask)
        steps = np.diff(z, axis=0)
        finite = np.isfinite(steps)
        if z.shape[0] < 3 or not finite.any():
            return z.copy()
        limit = self.k_sigma * MAD_TO_SIGMA * np.median(np.abs(steps[finite]))
        up, down = z[1:-1] - z[:-2], z[1:-1] - z[2:]
        scar = (np.sign(up) == np.sign(down)) & (np.minimum(abs(up), abs(down)) > limit)
        out = z.copy()
        out[1:-1][scar] = 0.5 * (z[:-2] + z[2:])[scar]
        return out


@dataclass(frozen=True)
class ZeroReference(Step):
    """Shift heights so the reference is zero.

    Attributes
    ----------
    method
        ``"median"``: the median of the ``mask`` region (all pixels without a mask) becomes 0;
        ``"minimum"``: the lowest usable pixel becomes 0.
    """

    name: ClassVar[str] = "zero_reference"
    method: ZeroReferenceMethod = "median"

    def apply(self, z: np.ndarray, mask: np.ndarray | None = None) -> np.ndarray:
        """Return ``z`` minus the reference height (metres)."""
        usable = _usable(z, mask)
        if self.method == "minimum":
            _median_of(z, usable, "zero reference")
            return z - float(np.min(z[usable]))
        return z - _median_of(z, usable, "zero reference")


STEPS: dict[str, type[Step]] = {cls.name: cls for cls in
                                (Plane, Polynomial, MaskedPolynomial, RowAlign, ScarRemoval,
                                 ZeroReference)}


def level(z: np.ndarray, steps: list[Step],
          mask: np.ndarray | None = None) -> tuple[np.ndarray, list[dict]]:
    """Apply levelling steps in order.

    Parameters
    ----------
    z
        Heights, metres, shape (rows, columns).
    steps
        The steps, applied first to last.
    mask
        Boolean array, True on background/reference pixels, passed to every step; None = all.

    Returns
    -------
    tuple of (numpy.ndarray, list of dict)
        The levelled heights (float64, metres) and the provenance: one ``to_dict()`` per step.
    """
    out = np.asarray(z, dtype=np.float64)
    for step in steps:
        out = step.apply(out, mask)
    return out, [step.to_dict() for step in steps]


def replay(z: np.ndarray, provenance: list[dict],
           mask: np.ndarray | None = None) -> np.ndarray:
    """Re-run a stored provenance list on ``z``; bit-identical to the original :func:`level`."""
    return level(z, [Step.from_dict(spec) for spec in provenance], mask)[0]
