"""Every record is validated on write; rejections name kind, field path and problem; old versions load."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest

from labflow.errors import SchemaError
from labflow.store import Array, SchemaRegistry, Store
from tests.conftest import design_meta

H = {"height": Array(np.zeros((2, 2)), "m")}


@pytest.mark.parametrize("meta, arrays, pattern", [
    ({"wavelengths_m": [5e-7], "polarity": "height"}, H,
     r"design record rejected: metadata: 'pitch_m' is a required"),
    (design_meta(pitch_m=[1e-6]), H, r"design record rejected: metadata\.pitch_m: .* is too short"),
    (design_meta(pitch_m=[1e-6, -1.0]), H, r"metadata\.pitch_m\[1\]: -1.0 is less than or equal"),
    (design_meta(polarity="up"), H, r"metadata\.polarity: 'up' is not one of \['depth', 'height'\]"),
    (design_meta(colour="red"), H,
     r"Additional properties are not allowed \('colour' was unexpected\)"),
    (design_meta(), {}, r"design record rejected: array 'height' is required"),
    (design_meta(), {"height": Array(np.zeros((2, 2)), "nm")},
     r"array 'height' has units 'nm', allowed \['m'\]"),
    (design_meta(), {"height": Array(np.zeros(4), "m")}, r"array 'height' has 1 dimensions, allowed \[2\]"),
    (design_meta(), {"height": Array(np.zeros((2, 2), int), "m")}, r"array 'height' has dtype kind 'i'"),
    (design_meta(), {**H, "colour": Array(np.zeros(2), "1")}, r"array 'colour' is not part of a design"),
    (design_meta(), {"height": Array(np.array([[0.0, np.nan]]), "m")},
     r"'height' holds NaN or Inf \(first at index \(0, 1\)\)"),
    (design_meta(), {"height": Array(np.array([[np.inf, 0.0]]), "m")}, r"holds NaN or Inf"),
])
def test_rejections_name_the_field_and_store_nothing(store, meta, arrays, pattern):
    with pytest.raises(SchemaError, match=pattern):
        store.put("design", "lens", meta, arrays)
    assert store.log() == []
    assert list(store.tmp_dir.iterdir()) == []


def test_unknown_kind_suggests_the_close_one(store):
    with pytest.raises(SchemaError, match="unknown record kind 'desing'; did you mean 'design'"):
        store.put("desing", "x", {}, {})


def test_nan_in_a_tile_is_refused(store):
    with pytest.raises(SchemaError, match="holds NaN"):
        with store.writer("design", "big", design_meta()) as w:
            sink = w.create_array("height", (10, 10), np.float32, "m")
            sink[0:5] = np.zeros((5, 10))
            sink[5:10] = np.full((5, 10), np.nan)
    assert store.log() == [] and list(store.tmp_dir.iterdir()) == []


def test_every_kind_has_a_valid_schema_with_units_rules():
    reg = SchemaRegistry()
    assert set(reg.kinds) >= {"design", "layout", "afm_scan", "psf_capture", "calibration",
                              "litho_model", "dataset", "run"}
    import jsonschema

    for kind in reg.kinds:
        schema = reg.current(kind)
        assert schema.version >= 1
        jsonschema.Draft202012Validator.check_schema(schema.metadata)
        for rule in schema.arrays.values():
            assert rule.units is None or all(isinstance(u, str) for u in rule.units)


def test_older_schema_version_loads_through_its_migration(tmp_path):
    """A record written under v1 of a kind reads back, migrated, once v2 is current."""
    from labflow.store.schema import _FILE

    src = SchemaRegistry().current("design").path
    v1_dir, v2_dir = tmp_path / "v1", tmp_path / "v2"
    v1_dir.mkdir()
    for path in src.parent.glob("*.json"):
        if _FILE.match(path.name):
            shutil.copy(path, v1_dir)
    shutil.copytree(v1_dir, v2_dir)
    v2 = json.loads(src.read_text())
    v2["x-labflow"]["version"] = 2
    v2["title"] = "labflow design record, schema version 2"
    props = v2["properties"]
    props["wavelength_range_m"] = {"type": "array", "items": {"type": "number"}, "minItems": 2,
                                   "maxItems": 2}
    v2["required"].append("wavelength_range_m")
    (v2_dir / "design.v2.json").write_text(json.dumps(v2))

    def v1_to_v2(meta):
        wl = meta["wavelengths_m"]
        return {**meta, "wavelength_range_m": [min(wl), max(wl)]}

    old = Store.create(tmp_path / "labstore", schemas=SchemaRegistry((v1_dir,)))
    rec = old.put("design", "lens", design_meta(wavelengths_m=[450e-9, 650e-9]), H)
    assert rec.schema_version == 1

    new = Store.open(tmp_path / "labstore",
                     schemas=SchemaRegistry((v2_dir,), migrations={("design", 1): v1_to_v2}))
    got = new.get(rec.id)
    assert got.schema_version == 1
    assert got.metadata["wavelength_range_m"] == [450e-9, 650e-9]
    assert new.verify()  # migration happens on read; the stored record is unchanged
    with pytest.raises(SchemaError, match="wavelength_range_m"):
        new.put("design", "lens2", design_meta(), H)

    no_migration = Store.open(tmp_path / "labstore", schemas=SchemaRegistry((v2_dir,)))
    with pytest.raises(SchemaError, match="no migration of design records from schema v1 to v2"):
        no_migration.get(rec.id)
