"""Values the AFM and capture record kinds derive, and the objects their ingest recipes build."""

from __future__ import annotations

import numpy as np
import pytest

from labflow.errors import InputError
from labflow.records import AfmScan, Source

HEIGHTS = np.array([[1e-7, -2e-7], [3e-7, 0.0]], np.float32)


def _scan(store, name, registration):
    scan = AfmScan(pitch_m=(1e-6, 1e-6), channel="Height", z_unit="m", source=Source("s.gwy", "0" * 64),
                   registration=registration)
    rec = store.put("afm_scan", name, scan.to_metadata(),
                    {"height": scan.grid_array("height", HEIGHTS, "m"),
                     "valid": scan.grid_array("valid", np.ones((2, 2), bool), "1")})
    return AfmScan.from_record(rec)


def test_a_scan_registered_with_polarity_minus_one_enters_its_layout_negated(store):
    """A resist master is the negative of what the layout writes: its pits are the written depth, so
    registration finds polarity −1 and the heights that train a litho model are the scan's negated."""
    master = _scan(store, "master", {"layout": "x", "polarity": -1})
    assert master.layout_sign == -1
    np.testing.assert_array_equal(master.layout_heights(), -HEIGHTS)
    assert master.layout_heights().dtype == np.float32
    replica = _scan(store, "replica", {"layout": "x", "polarity": 1})
    assert replica.layout_sign == 1
    np.testing.assert_array_equal(replica.layout_heights(), HEIGHTS)
    older = _scan(store, "older", {"layout": "x"})   # registered before polarity was recorded
    assert older.layout_sign == 1


def test_a_scan_not_registered_has_no_layout_sense(store):
    raw = _scan(store, "raw", None)
    with pytest.raises(InputError, match=r"^afm_scan:raw@1 is not registered to a layout; run `labflow afm "
                                         r"register` first$"):
        raw.layout_heights()
