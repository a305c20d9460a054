"""Report numbers with a unit a person uses and four digits, not ``1.4237682489411132e-06``."""

from __future__ import annotations

import numpy as np

from labflow.report.imaging_report import build
from labflow.report.quantities import length_text, setting_text


def test_lengths_and_reals_read_as_a_person_writes_them():
    assert length_text(1.4237682489411132e-06) == "1.424 µm"
    assert length_text(2.5e-3) == "2.5 mm" and length_text(633e-9) == "633 nm" and length_text(0.0) == "0 m"
    assert setting_text("aperture_m", 256e-6) == "256 µm"
    assert setting_text("wavelengths_m", [450e-9, 650e-9]) == "450 nm, 650 nm"
    assert setting_text("lr", 0.030000000000000002) == "0.03" and setting_text("channels", 5) == "5"
    assert setting_text("litho_model", "conventional") == "conventional"
    assert setting_text("report", True) == "True"


def test_the_imaging_report_shows_its_settings_with_units():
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
    page = build({"design": np.stack([psf, psf]) / psf.sum()}, evaluated, names, 4e-6, 10e-6, settings,
                 {}).html()
    assert "1.424 µm" in page and "1.4237682489411132e-06" not in page and "2.5 mm" in page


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
