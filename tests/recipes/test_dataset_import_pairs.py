"""dataset.import-pairs: the real registered tiles, optionally one process condition only."""

from __future__ import annotations

import pytest

from labflow.errors import InputError
from labflow.recipes._runtime.runner import run_recipe
from labflow.store import Store


def test_a_scan_pattern_imports_one_process_condition(tmp_path, shared_data):
    store = Store.create(tmp_path / "labstore")
    folder = str(shared_data / "litho_pairs" / "registered")
    (dataset,) = run_recipe(store, "dataset.import-pairs", {"folder": folder, "scans": "FOV[1-4]*"}).outputs
    scans = {pair["scan"] for pair in dataset.metadata["pairs"]}
    # samples 1-4: 16 raw scans of 4 tiles each (the data README); samples 6 and 7 are left out
    assert dataset.arrays["inputs"].shape == (64, 256, 256) and len(scans) == 16
    assert all(scan[3] in "1234" for scan in scans)
    before = [r.id for r in store.log()]
    with pytest.raises(InputError, match="no scan .* matches scans='FOV9\\*'; its scans are FOV11, FOV12"):
        run_recipe(store, "dataset.import-pairs", {"folder": folder, "scans": "FOV9*"})
    assert [r.id for r in store.log()] == before  # the refused import stored nothing
