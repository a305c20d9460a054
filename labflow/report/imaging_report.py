"""The broadband imaging design report: the designs side by side, per channel (supplement C.2, Fig. S4).

For each design (the Fresnel baseline, the conventional nearest-upsample design, the fabrication-aware
one) and each spectral channel: the PSF on the sensor's pixels, its MTF, its peak and encircled energy,
and B.3's chromatic consistency terms. matplotlib is imported here only, when a report is made.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from labflow.report.figures import Quantity, add_colour_bar, shared_norm, show_field
from labflow.report.html import FIGURE_PX, Report
from labflow.report.psf_report import _fmt, _pyplot, metric_cell
from labflow.report.quantities import setting_text

LARGEST_PEAK = Quantity("power per pixel", "largest peak = 1")


def _colours(count: int) -> list:
    import matplotlib

    cmap = matplotlib.colormaps["turbo"]
    return [cmap(0.1 + 0.8 * i / max(count - 1, 1)) for i in range(count)]


def _row_size(panels: int) -> tuple[float, float]:
    """(width, height) in inches of a row of ``panels`` plots, 4.2 inches each at most, within the page."""
    return min(4.2 * panels, FIGURE_PX / 100), 3.6


def _channel_cell(channel: Mapping[str, Any], key: str) -> str:
    """One channel's metric for the table, or why it has none (no light in the window, an MTF above 0.5
    to the last frequency)."""
    if key == "mtf50_cy_per_mm" and not channel["window_energy"] > 0:
        return "n/a: no light in the window"
    return metric_cell(key, channel[key])


def psf_figure(psfs: Mapping[str, np.ndarray], names: Sequence[str], pitch: float):
    """PSF of every design (rows) and channel (columns) on the sensor's pixels, √ of one shared scale,
    with scale bars and one colour bar."""
    plt = _pyplot()
    rows, cols = len(psfs), len(names)
    side = min(2.6, (FIGURE_PX / 100 - 1.0) / cols)  # inches a panel, the figure within the page
    fig, axes = plt.subplots(rows, cols, figsize=(side * cols + 1.0, 0.96 * side * rows + 0.4),
                             squeeze=False, layout="constrained")
    top = max(float(p.max()) for p in psfs.values()) or 1.0
    shown = {label: np.clip(stack / top, 0, None) for label, stack in psfs.items()}
    norm = shared_norm(list(shown.values()), LARGEST_PEAK, gamma=0.5, low=0.0, high=1.0)
    for i, (label, stack) in enumerate(shown.items()):
        for j, name in enumerate(names):
            im = show_field(axes[i, j], stack[j], (pitch, pitch), LARGEST_PEAK, norm, cmap="magma",
                            centred=True, title=f"{label}\n{name}")
    add_colour_bar(fig, im, axes, LARGEST_PEAK, shrink=0.6)
    return fig


def mtf_figure(psfs: Mapping[str, np.ndarray], names: Sequence[str], pitch: float):
    """Radial MTF of each channel's sensor PSF (pixel aperture included), one panel per design."""
    from labflow.capture.mtf import psf_mtf

    plt = _pyplot()
    fig, axes = plt.subplots(1, len(psfs), figsize=_row_size(len(psfs)), squeeze=False, sharey=True,
                             layout="constrained")
    colours = _colours(len(names))
    for ax, (label, stack) in zip(axes[0], psfs.items()):
        for name, image, colour in zip(names, stack, colours):
            if image.sum() > 0:
                curve = psf_mtf(image, pitch, size=max(64, image.shape[-1])).radial
                ax.plot(curve.cy_per_mm(pitch), curve.mtf, color=colour, label=name)
        ax.axhline(0.5, color="0.6", lw=0.8)
        ax.set_title(label, fontsize="small")
        ax.set_xlabel("spatial frequency (cycles/mm)")
        ax.set_ylim(0, 1.02)
        ax.grid(True, alpha=0.3)
    axes[0, 0].set_ylabel("MTF")
    axes[0, 0].legend(fontsize="small")
    return fig


