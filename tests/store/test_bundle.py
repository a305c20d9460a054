"""A bundle carries records, ancestors and schemas to another store; ids survive the trip."""

from __future__ import annotations

import h5py
import numpy as np
import pytest

from labflow.errors import InputError
from labflow.store import Array, Store
from labflow.store.bundle import export_bundle, import_bundle
from tests.conftest import design_meta


def _lineage(store):
    height = np.random.default_rng(0).random((40, 50)) * 1e-6
    a = store.put("design", "lens", design_meta(), {"height": Array(height, "m", pitch=(1e-6, 1e-6))})
    lay = store.put("layout", "lens", {"pitch_m": [1e-6, 1e-6], "levels": 1024, "polarity": "depth"},
                    {"gray": Array(np.arange(20, dtype=np.uint16).reshape(4, 5), "1")}, parents=[a.id])
    other = store.put("design", "unrelated", design_meta(), {"height": Array(np.zeros((2, 2)), "m")})
    return a, lay, other


def test_round_trip_keeps_ids_arrays_lineage(tmp_path, store):
    a, lay, other = _lineage(store)
    ids = export_bundle(store, [lay.ref], tmp_path / "b.h5")
    assert ids == [a.id, lay.id]  # ancestors come along, parents first; unrelated records do not
    with h5py.File(tmp_path / "b.h5") as b:
        assert b.attrs["format"] == "labflow-bundle"
        assert set(b["schemas"].attrs) == {"design.v1", "layout.v1"}
    target = Store.create(tmp_path / "other")
    imported, present = import_bundle(target, tmp_path / "b.h5")
    assert imported == ids and present == []
    got = target.get(lay.id)
    assert got.parents == (a.id,)
    np.testing.assert_array_equal(got.read("gray"), lay.read("gray"))
    assert got.arrays["gray"] == lay.arrays["gray"]
    assert got.created == lay.created
    assert target.verify()
    assert import_bundle(target, tmp_path / "b.h5") == ([], ids)


def test_damaged_bundle_is_refused_and_nothing_imported(tmp_path, store):
    _, lay, _ = _lineage(store)
    export_bundle(store, [lay.ref], tmp_path / "b.h5")
    with h5py.File(tmp_path / "b.h5", "r+") as b:
        b[f"records/{lay.id}/gray/data"][0, 0] = 999
    target = Store.create(tmp_path / "other")
    with pytest.raises(InputError, match=r"does not match its id; nothing was imported"):
        import_bundle(target, tmp_path / "b.h5")
    assert target.log() == []


def test_not_a_bundle(tmp_path, store):
    (tmp_path / "x.h5").write_bytes(b"nope")
    with pytest.raises(InputError, match="is not an HDF5 file"):
        import_bundle(store, tmp_path / "x.h5")
    with h5py.File(tmp_path / "y.h5", "w"):
        pass
    with pytest.raises(InputError, match="is not a labflow bundle"):
        import_bundle(store, tmp_path / "y.h5")
