"""A lens's zones against the design pitch, checked from four numbers (no torch): the early refusal."""

from __future__ import annotations

import math
from collections.abc import Sequence

from labflow.errors import InputError


def refuse_aliasing_zones(design_pitch_m: float, focal_length_m: float, aperture_m: float,
                          wavelengths_m: Sequence[float]) -> None:
    """Refuse a lens whose zones plainly alias at the design pitch, before torch is imported.

    At the rim of a lens of aperture D and focal length f the phase −π r² / (λ f) steps by
    π d (2 r − d) / (λ f) between pixels of pitch d at r − d and r; on the design grid of the aperture
    (``ceil(D / d)`` pixels a side) the row through the centre has such a pair inside the aperture
    with r >= D/2 − 3 d/2, so the step is at least π d (D − 4 d) / (λ f). Where that is over π
    at the shortest wavelength, the exact check on the design grid
    (:func:`labflow.design.imaging.check_lens_sampling`) refuses the lens too; a lens nearer the
    limit is left to that check.

    Parameters
    ----------
    design_pitch_m, focal_length_m, aperture_m : float
        The design pitch d, the focal length f and the aperture D, metres.
    wavelengths_m : sequence of float
        The design's wavelengths, metres; the shortest aliases first.

    Raises
    ------
    InputError
        Naming the largest aperture (λ f / d) and the shortest focal length (D d / λ) that would work.
    """
    d, f, aperture = design_pitch_m, focal_length_m, aperture_m
    lam = min(wavelengths_m, default=0.0)
    if not (d > 0 and f > 0 and aperture > 0 and lam > 0) or d * (aperture - 4 * d) <= lam * f:
        return
    raise InputError(
        f"the zones of a lens of f = {f * 1e3:.4g} mm and D = {aperture * 1e3:.4g} mm alias at the "
        f"{d * 1e6:.4g} µm design pitch at {lam * 1e9:.4g} nm (the phase steps by about "
        f"{math.pi * aperture * d / (lam * f):.4g} rad between pixels at the rim; the limit is pi); at this "
        f"pitch use an aperture D <= {lam * f / d * 1e3:.4g} mm or a focal length "
        f"f >= {aperture * d / lam * 1e3:.4g} mm")
