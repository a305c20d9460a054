"""The contrast curve of a grayscale writer: gray level → developed resist depth, and its inverse.

A step-wedge measurement (:mod:`labflow.litho.step_wedge`) gives one robust depth per patch; the
curve is an isotonic (pool-adjacent-violators) fit of those points, joined by a monotone PCHIP
interpolant, flat at 0 in the dead zone and flat at the maximum depth once saturated. Depth is
positive where resist was removed, in metres.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass
from functools import cached_property
from typing import Any

import numpy as np
from scipy.interpolate import PchipInterpolator
from scipy.ndimage import maximum_filter
from scipy.optimize import isotonic_regression
from scipy.special import gammaincinv

from labflow.errors import InputError
from labflow.litho.step_wedge import StepWedge
from labflow.robust import robust_sigma

MEDIAN_EFFICIENCY = 1.2533  # standard error of a median / that of a mean, normal data
MAD_RELATIVE_ERROR = 1.167  # √n × relative standard error of a MAD σ, normal data (efficiency 0.367)
SCATTER_MIN_LEVELS = 9  # the cubic scatter estimate then has at least 5 residuals
NOISE_FLOOR_M = 1e-12  # 1 pm: below any AFM's height resolution, far above float64 rounding of µm


@dataclass(frozen=True, eq=False)
class PatchDepths:
    """Robust depth of each step-wedge patch.

    Attributes
    ----------
    gray : numpy.ndarray
        Gray level of each patch.
    depth : numpy.ndarray
        Median depth of the eroded patch interior minus the reference median, metres.
    sigma : numpy.ndarray
        MAD-based pixel spread inside each patch, metres.
    count : numpy.ndarray
        Finite pixels used per patch.
    reference : float
        Median of the unexposed reference region, metres (already subtracted).
    reference_sigma : float
        MAD-based pixel spread of the reference region, metres.
    reference_count : int
        Finite reference pixels.
    """

    gray: np.ndarray
    depth: np.ndarray
    sigma: np.ndarray
    count: np.ndarray
    reference: float
    reference_sigma: float = 0.0
    reference_count: int = 1

    @property
    def standard_error(self) -> np.ndarray:
        """Standard error of each patch median, metres."""
        return MEDIAN_EFFICIENCY * self.sigma / np.sqrt(self.count)

    @property
    def reference_standard_error(self) -> float:
        """Standard error of the reference median, metres: that of the measured gray-0 point."""
        return MEDIAN_EFFICIENCY * self.reference_sigma / math.sqrt(self.reference_count)



def isotonic_blocks(y: np.ndarray, w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Weighted least-squares non-decreasing fit of ``y`` and the starts of its constant blocks.

    Parameters
    ----------
    y : numpy.ndarray
        (n,) values ordered by their abscissa (any unit).
    w : numpy.ndarray
        (n,) positive weights (e.g. 1/σ²).

    Returns
    -------
    fit : numpy.ndarray
        (n,) the fit (pool-adjacent-violators, :func:`scipy.optimize.isotonic_regression`).
    starts : numpy.ndarray
        Index of the first element of each block of equal fitted value; block values strictly
        increase, block ``k`` is ``starts[k]:starts[k+1]``.
    """
    fit = isotonic_regression(np.asarray(y, float), weights=np.asarray(w, float)).x
    return fit, np.flatnonzero(np.r_[True, np.diff(fit) > 0])

def _median_mad(values: np.ndarray) -> tuple[float, float]:
    median = float(np.median(values))
    return median, robust_sigma(values, median)


