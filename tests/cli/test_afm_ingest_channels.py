"""`labflow afm ingest`: topography only by default, every channel under its quantity with
`--channel all`, unit-less text only with `--z-unit`, and several files stored all or none."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from labflow.cli import app
from labflow.store import Array, Store
from labflow.store.schema import SchemaRegistry


def ingest(store, *args):
    out = CliRunner().invoke(app, ["afm", "ingest", *map(str, args), "--store", str(store.root),
                                   "--json"])
    outputs = [store.get(o["id"]) for o in json.loads(out.stdout)["outputs"]] if out.exit_code == 0 else []
    return out, [r for r in outputs if r.kind == "afm_scan"]


def test_default_stores_topography_only(store, shared_data):
    """Amplitude and deflection of the Asylum scan are in metres too, but are not heights."""
    out, recs = ingest(store, shared_data / "afm" / "PTO_110_Virgin0001.gwy")
    assert out.exit_code == 0, out.output
    assert [(r.metadata["channel"], r.metadata["quantity"], sorted(r.arrays)) for r in recs] == [
        ("HeightRetrace", "height", ["height"])]
    out, recs = ingest(store, shared_data / "afm" / "nid-1.nid")
    assert [r.metadata["channel"] for r in recs] == [
        "Forward Z-Axis", "Forward Z-AxisSensor", "Backward Z-Axis", "Backward Z-AxisSensor"]
    assert len({r.name for r in recs}) == 4  # the two Z-Axis images are two records


def test_channel_all_names_each_array_for_its_quantity(store, shared_data):
    out, recs = ingest(store, shared_data / "afm" / "PTO_110_Virgin0001.gwy", "--channel", "all")
    assert out.exit_code == 0, out.output
    quantities = ["height", "amplitude", "deflection", "phase"]
    assert [r.metadata["quantity"] for r in recs] == quantities
    for rec, quantity in zip(recs, quantities):
        assert set(rec.arrays) == {quantity}
    assert recs[3].arrays["phase"].units == "deg"
    assert recs[1].arrays["amplitude"].units == "m" and np.ptp(recs[1].read("amplitude")) > 0


def test_a_file_without_topography_is_refused_naming_its_channels(store, shared_data):
    out, _ = ingest(store, shared_data / "afm" / "gwyfile_test.gwy", "--pitch", "1um")
    assert out.exit_code == 2 and len(out.stderr.strip().splitlines()) == 1
    assert "'Test' (other, no unit)" in out.stderr and "--channel all" in out.stderr
    assert store.log() == []
    out, (rec,) = ingest(store, shared_data / "afm" / "gwyfile_test.gwy", "--pitch", "1um",
                         "--channel", "all")
    assert rec.metadata["quantity"] == "other" and "other" in rec.arrays


def test_unitless_text_needs_z_unit(store, shared_data):
    scan = shared_data / "litho_pairs" / "raw_scans" / "afm" / "FOV11.txt.gz"
    out, _ = ingest(store, scan, "--pitch", "100nm")
    assert out.exit_code == 2 and "--z-unit m" in out.stderr and store.log() == []
    out, (rec,) = ingest(store, scan, "--pitch", "100nm", "--z-unit", "m")
    assert rec.name == "FOV11-Height" and rec.metadata["z_unit"] == "m"
    assert 0.3e-6 < rec.read("height").max() < 3e-6
    out, _ = ingest(store, shared_data / "afm" / "di-3.di", "--z-unit", "nm")
    assert out.exit_code == 2 and "drop --z-unit" in out.stderr


def test_several_files_are_stored_all_or_none(store, shared_data):
    """`afm ingest good.gsf bad.di` stored the good file's record without its run record."""
    good, bad = shared_data / "afm" / "GwiddionReader_chip.gsf", shared_data / "afm" / "di_corrupted.di"
    out, _ = ingest(store, good, bad)
    assert out.exit_code == 2 and "di_corrupted.di" in out.stderr
    assert store.log() == []
    out, recs = ingest(store, good, shared_data / "afm" / "example_ps.tiff")
    (run,) = store.log(kind="run")
    sources = store.log(kind="afm_source")
    assert len(recs) == 2 and len(sources) == 2 and set(run.metadata["outputs"]) == {
        r.id for r in recs + sources}


def test_v1_records_migrate_with_the_quantity_their_channel_name_gives(tmp_path):
    v1_dir = tmp_path / "v1"
    v1_dir.mkdir()
    for path in SchemaRegistry().current("afm_scan").path.parent.glob("*.v1.json"):
        shutil.copy(path, v1_dir)
    old = Store.create(tmp_path / "labstore", schemas=SchemaRegistry((v1_dir,)))
    meta = {"pitch_m": [1e-8, 1e-8], "z_unit": "m", "source": {"filename": "a.ibw",
                                                                "sha256": "0" * 64}}
    z = {"height": Array(np.zeros((4, 4)), "m")}
    amplitude = old.put("afm_scan", "a-amp", {**meta, "channel": "AmplitudeRetrace"}, z)
    height = old.put("afm_scan", "a-height", {**meta, "channel": "Height"}, z)
    new = Store.open(tmp_path / "labstore")
    assert new.get(amplitude.id).metadata["quantity"] == "amplitude"
    assert new.get(height.id).metadata["quantity"] == "height"
    assert new.verify()


def test_a_height_array_under_another_quantity_is_refused(store):
    from labflow.errors import SchemaError

    meta = {"pitch_m": [1e-8, 1e-8], "z_unit": "m", "channel": "AmplitudeRetrace",
            "quantity": "amplitude", "source": {"filename": "a.ibw", "sha256": "0" * 64}}
    with pytest.raises(SchemaError, match="data array must be 'amplitude'"):
        store.put("afm_scan", "a", meta, {"height": Array(np.zeros((4, 4)), "m")})


def test_level_refuses_a_channel_that_is_not_a_height(store, shared_data):
    """Amplitude is in metres too; levelling it as a height is refused, naming its quantity."""
    _, recs = ingest(store, shared_data / "afm" / "PTO_110_Virgin0001.gwy", "--channel", "all")
    out = CliRunner().invoke(app, ["afm", "level", recs[1].ref, "--store", str(store.root)])
    assert out.exit_code == 2 and "(amplitude) in m" in out.stderr


def test_record_names_say_the_direction_once_and_keep_the_whole_stem(tmp_path):
    """Vendor names that carry the direction ('Z (backward)') do not get it twice; dots in stems stay."""
    from labflow.recipes.afm_ingest import record_name

    assert (record_name(Path("A151216.123306-02602.sxm"), "Z (backward)", "retrace")
            == "A151216.123306-02602-Z-backward")
    assert record_name(Path("mi-1.mi"), "Topography (Trace)", "trace") == "mi-1-Topography-Trace"
    assert record_name(Path("di-3.di"), "ZSensor", "trace") == "di-3-ZSensor-trace"
    assert record_name(Path("scan.txt.gz"), "z", "unknown") == "scan-z"
