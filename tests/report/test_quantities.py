"""Report numbers with a unit a person uses and four digits, not ``1.4237682489411132e-06``."""

from __future__ import annotations

import numpy as np

from labflow.report.imaging_report import build


def test_lengths_and_reals_read_as_a_person_writes_them():
    from labflow.report.quantities import length_text, setting_text

    assert length_text(1.4237682489411132e-06) == "1.424 µm"
    assert length_text(2.5e-3) == "2.5 mm" and length_text(633e-9) == "633 nm" and length_text(0.0) == "0 m"
    assert setting_text("aperture_m", 256e-6) == "256 µm"
    assert setting_text("wavelengths_m", [450e-9, 650e-9]) == "450 nm, 650 nm"
    assert setting_text("lr", 0.030000000000000002) == "0.03" and setting_text("channels", 5) == "5"
    assert setting_text("litho_model", "conventional") == "conventional"
    assert setting_text("report", True) == "True"


def imaging_page():
    """An imaging report of one design of two channels, with lengths among its settings."""
    names = ["450 nm", "650 nm"]
    channel = {"peak": 0.1, "encircled_energy": 0.8, "window_energy": 0.9, "mtf50_cy_per_mm": 50.0}
    evaluated = {"design": {"channels": {n: channel for n in names}, "energy_cst": 0.0, "channel_cst": 0.0,
                            "cst": 0.0, "worst_peak": 0.1, "worst_encircled_energy": 0.8,
                            "loss": {"total": 1.0}}}
    y, x = np.indices((15, 15)) - 7
    psf = np.exp(-(x**2 + y**2) / 4.0)
    settings = {"focal_length_m": 2.5e-3, "aperture_m": 256e-6, "aperture_shape": "circular",
                "sensor_pitch_m": 4e-6, "litho_model": "conventional", "levels": 256,
                "design_pitch_m": 1.4237682489411132e-06}
    return build({"design": np.stack([psf, psf]) / psf.sum()}, evaluated, names, 4e-6, 10e-6, settings, {})


def test_the_imaging_report_shows_its_settings_with_units():
    page = imaging_page().html()
    assert "1.424 µm" in page and "1.4237682489411132e-06" not in page and "2.5 mm" in page


def test_the_imaging_reports_psfs_of_one_lens_share_one_scale_with_their_bars():
    """Every PSF of every design and channel on one colour scale (the largest peak = 1), each with its
    scale bar, one colour bar naming the quantity."""
    from labflow.report.figures import panels, pyplot
    from labflow.report.imaging_report import psf_figure

    y, x = np.indices((32, 32)) - 16
    focused, blurred = (g / g.sum() for g in (np.exp(-(x**2 + y**2) / (2 * s**2)) for s in (1.0, 4.0)))
    psfs = {"fresnel": 0.8 * np.stack([focused, blurred]), "designed": np.stack([focused, focused])}
    fig = psf_figure(psfs, ["450 nm", "650 nm"], 4e-6)
    shown = panels(fig)
    norms = {id(im.norm) for ax in fig.axes for im in ax.get_images()}
    images = [im.get_array() for ax in fig.axes for im in ax.get_images()]
    pyplot().close(fig)
    assert len(shown) == 4 and len(norms) == 1
    assert [p["colour_key"] for p in shown] == ["power per pixel (largest peak = 1)"] * 4
    assert {p["scale_bar"] for p in shown} == {"20 µm"}                 # 0.3 × 128 µm
    # a blurred channel (σ 4 px, its peak 1/16 of a 1 px one's) is drawn dim, not stretched to its own peak
    peaks = [float(np.max(i)) for i in images]
    assert np.allclose(peaks, [0.8, 0.8 * blurred.max() / focused.max(), 1.0, 1.0]) and peaks[1] < 0.06


def test_a_stored_plot_is_shown_at_its_own_size_and_colours():
    import base64

    import cv2

    from labflow.report.html import Report

    plot = np.zeros((60, 90, 3), np.uint8)
    plot[..., 0] = 200  # red, as a figure renders it (RGB)
    rep = Report("t")
    rep.plot(plot, "a plot")
    page = rep.html()
    assert 'width="90"' in page and "pixelated" not in page
    data = page.split("data:image/png;base64,")[1].split('"')[0]
    back = cv2.imdecode(np.frombuffer(base64.b64decode(data), np.uint8), cv2.IMREAD_COLOR)
    assert back.shape == (60, 90, 3) and (back[..., 2] == 200).all() and (back[..., :2] == 0).all()


def test_a_metric_that_does_not_apply_says_why_instead_of_a_number():
    """An MTF that never falls to 0.5 has no MTF50, a dark channel no MTF at all: each cell says which."""
    from labflow.report.psf_report import metric_cell

    names = ["450 nm", "650 nm"]
    sharp = {"peak": 0.1, "encircled_energy": 0.8, "window_energy": 0.9, "mtf50_cy_per_mm": None}
    dark = {"peak": 0.0, "encircled_energy": 0.0, "window_energy": 0.0, "mtf50_cy_per_mm": None}
    evaluated = {"design": {"channels": {"450 nm": sharp, "650 nm": dark}, "energy_cst": 0.0,
                            "channel_cst": 0.0, "cst": 0.0, "worst_peak": 0.0, "worst_encircled_energy": 0.0,
                            "loss": {"total": 1.0}}}
    settings = {"focal_length_m": 2.5e-3, "aperture_m": 256e-6, "aperture_shape": "circular",
                "sensor_pitch_m": 4e-6, "litho_model": "conventional", "levels": 256}
    psf = np.zeros((2, 16, 16))
    psf[0, 8, 8] = 0.9
    page = build({"design": psf}, evaluated, names, 4e-6, 10e-6, settings, {}).html()
    row = page.split("<td>MTF50</td>")[1].split("</tr>")[0]
    assert "n/a: the MTF stays above 0.5 to the last frequency" in row
    assert "n/a: no light in the window" in row
    assert metric_cell("ee80_radius_measured_m", None) == "n/a: not reached inside the crop"
    assert metric_cell("ee50_radius_simulated_m", 12.346e-6, 1e6) == "12.35"