def measure_patches(depth_map: np.ndarray, wedge: StepWedge, erode: int | None = None) -> PatchDepths:
    """Robust per-patch depth of a depth map registered to a step-wedge layout.

    Parameters
    ----------
    depth_map : numpy.ndarray
        (H, W) depth in metres (positive = removed), pixel-aligned with ``wedge.image``; NaN marks
        missing pixels.
    wedge : StepWedge
        The layout that was written.
    erode : int, optional
        Pixels dropped at each patch edge and kept clear around every exposed pixel for the
        reference region; default 1/8 of the smallest patch side.

    Returns
    -------
    PatchDepths
    """
    if depth_map.shape != wedge.image.shape:
        raise InputError(
            f"depth map shape {depth_map.shape} does not match step-wedge layout {wedge.image.shape}; "
            "register the measurement to the layout first"
        )
    sides = [min(y1 - y0, x1 - x0) for y0, y1, x0, x1 in (p.bbox for p in wedge.patches)]
    erode = max(1, min(sides) // 8) if erode is None else erode
    if not 0 <= 2 * erode < min(sides):
        raise InputError(
            f"erode={erode} px leaves no interior in a {min(sides)} px patch; "
            f"use 0 <= erode < {min(sides) / 2}"
        )
    finite = np.isfinite(depth_map)
    reference = ~maximum_filter(wedge.image > 0, size=2 * erode + 1) & finite
    if not reference.any():
        raise InputError("step wedge has no finite unexposed reference pixels; widen the margin or gap")
    ref_median, ref_sigma = _median_mad(depth_map[reference])
    rows = []
    for p in wedge.patches:
        y0, y1, x0, x1 = p.bbox
        inner = depth_map[y0 + erode : y1 - erode, x0 + erode : x1 - erode]
        values = inner[np.isfinite(inner)]
        median, spread = _median_mad(values) if values.size else (np.nan, np.nan)
        rows.append((p.gray, median - ref_median, spread, values.size))
    gray, depth, sigma, count = (np.array(c) for c in zip(*rows))
    return PatchDepths(gray, depth, sigma, count, ref_median, ref_sigma, int(reference.sum()))


def local_noise(gray: np.ndarray, depth: np.ndarray, half: int = 1) -> float:
    """Noise σ of densely sampled points on a smooth curve, from a local polynomial predictor.

    Each interior point is predicted by the polynomial through its ``half`` neighbours on each
    side (linear for ``half`` = 1, cubic for 2). On a smooth curve that prediction is exact up to
    a derivative term (≈ f''·Δg²/8 for the line, ∝ f''''·Δg⁴ for the cubic), so the residual is
    noise with variance σ²·(1 + Σ wⱼ²), wⱼ the interpolation weights. The MAD of the scaled
    residuals, taken about their median (which absorbs a slowly varying bias), gives σ robustly
    against the few outliers that make a measured curve non-monotonic and against the knees of a
    dead zone or a saturation. The cubic needs more points, but stays unbiased where the curve
    bends by more than the noise over a few levels.

    Parameters
    ----------
    gray : numpy.ndarray
        (n,) strictly increasing gray levels, n >= 2·half + 1.
    depth : numpy.ndarray
        (n,) depths, metres.
    half : int
        Neighbours on each side used for the prediction.

    Returns
    -------
    float
        Estimated per-point noise σ, metres.
    """
    offsets = [o for o in range(-half, half + 1) if o]
    at = np.arange(half, len(gray) - half)
    nodes = np.stack([gray[at + o] for o in offsets])
    weights = np.ones_like(nodes)
    for j in range(len(offsets)):  # Lagrange basis polynomials of the neighbours, at gray[at]
        for k in range(len(offsets)):
            if j != k:
                weights[j] *= (gray[at] - nodes[k]) / (nodes[j] - nodes[k])
    residual = depth[at] - sum(w * depth[at + o] for w, o in zip(weights, offsets))
    return _median_mad(residual / np.sqrt(1 + (weights**2).sum(0)))[1]


def plateau_start(
    depth: np.ndarray, sigma: np.ndarray, k: float = 3.0, *, lowest: int = 0
) -> int | None:
    """Start of the saturated plateau: the longest run of top points that agree with one depth.

    A run ``depth[j:]`` of two or more points agrees with one depth when its χ² about its
    weighted mean m, Σ (dᵢ − m)²/σᵢ², is within the χ²(n − j − 1) quantile that a normal deviate
    passes beyond ``k`` σ with, two-sided erfc(k/√2) (0.27 % for k = 3). For the top two points
    this is |d₁ − d₂| ≤ k·√(σ₁² + σ₂²). The run grows down from the top two points and stops at
    the first run that disagrees: a curve whose top still rises by more than the noise has no
    plateau, however flat the levels below it are.

    Parameters
    ----------
    depth : numpy.ndarray
        (n,) depths in increasing gray order, metres.
    sigma : numpy.ndarray
        (n,) standard error of each depth, metres, > 0.
    k : float
        Threshold, in σ of a normal deviate.
    lowest : int
        Lowest index the run may reach (the first level above the dead zone).

    Returns
    -------
    int or None
        Index of the first plateau point; None where the top two points already disagree, or
        fewer than two points lie at or above ``lowest``.
    """
    if len(depth) - max(lowest, 0) < 2:
        return None
    x = np.asarray(depth, float)[::-1]
    x = x - x[0]  # about the top point, so that the sums below do not cancel
    w = np.asarray(sigma, float)[::-1] ** -2.0
    total, first, second = (np.cumsum(v) for v in (w, w * x, w * x * x))
    chi2 = np.maximum(second - first**2 / total, 0.0)[1:]  # chi2[i]: the top i + 2 points
    dof = np.arange(1, len(chi2) + 1)
    limit = 2 * gammaincinv(dof / 2, 1 - math.erfc(k / math.sqrt(2)))  # χ²(dof) quantile
    agree = (chi2 <= limit)[: len(x) - 1 - max(lowest, 0)]  # runs reaching no lower than `lowest`
    runs = len(agree) if agree.all() else int(np.argmin(agree))  # leading agreeing runs
    return len(x) - 1 - runs if runs else None


@dataclass(frozen=True, eq=False)
class ContrastCurve:
    """A monotone gray → depth calibration; falsy when the fit failed (see ``message``).

    Attributes
    ----------
    gray, depth : numpy.ndarray
        The fitted points: gray level and depth (metres, positive = removed).
    sigma : numpy.ndarray or None
        Per-point standard error used for the 1/σ² weights (any patch-to-patch scatter
        included), metres; None for equal weights.
    noise : float
        Typical per-point noise σ, metres (median of ``sigma``, or :func:`local_noise`).
    knots_gray, knots_depth : numpy.ndarray
        Knots of the monotone PCHIP interpolant (gray level, metres).
    dead_zone : float or None
        Gray level (> 0) at and below which the depth is 0; None if the lowest written level
        (gray > 0) already removes resist.
    saturation : float or None
        Gray level at and above which the depth stays at its maximum; None if never saturated.
    n_levels : int
        Number of gray levels L of the writer.
    ok : bool
        Whether the fit gives an invertible curve.
    message : str
        One line on the fit or on why it failed.
    """

    gray: np.ndarray
    depth: np.ndarray
    sigma: np.ndarray | None
    noise: float
    knots_gray: np.ndarray
    knots_depth: np.ndarray
    dead_zone: float | None
    saturation: float | None
    n_levels: int
    ok: bool
    message: str

    def __bool__(self) -> bool:
        return self.ok

    @property
    def n_points(self) -> int:
        """Number of measured points in the fit."""
        return len(self.gray)

    @property
    def max_depth(self) -> float:
        """Largest depth the curve reaches, metres."""
        return float(self.knots_depth[-1])

    @cached_property
    def _interpolant(self) -> PchipInterpolator:
        return PchipInterpolator(self.knots_gray, self.knots_depth)

    def forward(self, gray: np.ndarray | float) -> np.ndarray:
        """Depth written by gray level(s), metres; levels outside the knots are clipped to them."""
        g = np.clip(np.asarray(gray, float), self.knots_gray[0], self.knots_gray[-1])
        return self._interpolant(g) if len(self.knots_gray) > 1 else np.full(g.shape, self.max_depth)

    @property
    def gray_range(self) -> tuple[float, float]:
        """Lowest and highest measured gray level: the range :meth:`forward` is calibrated over."""
        return float(self.gray.min()), float(self.gray.max())

    def require_in_range(self, gray: np.ndarray | float | Iterable[np.ndarray], where: str) -> None:
        """Refuse gray levels that :meth:`forward` would map outside the calibrated range.

        :meth:`forward` clips a level below the lowest or above the highest measured level to
        that level's depth: an extrapolation the lab never measured. Call this before mapping a
        layout's gray levels to depth; levels inside the range, both ends included, pass.

        Parameters
        ----------
        gray : array_like or iterable of array_like
            Gray levels about to go through :meth:`forward` (e.g. a layout's gray map), whole or
            as the blocks of a layout read tile by tile (the message counts over all of them).
        where : str
            What is mapped through which curve, for the message (e.g. ``"layout:lens@1 through
            calibration:contrast-wedge@1"``).

        Raises
        ------
        InputError
            One line: how many pixels lie outside, the gray range found, the calibrated range,
            ``where``, and what to do.
        """
        lo, hi = self.gray_range
        blocks = [gray] if isinstance(gray, (np.ndarray, float, int, np.number)) else gray
        size = outside = n_finite = 0
        g_min, g_max = math.inf, -math.inf
        for block in blocks:
            g = np.asarray(block)
            size += g.size
            finite = g[np.isfinite(g)] if g.dtype.kind in "fc" else g
            n_finite += finite.size
            if finite.size:
                g_min, g_max = min(g_min, float(finite.min())), max(g_max, float(finite.max()))
            if g.size and not (g.min() >= lo and g.max() <= hi):  # NaN fails both comparisons
                outside += int(np.count_nonzero(~((g >= lo) & (g <= hi))))
        if not outside:
            return
        found = f"{g_min:g}..{g_max:g}" if n_finite else "no finite level"
        nan = f" and {size - n_finite} NaN" if n_finite < size else ""
        raise InputError(
            f"{where}: {outside} of {size} pixels have gray levels outside the calibrated range "
            f"{lo:g}..{hi:g} (found {found}{nan}), so the depth they write would be extrapolated; "
            f"re-make the layout through this curve, or calibrate over a wider gray range"
        )

    @property
    def residuals(self) -> np.ndarray:
        """Measured minus fitted depth at each point, metres."""
        return self.depth - self.forward(self.gray)

    @cached_property
    def invertible_levels(self) -> np.ndarray:
        """Integer levels inside the calibrated range, each deeper than the one before.

        The first of these is the lowest calibrated level; a level whose depth equals that of a
        lower level (dead zone, saturation) is left out, so ``inverse(forward(g)) == g`` for each.
        """
        levels = np.arange(int(np.ceil(self.gray.min())), int(np.floor(self.gray.max())) + 1)
        depth = self.forward(levels)
        return levels[np.r_[True, depth[1:] > np.maximum.accumulate(depth)[:-1]]]

    def inverse(self, depth: np.ndarray | float) -> tuple[np.ndarray, np.ndarray]:
        """The integer gray level nearest to each requested depth, and the depth error it leaves.

        Parameters
        ----------
        depth : array_like
            Requested depth, metres; values outside the calibrated range are clipped to it.

        Returns
        -------
        levels : numpy.ndarray
            int64 gray levels, same shape as ``depth``.
        error : numpy.ndarray
            Written minus requested depth at each element, metres (quantisation plus clipping).
        """
        if not self.ok:
            raise InputError(f"contrast curve cannot be inverted: {self.message}")
        levels = self.invertible_levels
        table = self.forward(levels)
        d = np.asarray(depth, float)
        upper = np.clip(np.searchsorted(table, d), 1, len(table) - 1)
        nearer_lower = np.abs(d - table[upper - 1]) <= np.abs(table[upper] - d)
        index = np.where(nearer_lower, upper - 1, upper)
        return levels[index].astype(np.int64), table[index] - d

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON-ready fields (SI units) that :meth:`from_dict` turns back into this curve."""
        arrays = ("gray", "depth", "knots_gray", "knots_depth")
        out: dict[str, Any] = {name: getattr(self, name).tolist() for name in arrays}
        out |= {
            "sigma": None if self.sigma is None else self.sigma.tolist(),
            "noise": self.noise,
            "dead_zone": self.dead_zone,
            "saturation": self.saturation,
            "n_levels": self.n_levels,
            "ok": self.ok,
            "message": self.message,
            "units": {"depth": "m", "gray": "level"},
        }
        return out

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> ContrastCurve:
        """Rebuild a curve stored with :meth:`to_dict`."""
        def array(key: str) -> np.ndarray:
            return np.asarray(data[key], float)

        return cls(gray=array("gray"), depth=array("depth"),
                   sigma=None if data["sigma"] is None else array("sigma"), noise=data["noise"],
                   knots_gray=array("knots_gray"), knots_depth=array("knots_depth"),
                   dead_zone=data["dead_zone"], saturation=data["saturation"], n_levels=data["n_levels"],
                   ok=data["ok"], message=data["message"])


def fit_contrast_curve(
    gray: np.ndarray,
    depth: np.ndarray,
    sigma: np.ndarray | None = None,
    *,
    n_levels: int = 1024,
    min_points: int = 5,
    k: float = 3.0,
    reference: float | None = None,
) -> ContrastCurve:
    """Fit a monotone, invertible contrast curve to measured (gray, depth) points.

    Parameters
    ----------
    gray : numpy.ndarray
        (n,) gray levels.
    depth : numpy.ndarray
        (n,) depth removed, metres (positive = removed); NaN points are dropped.
    sigma : numpy.ndarray, optional
        (n,) standard error of each depth, metres; weights are 1/σ² (equal weights if omitted).
        Where the levels scatter about a smooth curve by more than these errors say, the excess
        variance is added to every point: patch-to-patch variation (dose drift, development
        non-uniformity) that the pixel noise inside each patch cannot show. The scatter is the
        cubic :func:`local_noise` of the level means; it counts as excess when it exceeds their
        median standard error by ``k`` of its own relative errors (1.167/√m for the MAD of m
        residuals, normal data), with at least :data:`SCATTER_MIN_LEVELS` levels.
    n_levels : int
        Number of gray levels L of the writer.
    min_points : int
        Fewest distinct gray levels accepted (the reference point not counted).
    k : float
        Detection threshold in noise σ. Levels whose monotone fit lies within ``k`` σ of 0 form
        the dead zone; the longest run of top levels above it (two or more) whose depths agree
        with one value at that significance forms the saturated plateau
        (:func:`plateau_start`). σ is the noise estimate, at least :data:`NOISE_FLOOR_M`, so
        exact (noise-free) synthetic data is detected too.
    reference : float, optional
        Standard error (metres) of the unexposed reference that the depths are measured from. The
        reference region is where the writer wrote gray 0 (a step wedge's margin and gaps), so it
        is the measured point (gray 0, depth 0) and is added as one, unless a point has gray 0.

    Returns
    -------
    ContrastCurve
        Falsy, with a message, when no gray range rises above the noise.

    Notes
    -----
    The plateau is found on the level means, not on the blocks of the isotonic fit: on a flat
    top with independent noise, pool-adjacent-violators merges the m plateau levels into a single
    block with probability 1/m (always, for exact data), so counting blocks misses saturation
    exactly when the data are cleanest. The plateau then enters the isotonic fit as one pooled
    point, so it stays one flat block at its weighted mean depth.
    """
    g, d = np.asarray(gray, float), np.asarray(depth, float)
    s = None if sigma is None else np.asarray(sigma, float)
    if g.ndim != 1 or d.shape != g.shape or (s is not None and s.shape != g.shape):
        raise InputError(
            f"contrast curve fit needs 1-D gray, depth (and sigma) of one length; got shapes {g.shape}, "
            f"{d.shape}{'' if s is None else f', {s.shape}'}"
        )
    keep = np.isfinite(d) & (True if s is None else np.isfinite(s))
    g, d = g[keep], d[keep]
    s = None if s is None else np.maximum(s[keep], 1e-15)
    unique, inverse = np.unique(g, return_inverse=True)
    if min_points < 3:
        raise InputError(f"min_points must be >= 3 (the noise estimate needs neighbours); got {min_points}")
    if len(unique) < min_points:
        raise InputError(
            f"contrast curve fit needs at least {min_points} distinct gray levels with a finite depth; "
            f"got {len(unique)}; measure more step-wedge patches"
        )
    if reference is not None and not np.any(g == 0):
        g, d = np.r_[0.0, g], np.r_[0.0, d]
        s = None if s is None else np.r_[max(reference, 1e-15), s]
        unique, inverse = np.unique(g, return_inverse=True)
    if unique.min() < 0 or unique.max() > n_levels - 1:
        raise InputError(f"gray levels span {unique.min()}..{unique.max()}, outside 0..{n_levels - 1}")
    w = np.ones_like(d) if s is None else s**-2.0
    weight = np.bincount(inverse, w)
    mean = np.bincount(inverse, w * d) / weight
    if s is not None and len(unique) >= SCATTER_MIN_LEVELS:  # scatter the errors do not cover
        scatter, stated = local_noise(unique, mean, half=2), float(np.median(weight**-0.5))
        if scatter > stated * (1 + k * MAD_RELATIVE_ERROR / math.sqrt(len(unique) - 4)):
            s = np.sqrt(s**2 + scatter**2 - stated**2)
            w = s**-2.0
            weight = np.bincount(inverse, w)
            mean = np.bincount(inverse, w * d) / weight
    noise = local_noise(unique, mean) if s is None else float(np.median(s))
    tol = k * max(noise, NOISE_FLOOR_M)
    # σ of each level's mean: local_noise already measures level means; sigma gives 1/√Σσ⁻².
    level_sigma = np.maximum(np.full(len(unique), noise) if s is None else weight**-0.5, NOISE_FLOOR_M)
    fit, starts = isotonic_blocks(mean, weight)
    top = plateau_start(mean, level_sigma, k, lowest=int(np.sum(fit <= tol)))  # fit rises: dead lead
    if top is not None:  # the plateau enters the fit as one point; block starts still index levels
        pooled = np.average(mean[top:], weights=weight[top:])
        fit, starts = isotonic_blocks(np.append(mean[:top], pooled),
                                              np.append(weight[:top], weight[top:].sum()))
    stops = np.append(starts[1:], len(unique))
    value = fit[starts]
    block_weight = np.add.reduceat(weight, starts)
    centre = np.add.reduceat(weight * unique, starts) / block_weight
    n_dead = int(np.sum(value <= tol))  # value increases, so these lead
    n_sat = int(top is not None and len(value) > n_dead)  # the last block holds the plateau
    knots = [(unique[stops[n_dead - 1] - 1], 0.0)] if n_dead else []
    live = slice(n_dead, len(value) - n_sat)
    knots += list(zip(centre[live], value[live]))
    if n_sat:
        knots.append((unique[starts[-1]], value[-1]))
    knots_gray, knots_depth = (
        (np.array(c, float) for c in zip(*knots)) if knots else (np.zeros(1), np.zeros(1))
    )
    ok = len(knots) >= 2
    message = (
        f"monotone fit of {len(unique)} gray levels through {len(knots)} knots; "
        f"noise σ = {noise * 1e9:.2f} nm; depth {knots_depth[0] * 1e6:.4f}..{knots_depth[-1] * 1e6:.4f} µm"
        if ok
        else f"depth does not rise by more than {k}σ = {tol * 1e9:.2f} nm anywhere in gray "
        f"{unique.min():g}..{unique.max():g} (depth {d.min() * 1e6:.4f}..{d.max() * 1e6:.4f} µm); "
        "check the sign (depth > 0 where resist is removed) and the dose range"
    )
    return ContrastCurve(
        gray=g,
        depth=d,
        sigma=s,
        noise=noise,
        knots_gray=knots_gray,
        knots_depth=knots_depth,
        dead_zone=float(knots_gray[0]) if n_dead and knots_gray[0] > 0 else None,  # gray 0 writes nothing
        saturation=float(knots_gray[-1]) if n_sat and ok else None,
        n_levels=n_levels,
        ok=ok,
        message=message,
    )


def calibrate(
    depth_map: np.ndarray, wedge: StepWedge, *, erode: int | None = None, **fit: Any
) -> ContrastCurve:
    """Measure a registered step-wedge depth map and fit its contrast curve.

    Parameters
    ----------
    depth_map : numpy.ndarray
        (H, W) depth in metres (positive = removed), aligned with ``wedge.image``.
    wedge : StepWedge
        The written layout.
    erode : int, optional
        See :func:`measure_patches`.
    **fit
        Passed to :func:`fit_contrast_curve` (``min_points``, ``k``).

    Returns
    -------
    ContrastCurve
        Weighted by the patch medians' standard errors (plus any patch-to-patch scatter); the
        unexposed reference is the measured point of gray 0 (see ``reference`` in :func:`fit_contrast_curve`).
    """
    patches = measure_patches(depth_map, wedge, erode)
    return fit_contrast_curve(patches.gray, patches.depth, patches.standard_error, n_levels=wedge.n_levels,
                              reference=patches.reference_standard_error, **fit)
