"""The depth a layout's gray levels write into the resist: linear levels, or a measured contrast curve."""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from labflow.errors import InputError

if TYPE_CHECKING:
    from labflow.litho.contrast_curve import ContrastCurve


def written_depth(gray: np.ndarray, level_height_m: float | None = None,
                  curve: ContrastCurve | None = None) -> np.ndarray:
    """Depth (metres, float64) written by each gray level.

    Parameters
    ----------
    gray : numpy.ndarray
        Gray levels (integers 0..L-1), any shape, e.g. one tile of a layout.
    level_height_m : float, optional
        Depth per level of a linear layout, metres: depth = gray × level_height_m.
    curve : ContrastCurve, optional
        The measured contrast curve the layout was made through (used when ``level_height_m`` is
        not given). Check the levels first with :meth:`ContrastCurve.require_in_range`: outside the
        calibrated range the curve clips.

    Raises
    ------
    InputError
        If neither is given.
    """
    if level_height_m:
        return np.asarray(gray).astype(np.float64) * level_height_m
    if curve is None:
        raise InputError("the depth a layout writes needs its level height or its contrast curve; "
                         "got neither")
    return np.asarray(curve.forward(gray), np.float64)
