"""The demo report says where a litho model does not beat nearest upsampling, and on which scans."""

from __future__ import annotations

from types import SimpleNamespace

from labflow.demo import _litho_section
from labflow.records import LithoModel
from labflow.report.html import Report

SPLIT = {"train_scans": ["a", "b"], "val_scans": ["c"], "test_scans": ["d"], "train_pairs": 50,
         "val_pairs": 25, "test_pairs": 25, "epochs": 12}


def _model(test_rmse: float, test_shape: float):
    keys = ("rmse_nm", "rmse_piston_free_nm", "psnr_db")
    metrics = {"best_epoch": 5} | {f"{p}_{k}": 30.0 for p in ("val", "test") for k in keys}
    metrics |= {f"nearest_{p}_{k}": 100.0 for p in ("val", "test") for k in keys}
    metrics |= {"test_rmse_nm": test_rmse, "test_rmse_piston_free_nm": test_shape}
    return LithoModel(model="neural", config={}, input_pitch_m=(1e-6, 1e-6), output_pitch_m=(5e-7, 5e-7),
                      upsample_ratio=2, metrics=metrics, training=SPLIT)


def _page(neural, physical) -> str:
    store = SimpleNamespace(get=lambda i: SimpleNamespace(ref=f"afm_scan:scan-{i}@1"))
    rep = Report("t")
    _litho_section(rep, store, {"model": neural, "physical": physical})
    return "".join(rep.parts)


def test_report_names_the_test_scan_and_stays_quiet_when_both_models_win():
    page = _page(_model(20.0, 25.0), _model(30.0, 35.0))
    assert "25 of afm_scan:scan-d@1 did neither" in page and "chose their epoch" in page
    assert "RMS error, each crop&#x27;s mean removed (shape) on the test scan (nm)" in page
    assert 'class="warning"' not in page


def test_report_warns_when_a_model_loses_to_nearest_on_the_test_scan():
    page = _page(_model(20.0, 120.0), _model(150.0, 35.0))
    assert 'class="warning"' in page
    assert "the neural model on shape and the physical model on RMS height" in page


def test_a_defocused_channel_has_no_dark_ring_value():
    from labflow.demo import DESIGN_WAVELENGTH_M, FOCAL_LENGTH_M, ring_cell

    def check(lam):
        return {"wavelength_m": lam, "focal_length_m": FOCAL_LENGTH_M * DESIGN_WAVELENGTH_M / lam,
                "first_zero_m": 13.37e-6, "airy_first_zero_m": 13.42e-6}

    assert ring_cell(check(DESIGN_WAVELENGTH_M), "first_zero_m") == "13.37"
    assert ring_cell(check(450e-9), "first_zero_m") == "n/a (out of focus)"
    assert ring_cell(check(650e-9), "airy_first_zero_m") == "n/a (out of focus)"


def test_compared_images_share_one_scale():
    import base64

    import cv2
    import numpy as np

    rep = Report("t")
    bright = np.zeros((8, 8))
    bright[4, 4] = 2.0
    for image in (bright, bright / 4):
        rep.image(image, "psf", scale=(0.0, 2.0))
    pngs = [part.split("base64,")[1].split('"')[0] for part in rep.parts]
    peaks = [cv2.imdecode(np.frombuffer(base64.b64decode(p), np.uint8), cv2.IMREAD_GRAYSCALE).max()
             for p in pngs]
    assert peaks == [255, 64]
