"""A store written by labflow 0.1.0 before typed records (tests/fixtures/store_v1.zip, made by
tests/fixtures/make_store_v1.py at commit 81ab9a8) opens, verifies and reads through the typed classes."""

from __future__ import annotations

import zipfile
from pathlib import Path

import numpy as np
import pytest

from labflow import records
from labflow.store import Store

FIXTURE = Path(__file__).resolve().parents[1] / "fixtures" / "store_v1.zip"
DEMO_KINDS = {"afm_scan", "afm_source", "calibration", "dataset", "design", "handoff", "layout",
              "litho_model", "psf_capture", "report", "run", "simulation", "target"}


@pytest.fixture(scope="module")
def old_store(tmp_path_factory) -> Store:
    root = tmp_path_factory.mktemp("v1") / "store"
    with zipfile.ZipFile(FIXTURE) as z:
        z.extractall(root)
    return Store.open(root)


def test_the_old_store_opens_and_verifies(old_store):
    report = old_store.verify()
    assert report and not report.untracked and report.checked == 24
    assert {r.kind for r in old_store.log()} == DEMO_KINDS  # one record (or more) of each kind the demo makes
    assert FIXTURE.stat().st_size < 2 << 20


def test_every_old_record_reads_through_its_typed_class_and_writes_back_the_same_metadata(old_store):
    for listed in old_store.log():
        rec = old_store.get(listed.id)
        obj = records.from_record(rec)
        assert type(obj) is records.KINDS[rec.kind] and obj.record is rec
        assert obj.to_metadata() == rec.metadata, rec.ref          # nothing lost or changed
        assert type(obj).from_metadata(obj.to_metadata()) == obj
        for name, key in obj.grids().items():                      # every grid pitch agrees with its field
            if name in rec.arrays and rec.arrays[name].pitch is not None:
                assert rec.arrays[name].pitch == getattr(obj, key), (rec.ref, name)


def test_old_records_give_their_values_as_typed_fields(old_store):
    layout = records.Layout.from_record(old_store.get("layout:demo-random-0@1"))
    assert layout.pitch_m == (1e-6, 1e-6) and layout.levels == 1024 and layout.polarity == "depth"
    whole = layout.gray.read()
    tiled = np.zeros_like(whole)
    for index, block in layout.gray.tiles((40, 40)):               # streamed: one tile at a time
        assert block.shape[0] <= 40 and block.shape[1] <= 40
        tiled[index] = block
    assert np.array_equal(tiled, whole) and whole.shape == (96, 96)
    scan = records.AfmScan.from_record(old_store.get("afm_scan:replica-scan-0-Height-on-demo-random-0@1"))
    assert scan.measures == "height" and scan.registration["layout"] == layout.id
    assert scan.valid.shape == scan.data.shape == (192, 192)
    assert records.ContrastCurve.from_record(old_store.get("calibration:contrast-demo-wedge@1")).curve()
    material = records.Material.from_record(old_store.get("calibration:demo-replica-polymer@1")).material()
    assert 1.4 < float(material.n(550e-9)) < 1.7
    capture = records.PsfCapture.from_record(old_store.get("psf_capture:demo-spot@1"))
    assert capture.frame().pattern == capture.bayer_pattern and capture.pixel_pitch_m == (4e-6, 4e-6)
    hologram = records.Design.from_record(old_store.get("design:demo-hologram-nearest@1"))
    assert hologram.hologram_settings().levels > 1 and hologram.method == "design.hologram/adam"
    assert hologram.hologram_settings().to_extra() == hologram.extra  # every key the recipe writes
    checkpoint = records.Design.from_record(old_store.get("design:demo-hologram-nearest.checkpoint@1"))
    assert checkpoint.checkpoint is not None and checkpoint.checkpoint.step == checkpoint.checkpoint.steps
    imaging = records.Design.from_record(old_store.get("design:tiny-imaging@1"))
    assert imaging.imaging_settings().channels and imaging.imaging_settings().aperture_m == 128e-6
    assert imaging.imaging_settings().to_extra() == imaging.extra
    neural = records.LithoModel.from_record(old_store.get("litho_model:demo-neural@1"))
    assert neural.weights() and neural.architecture["name"] == "neural"
    handoff = records.Handoff.from_record(old_store.get("handoff:demo-lens@1"))
    assert handoff.verification.ok and all(len(f.sha256) == 64 for f in handoff.files)
    report = records.Report.from_record(old_store.get("report:tiny-imaging.report@1"))
    assert "<html" in report.html_text().lower() and report.report_type == "imaging_design"
