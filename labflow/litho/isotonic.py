"""Weighted isotonic (monotone non-decreasing) regression by pool-adjacent-violators."""

from __future__ import annotations

import numpy as np


def pool_adjacent_violators(y: np.ndarray, w: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Least-squares fit of a non-decreasing sequence to ``y`` with weights ``w``.

    Neighbouring values that violate the order are pooled into blocks whose value is their
    weighted mean. Blocks of equal value are pooled too, so block values strictly increase.

    Parameters
    ----------
    y : numpy.ndarray
        (n,) values, already ordered by their abscissa (any unit).
    w : numpy.ndarray, optional
        (n,) positive weights (e.g. 1/σ² or counts); all ones if omitted.

    Returns
    -------
    fit : numpy.ndarray
        (n,) the fitted non-decreasing values.
    starts : numpy.ndarray
        Index of the first element of each block; block ``k`` is ``starts[k]:starts[k+1]``.
    """
    y = np.asarray(y, float)
    w = np.ones_like(y) if w is None else np.asarray(w, float)
    values: list[float] = []
    weights: list[float] = []
    starts: list[int] = []
    for i, (yi, wi) in enumerate(zip(y, w)):
        values.append(yi)
        weights.append(wi)
        starts.append(i)
        while len(values) > 1 and values[-2] >= values[-1]:
            wsum = weights[-2] + weights[-1]
            values[-2] = (weights[-2] * values[-2] + weights[-1] * values[-1]) / wsum
            weights[-2] = wsum
            del values[-1], weights[-1], starts[-1]
    sizes = np.diff(np.append(starts, len(y)))
    return np.repeat(values, sizes), np.asarray(starts)