def ee_figure(psfs: Mapping[str, np.ndarray], names: Sequence[str], pitch: float, radius: float):
    """Encircled energy about the optical axis (fraction of the aperture's power), one panel per design."""
    from labflow.capture.compare import encircled_energy

    plt = _pyplot()
    fig, axes = plt.subplots(1, len(psfs), figsize=_row_size(len(psfs)), squeeze=False, sharey=True,
                             layout="constrained")
    colours = _colours(len(names))
    for ax, (label, stack) in zip(axes[0], psfs.items()):
        m = stack.shape[-1]
        radii = np.linspace(0, m / 2 * pitch, 60)
        for name, image, colour in zip(names, stack, colours):
            if image.sum() > 0:
                ee = encircled_energy(image, (pitch, pitch), radii, centre_px=(m // 2, m // 2)) * image.sum()
                ax.plot(radii * 1e6, ee, color=colour, label=name)
        ax.axvline(radius * 1e6, color="0.6", lw=0.8)
        ax.set_title(label, fontsize="small")
        ax.set_xlabel("radius from the axis (µm)")
        ax.grid(True, alpha=0.3)
    axes[0, 0].set_ylabel("encircled energy (of the aperture's power)")
    axes[0, 0].legend(fontsize="small")
    return fig


def loss_figure(losses: Mapping[str, Sequence[float]]):
    """B.3's L_total against the Adam step, for each optimised design."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(6, 3.4), layout="constrained")
    for label, curve in losses.items():
        ax.plot(np.arange(1, len(curve) + 1), curve, label=label)
    ax.set_xlabel("Adam step")
    ax.set_ylabel("L_total (B.3)")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize="small")
    return fig


def build(psfs: Mapping[str, np.ndarray], evaluated: Mapping[str, Mapping[str, Any]], names: Sequence[str],
          pitch: float, radius: float, settings: Mapping[str, Any],
          losses: Mapping[str, Sequence[float]], warnings: Sequence[str] = ()) -> Report:
    """The report page.

    Parameters
    ----------
    psfs
        Design label → (C, m, m) PSF stack, fraction of the aperture's power per sensor pixel.
    evaluated
        Design label → :func:`labflow.design.imaging.psf_metrics` plus ``loss`` (B.3 terms).
    names
        The C channel names.
    pitch, radius
        Sensor pitch and the encircled-energy radius, metres.
    settings
        The design's settings, shown as a table.
    losses
        Optimised design → its loss per step.
    warnings
        Findings to flag at the top (e.g. a material used outside its valid wavelength range).
    """
    rep = Report("Broadband imaging DOE lens")
    rep.text(f"Lens f = {settings['focal_length_m'] * 1e3:.4g} mm, {settings['aperture_shape']} aperture "
             f"D = {settings['aperture_m'] * 1e3:.4g} mm, channels {', '.join(names)}; every design is "
             f"evaluated through the litho model {settings['litho_model']} and the writer's "
             f"{settings['levels']} levels, propagated by BL-ASM to the focal plane and integrated over "
             f"{settings['sensor_pitch_m'] * 1e6:.4g} µm sensor pixels. Powers are fractions of the power "
             f"through the aperture.")
    for text in warnings:
        rep.warning(text)
    rep.table(["setting", "value"], [[k, setting_text(k, v)] for k, v in settings.items()])
    rep.heading("PSFs per channel")
    rep.figure(psf_figure(psfs, names, pitch), "PSF of each design (rows) and channel (columns)")
    rep.heading("MTF")
    rep.figure(mtf_figure(psfs, names, pitch), "radial MTF of the sensor PSF, pixel aperture included; "
               "grey: 0.5")
    rep.heading("Encircled energy")
    rep.figure(ee_figure(psfs, names, pitch, radius), f"energy within a radius of the axis; grey: the "
               f"reported radius {radius * 1e6:.3g} µm")
    rep.heading("Per channel")
    labels = list(evaluated)
    rows = []
    for key, title, unit in (("peak", "peak (axis pixel)", "1"),
                             ("encircled_energy", f"encircled energy within {radius * 1e6:.3g} µm", "1"),
                             ("window_energy", "energy on the PSF window", "1"),
                             ("mtf50_cy_per_mm", "MTF50", "cycles/mm")):
        for label in labels:
            rows.append([title, unit, label, *(_channel_cell(evaluated[label]["channels"][n], key)
                                               for n in names)])
    rep.table(["quantity", "unit", "design", *names], rows)
    rep.heading("Chromatic consistency (supplement B.3; 0 when all channels are alike)")
    rep.table(["design", "L_energy_cst", "L_channel_cst", "L_cst", "worst peak", "worst encircled energy",
               "L_total"],
              [[label, *(_fmt(evaluated[label][k]) for k in ("energy_cst", "channel_cst", "cst", "worst_peak",
                                                            "worst_encircled_energy")),
                _fmt(evaluated[label]["loss"]["total"])] for label in labels])
    if losses:
        rep.heading("Optimisation")
        rep.figure(loss_figure(losses), "L_total per Adam step")
    for label in labels:
        if not all(math.isfinite(evaluated[label]["channels"][n]["peak"]) for n in names):
            rep.warning(f"{label}: a channel's PSF is not finite")
    return rep
