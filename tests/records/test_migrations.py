"""Records of an older schema version read through the typed classes, migrated once
(labflow.store.migrations), whether they come from Store.get (migrated there) or a listing (as stored)."""

from __future__ import annotations

import shutil

import numpy as np
import pytest

from labflow.errors import InputError
from labflow.records import AfmScan, PsfCapture
from labflow.store import Array, SchemaRegistry, Store


@pytest.fixture()
def v1_store(tmp_path):
    v1_dir = tmp_path / "v1"
    v1_dir.mkdir()
    for path in SchemaRegistry().current("afm_scan").path.parent.glob("*.v1.json"):
        shutil.copy(path, v1_dir)
    return Store.create(tmp_path / "labstore", schemas=SchemaRegistry((v1_dir,)))


def test_v1_scans_read_typed_with_their_quantity_and_data(v1_store, tmp_path):
    meta = {"pitch_m": [1e-8, 1e-8], "z_unit": "m", "source": {"filename": "a.ibw", "sha256": "0" * 64}}
    z = np.arange(16.0).reshape(4, 4)
    amp = v1_store.put("afm_scan", "a-amp", {**meta, "channel": "AmplitudeRetrace"},
                       {"height": Array(z, "m", pitch=(1e-8, 1e-8))})
    assert amp.schema_version == 1
    new = Store.open(tmp_path / "labstore")
    got, listed = new.get(amp.id), next(r for r in new.log() if r.id == amp.id)
    assert got.migrated and not listed.migrated and "quantity" not in listed.metadata
    scan = AfmScan.from_record(got)
    assert scan == AfmScan.from_record(listed) and scan.quantity == "amplitude"
    assert np.array_equal(scan.data.read(), z)                        # v1 kept the channel in 'height'
    with pytest.raises(InputError, match=r"^afm_scan:a-amp@1 holds AmplitudeRetrace \(amplitude\) in m; x$"):
        scan.require_height("x")


def test_v1_captures_gain_their_frame_count_and_sources(v1_store, tmp_path):
    source = {"filename": "a.dng", "sha256": "1" * 64}
    rec = v1_store.put("psf_capture", "spot", {"pixel_pitch_m": [4e-6, 4e-6], "source": source},
                       {"image": Array(np.zeros((2, 2), np.uint16), "DN", pitch=(4e-6, 4e-6))})
    new = Store.open(tmp_path / "labstore")
    for read in (new.get(rec.id), next(r for r in new.log() if r.id == rec.id)):
        capture = PsfCapture.from_record(read)
        assert capture.frames == 1 and [s.filename for s in capture.sources or ()] == ["a.dng"]
