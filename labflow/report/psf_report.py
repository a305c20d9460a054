"""The measured-vs-simulated PSF report: figures (matplotlib, Agg), a metrics table, flagged warnings.

:func:`build` turns a :class:`~labflow.capture.compare.Comparison` (and, where a scene was captured,
its :class:`Restorations`) into one self-contained HTML page and the same metrics as JSON data.
matplotlib is imported here only, when a report is made.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from labflow.capture.compare import Comparison
from labflow.report.figures import Quantity, add_colour_bar, shared_norm, show_field
from labflow.report.figures import pyplot as _pyplot
from labflow.report.html import Report

COLOURS = {"R": "tab:red", "G": "tab:green", "B": "tab:blue"}
CHANNEL_PEAK = Quantity("energy per pixel", "channel peak = 1")


@dataclass(frozen=True)
class Restorations:
    """A captured scene inverse-filtered with the measured and with the simulated PSF (Fig. S6).

    ``captured``, ``with_measured`` and ``with_simulated`` are display sRGB images ``(H, W, 3)``
    uint8 (supplement B.5); ``psnr_db`` compares the two restorations in linear RGB (peak 1);
    ``pitch_m`` is the sensor pitch, ``nsr`` the Wiener noise-to-signal ratio.
    """

    captured: np.ndarray
    with_measured: np.ndarray
    with_simulated: np.ndarray
    psnr_db: float
    nsr: float
    pitch_m: tuple[float, float]


def _fmt(value: float, scale: float = 1.0, digits: int = 4) -> str:
    return "n/a" if value is None or not math.isfinite(value) else f"{value * scale:.{digits}g}"


def psf_figure(cmp: Comparison):
    """Measured (top) and simulated (bottom) PSF of each channel on the sensor's pixels, √ scale: both of a
    channel on one colour scale (the brighter one's peak = 1), with scale bars."""
    plt = _pyplot()
    n = len(cmp.channels)
    fig, axes = plt.subplots(2, n, figsize=(3.2 * n + 0.6, 6.2), squeeze=False, layout="constrained")
    pitch = (cmp.pitch_m[0], cmp.pitch_m[1])
    for j, ch in enumerate(cmp.channels):
        top = max(ch.measured.max(), ch.simulated.max())
        pair = [(label, np.clip(image / top, 0, None))
                for label, image in (("measured", ch.measured), ("simulated", ch.simulated))]
        norm = shared_norm([image for _, image in pair], CHANNEL_PEAK, gamma=0.5, low=0.0, high=1.0)
        for i, (label, image) in enumerate(pair):
            im = show_field(axes[i, j], image, pitch, CHANNEL_PEAK, norm, cmap="magma", centred=True,
                            title=f"{ch.channel} {label}")
        add_colour_bar(fig, im, axes[:, j], CHANNEL_PEAK, shrink=0.8)
    return fig


def mtf_figure(cmp: Comparison):
    """MTF of each channel, measured (solid) and simulated (dashed), on a log scale as Fig. S7."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(7, 4.2), layout="constrained")
    for ch in cmp.channels:
        colour = COLOURS.get(ch.channel)
        ax.semilogy(ch.frequency_cy_per_mm, np.clip(ch.mtf_measured, 1e-4, None), "-", color=colour,
                    label=f"{ch.channel} measured")
        ax.semilogy(ch.frequency_cy_per_mm, np.clip(ch.mtf_simulated, 1e-4, None), "--", color=colour,
                    label=f"{ch.channel} simulated")
    ax.axhline(0.5, color="0.6", lw=0.8)
    ax.set_ylim(1e-3, 1.2)
    ax.set_xlim(0, cmp.channels[0].frequency_cy_per_mm[-1])
    ax.set_xlabel("spatial frequency (cycles/mm)")
    ax.set_ylabel("MTF")
    ax.legend(ncol=2, fontsize="small")
    ax.grid(True, which="both", alpha=0.3)
    return fig


def ee_figure(cmp: Comparison):
    """Encircled energy against radius from the centroid, measured (solid) and simulated (dashed)."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(7, 4.2), layout="constrained")
    for ch in cmp.channels:
        colour = COLOURS.get(ch.channel)
        ax.plot(ch.radius_m * 1e6, ch.ee_measured, "-", color=colour, label=f"{ch.channel} measured")
        ax.plot(ch.radius_m * 1e6, ch.ee_simulated, "--", color=colour, label=f"{ch.channel} simulated")
    ax.set_ylim(0, 1.02)
    ax.set_xlabel("radius from the centroid (µm)")
    ax.set_ylabel("encircled energy (fraction)")
    ax.legend(ncol=2, fontsize="small")
    ax.grid(True, alpha=0.3)
    return fig


def restoration_figure(rest: Restorations):
    """The captured scene and its two restorations side by side, axes in mm on the sensor, scale bars."""
    plt = _pyplot()
    fig, axes = plt.subplots(1, 3, figsize=(10.2, 3.9), layout="constrained")
    for ax, image, title in zip(axes, (rest.captured, rest.with_measured, rest.with_simulated),
                                ("captured", "restored with the measured PSF",
                                 "restored with the simulated PSF")):
        show_field(ax, image, rest.pitch_m, title=title)
    return fig


def metrics(cmp: Comparison, rest: Restorations | None, inputs: dict[str, Any],
            warnings: list[str]) -> dict[str, Any]:
    """The report's numbers as JSON data (units in the names), with its inputs and warnings."""
    out = {"inputs": inputs, **cmp.metrics()}
    out["warnings"] = [*warnings, *cmp.warnings]
    psnr = None if rest is None or not math.isfinite(rest.psnr_db) else rest.psnr_db  # inf: identical
    out["restoration"] = None if rest is None else {"psnr_measured_vs_simulated_db": psnr,
                                                    "wiener_nsr": rest.nsr}
    return out


ROWS = (("MTF50 measured", "cycles/mm", "mtf50_measured_cy_per_mm", 1.0),
        ("MTF50 simulated", "cycles/mm", "mtf50_simulated_cy_per_mm", 1.0),
        ("MTF50 difference (measured − simulated)", "cycles/mm", "mtf50_difference_cy_per_mm", 1.0),
        ("peak ratio (measured / simulated)", "1", "peak_ratio", 1.0),
        ("normalised cross-correlation", "1", "ncc", 1.0),
        ("50 % encircled-energy radius, measured", "µm", "ee50_radius_measured_m", 1e6),
        ("50 % encircled-energy radius, simulated", "µm", "ee50_radius_simulated_m", 1e6),
        ("80 % encircled-energy radius, measured", "µm", "ee80_radius_measured_m", 1e6),
        ("80 % encircled-energy radius, simulated", "µm", "ee80_radius_simulated_m", 1e6),
        ("simulated energy inside the crop", "1", "simulated_energy_in_window", 1.0))


UNDEFINED = {"mtf50": "n/a: the MTF stays above 0.5 to the last frequency",
             "ee": "n/a: not reached inside the crop"}
"""What a metrics cell says where its metric does not apply, by the start of its key."""


def metric_cell(key: str, value: float | None, scale: float = 1.0) -> str:
    """A metric in a table, to four digits, or why it has no value (:data:`UNDEFINED`)."""
    if value is not None and math.isfinite(value):
        return _fmt(value, scale)
    return next((why for start, why in UNDEFINED.items() if key.startswith(start)), "n/a")


def build(cmp: Comparison, rest: Restorations | None, inputs: dict[str, Any],
          warnings: list[str], title: str) -> tuple[Report, dict[str, Any]]:
    """The report page and its metrics.

    Parameters
    ----------
    cmp
        The per-channel comparison.
    rest
        Restorations of a captured scene, or ``None`` where none was given.
    inputs
        ``{role: record ref}`` of the records compared, shown and kept in the JSON.
    warnings
        Findings of the capture (clipped pixels, weak peak) to flag above the comparison's own.
    """
    data = metrics(cmp, rest, inputs, warnings)
    rep = Report(title)
    rep.text("Inputs: " + "; ".join(f"{k} {v}" for k, v in inputs.items()) + ".")
    rep.text(f"The simulated PSF was integrated over each sensor pixel ({cmp.pitch_m[1] * 1e6:.3g} × "
             f"{cmp.pitch_m[0] * 1e6:.3g} µm) and placed on the measured centroid; both PSFs are normalised "
             f"to unit sum. Both MTFs include the pixel aperture. Where the capture is a Bayer RAW file the "
             f"simulated PSF was also sampled on its colour sites and bilinearly demosaiced as B.4 does, "
             f"so both went through the same sensor.")
    for text in data["warnings"]:
        rep.warning(text)
    rep.heading("PSFs per channel")
    rep.figure(psf_figure(cmp), "measured and simulated PSF of each channel on the sensor's pixels")
    rep.heading("MTF (log scale, as Fig. S7)")
    rep.figure(mtf_figure(cmp), "azimuthally averaged MTF, measured solid, simulated dashed; grey: 0.5")
    rep.heading("Encircled energy")
    rep.figure(ee_figure(cmp), "fraction of the energy within a radius of the centroid")
    rep.heading("Metrics")
    names = [c.channel for c in cmp.channels]
    rows = [[label, unit, *(metric_cell(key, data["channels"][c][key], scale) for c in names)]
            for label, unit, key, scale in ROWS]
    rep.table(["quantity", "unit", *names], rows)
    if cmp.consistency:
        rep.text("Consistency across channels, supplement B.3 (0 when all channels are alike; "
                 "L_channel_cst is the mean over channels):")
        terms = cmp.consistency
        rep.table(["term", "unit", "measured", "simulated"],
                  [[term, "1", _fmt(float(terms["measured"][term])),  # type: ignore[arg-type]
                    _fmt(float(terms["simulated"][term]))]  # type: ignore[arg-type]
                   for term in ("energy_cst", "channel_cst")])
    rep.heading("Inverse filtering of a captured scene (Fig. S6)")
    if rest is None:
        rep.text("No scene capture was given, so there is no restoration to compare.")
    else:
        rep.figure(restoration_figure(rest), "Wiener inverse filtering per channel in linear RGB, then the "
                   "B.5 ISP for display")
        rep.table(["quantity", "unit", "value"],
                  [["PSNR between the two restorations (linear RGB, peak 1)", "dB", _fmt(rest.psnr_db)],
                   ["Wiener noise-to-signal ratio K", "1", _fmt(rest.nsr)]])
    return rep, data


def output_paths(path) -> tuple[Path, Path]:
    """The HTML file ``path`` and the JSON file beside it (same name, ``.json``).

    Raises
    ------
    InputError
        When ``path`` itself ends in ``.json`` (the page and its metrics need two names).
    """
    from labflow.errors import InputError

    page = Path(path)
    if page.suffix.lower() == ".json":
        raise InputError(f"-o {page}: give the HTML file's name (e.g. report.html); the metrics go "
                         f"beside it as {page.stem}.json")
    return page, page.with_suffix(".json")


def metrics_json(record) -> bytes:
    """A report record's metrics file: its id, ref and metrics as JSON (UTF-8)."""
    import json

    from labflow.records import Report

    return (json.dumps({"record": record.id, "ref": record.ref, **Report.from_record(record).metrics},
                       indent=2, allow_nan=False) + "\n").encode("utf-8")


def save(record, path) -> tuple[Path, Path]:
    """Write a report record's page to ``path`` and its metrics as JSON beside it (:func:`output_paths`).

    Each file is written whole or not at all (:func:`labflow.outputs.write_atomic`).
    """
    from labflow.outputs import write_atomic

    page, data = output_paths(path)
    write_atomic(page, record.read("html").tobytes())
    write_atomic(data, metrics_json(record))
    return page, data
