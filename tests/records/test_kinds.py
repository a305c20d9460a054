"""The typed record kinds: exactly their schema's fields, checked both ways, one pitch per grid."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from typer.testing import CliRunner

from labflow import records
from labflow.cli import app
from labflow.errors import IntegrityError, SchemaError
from labflow.records.base import schemas
from labflow.store import Array


def test_every_kind_has_a_class_whose_fields_are_its_schema_properties():
    assert set(records.KINDS) == set(schemas().kinds)
    for kind, cls in records.KINDS.items():
        props = set(schemas().current(kind).metadata["properties"])
        assert {f.name for f in dataclasses.fields(cls)} == props, kind
        required = set(schemas().current(kind).metadata.get("required", []))
        no_default = {f.name for f in dataclasses.fields(cls)
                      if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING}
        assert no_default == required, kind


def test_metadata_is_checked_against_the_schema_both_ways():
    layout = records.Layout(pitch_m=(1e-6, 1e-6), levels=1024, polarity="depth", level_height_m=1e-9)
    md = layout.to_metadata()
    assert md == {"pitch_m": [1e-6, 1e-6], "levels": 1024, "polarity": "depth", "level_height_m": 1e-9}
    assert records.Layout.from_metadata(md) == layout
    with pytest.raises(SchemaError, match=r"^layout record rejected: metadata.levels: 1 is less than"):
        dataclasses.replace(layout, levels=1).to_metadata()
    with pytest.raises(SchemaError, match=r"metadata.polarity: 'up' is not one of"):
        records.Layout.from_metadata({**md, "polarity": "up"})
    with pytest.raises(SchemaError, match="metadata: Additional properties"):
        records.Layout.from_metadata({**md, "pitch": [1e-6, 1e-6]})


def test_nested_objects_and_nulls_round_trip():
    handoff = records.Handoff(package="/p", layout_sha256="a" * 64, manifest_sha256="b" * 64,
                              files=(records.PackageFile("x.gds", "gds", 10, "c" * 64),),
                              verification=records.Verification(True, "OK"))
    md = handoff.to_metadata()
    assert md["zip"] is None and md["files"] == [{"path": "x.gds", "format": "gds", "bytes": 10,
                                                   "sha256": "c" * 64}]
    assert records.Handoff.from_metadata(md) == handoff


def test_the_design_recipes_settings_live_in_extra_and_read_back_typed():
    settings = records.HologramSettings(optic="replica", litho_model="conventional", target_sha256="d" * 64,
                                        levels=256, max_height_m=1.2e-6, simulation_pitch_m=1e-6,
                                        distance_m=0.1, propagation="fraunhofer")
    design = records.Design(pitch_m=(2e-6, 2e-6), wavelengths_m=(550e-9,), polarity="depth",
                            method="design.hologram/adam", extra=settings.to_extra(),
                            checkpoint=records.CheckpointState(3, 10, {"lr": 0.1}))
    back = records.Design.from_metadata(design.to_metadata())
    assert back == design and back.hologram_settings() == settings and back.checkpoint.step == 3
    with pytest.raises(SchemaError, match=r"^ImagingSettings needs focal_length_m, aperture_m, "
                                          r"aperture_shape, channels, sensor_pitch_m, sensor_px, which the "
                                          r"metadata lacks$"):
        back.imaging_settings()


def test_a_record_of_another_kind_is_refused(store):
    rec = store.put("layout", "l", {"pitch_m": [1e-6, 1e-6], "levels": 4, "polarity": "depth"},
                    {"gray": Array(np.zeros((4, 4), np.uint16), "1", pitch=(1e-6, 1e-6))})
    with pytest.raises(SchemaError, match=r"^layout:l@1 is a layout record, but this needs a design record$"):
        records.Design.from_record(rec)
    with pytest.raises(SchemaError, match="made in memory"):
        _ = records.Layout.from_metadata(rec.metadata).record


def test_grid_array_writes_the_pitch_from_the_one_field(store):
    layout = records.Layout(pitch_m=(2e-6, 1e-6), levels=4, polarity="depth")
    rec = store.put("layout", "l", layout.to_metadata(),
                    {"gray": layout.grid_array("gray", np.zeros((3, 5), np.uint16), "1")})
    assert rec.arrays["gray"].pitch == (2e-6, 1e-6)
    assert records.Layout.from_record(store.get(rec.id)).gray.shape == (3, 5)


def contradicting_layout(store):
    """A layout whose metadata says 1 µm and whose gray array says 2 µm (written before the check)."""
    gray = np.tile(np.arange(16, dtype=np.uint16), (16, 1))
    return store.put("layout", "ramp", {"pitch_m": [1e-6, 1e-6], "levels": 16, "polarity": "depth",
                                        "level_height_m": 1e-8},
                     {"gray": Array(gray, "1", pitch=(2e-6, 2e-6))})


def test_a_layout_whose_two_pitches_disagree_is_refused_in_one_line(store):
    rec = contradicting_layout(store)
    with pytest.raises(IntegrityError) as e:
        records.Layout.from_record(rec)
    assert str(e.value) == (f"layout:ramp@1 ({rec.short_id}) contradicts itself: metadata pitch_m is "
                            f"[1e-06, 1e-06] m but array 'gray' has pitch [2e-06, 2e-06] m; re-make the "
                            f"record from its source")


def test_the_handoff_of_such_a_layout_exits_1_in_one_line_and_writes_nothing(store, tmp_path):
    """It used to be exported at the metadata's pitch, the array's other pitch unnoticed."""
    contradicting_layout(store)
    out = tmp_path / "pkg"
    res = CliRunner().invoke(app, ["handoff", "export", "layout:ramp", "-o", str(out), "--store",
                                   str(store.root)])
    assert res.exit_code == 1, res.output
    assert "contradicts itself" in res.stderr and len(res.stderr.strip().splitlines()) == 1
    assert "Traceback" not in res.output and not out.exists()
    assert [r.kind for r in store.log()] == ["layout"]


def test_a_calibration_subclass_is_of_its_own_type_made_or_read(store):
    """A contrast curve or a material is made without naming its type, cannot be made of another, and
    a stored calibration of another type is refused in one line."""
    from labflow.errors import InputError

    curve = records.ContrastCurve(params={"knots_gray": [0, 1]}, quality={"n_points": 2})
    assert curve.to_metadata() == {"calibration_type": "contrast_curve", "params": {"knots_gray": [0, 1]},
                                   "quality": {"n_points": 2}}
    with pytest.raises(SchemaError, match=r"^a contrast curve has calibration_type 'contrast_curve', not "
                                          r"'dispersion'$"):
        records.ContrastCurve(params={}, calibration_type="dispersion")
    with pytest.raises(SchemaError, match=r"metadata.quality: \[1\] is not of type 'object'"):
        records.Material(params={}, quality=[1]).to_metadata()  # type: ignore[arg-type]
    material = records.Material(params={"model": "cauchy"}, description="a fit")
    rec = store.put("calibration", "m", material.to_metadata())
    assert records.Material.from_record(rec) == material
    assert records.Calibration.from_record(rec).calibration_type == "dispersion"
    with pytest.raises(InputError, match=r"^calibration:m@1 is a dispersion calibration, not a contrast "
                                         r"curve$"):
        records.ContrastCurve.from_record(rec)
