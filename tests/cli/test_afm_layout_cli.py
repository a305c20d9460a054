"""`labflow afm ingest|level` and `labflow layout import` on the real files of ../shared/data."""

from __future__ import annotations

import hashlib
import json

import numpy as np
import pytest
from typer.testing import CliRunner

from labflow.cli import app
from labflow.store import Store


def invoke(*args):
    return CliRunner().invoke(app, [str(a) for a in args])


@pytest.fixture()
def store(tmp_path):
    return Store.create(tmp_path / "labstore")


def test_ingest_keeps_metres_pitch_and_the_original_file(store, shared_data):
    src = shared_data / "afm" / "di-3.di"
    out = invoke("afm", "ingest", src, "--store", store.root, "--json")
    assert out.exit_code == 0, out.output
    refs = [o["ref"] for o in json.loads(out.stdout)["outputs"]]
    assert refs == ["afm_source:di-3.di@1", "afm_scan:di-3-ZSensor-trace@1",
                    "afm_scan:di-3-Height-retrace@1"]
    source, rec = store.get(refs[0]), store.get(refs[2])
    # README of the data: 256 x 256, 10 um square; heights scaled to metres (hundreds of nm, tilted)
    assert rec.read("height").shape == (256, 256)
    assert rec.metadata["pitch_m"] == pytest.approx([10e-6 / 256] * 2)
    assert rec.arrays["height"].units == "m" and 1e-8 < np.ptp(rec.read("height")) < 5e-6
    # the file is stored once, in the scans' parent, and each scan repeats its sha256
    assert source.read("file").tobytes() == src.read_bytes() and rec.parents == (source.id,)
    assert rec.metadata["source"]["sha256"] == hashlib.sha256(src.read_bytes()).hexdigest()
    assert source.metadata["sha256"] == source.arrays["file"].sha256 == rec.metadata["source"]["sha256"]
    (run,) = store.produced_by(rec.id)
    assert run.metadata["config"]["files"] == [str(src)]


def test_bad_files_are_refused_and_nothing_is_stored(store, shared_data):
    for name in ("nonsense_txt_file.txt", "di_corrupted.di", "GwiddionReader_chip_legacy_GWYO.gwy"):
        out = invoke("afm", "ingest", shared_data / "afm" / name, "--store", store.root)
        assert out.exit_code == 2 and name in out.stderr, out.output
        assert len(out.stderr.strip().splitlines()) == 1
    assert store.log() == []


def test_text_scan_needs_a_pitch_with_a_unit(store, shared_data):
    scan = shared_data / "litho_pairs" / "raw_scans" / "afm" / "FOV11.txt.gz"
    bare = invoke("afm", "ingest", scan, "--pitch", "100", "--store", store.root)
    assert bare.exit_code == 2 and "needs a number with a unit" in bare.stderr
    ok = invoke("afm", "ingest", scan, "--pitch", "100nm", "--z-unit", "m", "--store", store.root,
                "--json")
    rec = store.get(json.loads(ok.stdout)["outputs"][-1]["id"])
    assert rec.read("height").shape == (540, 540)
    assert rec.metadata["pitch_m"] == [1e-7, 1e-7]


def test_level_makes_a_new_version_with_its_steps(store, shared_data):
    invoke("afm", "ingest", shared_data / "afm" / "example_ps.tiff", "--store", store.root)
    (raw,) = store.log(kind="afm_scan")
    out = invoke("afm", "level", raw.ref, "--step", "plane", "--step", "zero_reference:method=minimum",
                 "--store", store.root, "--json")
    assert out.exit_code == 0, out.output
    new = store.get(json.loads(out.stdout)["outputs"][0]["id"])
    assert new.name == raw.name and new.version == 2 and new.parents == (raw.id,)
    assert [s["name"] for s in new.metadata["levelling"]] == ["plane", "zero_reference"]
    z = new.read("height")
    assert z.min() == 0.0
    # a plane fit leaves no first-order tilt: the least-squares slope of the result is ~0
    yy, xx = np.indices(z.shape)
    slope = np.linalg.lstsq(np.c_[yy.ravel(), xx.ravel(), np.ones(z.size)], z.ravel(), rcond=None)[0]
    assert np.abs(slope[:2]).max() < 1e-6 * np.ptp(z)
    bad = invoke("afm", "level", raw.ref, "--step", "plain", "--store", store.root)
    assert bad.exit_code == 2 and "did you mean 'plane'" in bad.stderr


def test_layout_import_of_a_real_mask(store, shared_data):
    mask = shared_data / "litho_pairs" / "raw_scans" / "mask" / "FOV11.tif"
    out = invoke("layout", "import", mask, "--pitch", "100nm", "--level-height", "0.1um",
                 "--polarity", "height", "--store", store.root, "--json")
    assert out.exit_code == 0, out.output
    rec = store.get(json.loads(out.stdout)["outputs"][0]["id"])
    gray = rec.read("gray")
    assert gray.shape == (512, 512) and rec.arrays["gray"].pitch == (1e-7, 1e-7)
    assert rec.metadata["levels"] == 256 and rec.metadata["level_height_m"] == pytest.approx(1e-7)
    assert 0 < gray.max() < 256 and rec.metadata["polarity"] == "height"
