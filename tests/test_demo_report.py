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
