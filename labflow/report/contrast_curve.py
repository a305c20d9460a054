"""The contrast-curve figure: measured step-wedge patch depths (± pixel σ) and the fitted curve."""

from __future__ import annotations

import numpy as np

from labflow.litho.contrast_curve import ContrastCurve, PatchDepths
from labflow.report.figures import figure_rgb, pyplot

CURVE_COLOUR = "#1e5adc"  # RGB (30, 90, 220)
PATCH_COLOUR = "#d22828"  # RGB (210, 40, 40)


def curve_figure(curve: ContrastCurve, patches: PatchDepths, size_in: tuple[float, float] = (9.0, 6.0)):
    """Gray level (x) against depth in µm (y): each measured patch with a ± σ bar, the fit as a line.

    Parameters
    ----------
    curve : ContrastCurve
        The fit; drawn at every level 0..L-1.
    patches : PatchDepths
        The measured patches; the bars are ± the pixel spread σ inside each patch (patches without
        a depth are left out).
    size_in : (float, float)
        Figure (width, height), inches.

    Returns
    -------
    matplotlib.figure.Figure
    """
    plt = pyplot()
    fig, ax = plt.subplots(figsize=size_in, layout="constrained")
    levels = np.arange(curve.n_levels)
    ok = patches.measured
    ax.errorbar(patches.gray[ok], patches.depth[ok] * 1e6, yerr=patches.sigma[ok] * 1e6, fmt="o", mfc="none",
                color=PATCH_COLOUR, capsize=3, label="measured patch (bar: ± pixel σ)")
    ax.plot(levels, curve.forward(levels) * 1e6, "-", color=CURVE_COLOUR, lw=2, label="monotone PCHIP fit")
    ax.set_xlim(0, curve.n_levels - 1)
    ax.set_xlabel("gray level")
    ax.set_ylabel("depth (µm)")
    ax.set_title(f"contrast curve: {int(ok.sum())} patches, point σ {curve.noise * 1e9:.2f} nm, "
                 f"rms residual {curve.rms_residual * 1e9:.2f} nm")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="upper left")
    return fig


def curve_image(curve: ContrastCurve, patches: PatchDepths, dpi: float = 100) -> np.ndarray:
    """:func:`curve_figure` as an ``(600, 900, 3)`` uint8 RGB image (at the default size and dpi)."""
    return figure_rgb(curve_figure(curve, patches), dpi)
