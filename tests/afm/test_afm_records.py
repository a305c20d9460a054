"""AFM records on the real files: the vendor file is read once and stored once per ingest (an
``afm_source`` parent of its channels' ``afm_scan`` records), level steps do not copy it, bundles
carry it, and values are float32 unless the file's precision needs float64."""

from __future__ import annotations

import builtins
import hashlib
from pathlib import Path

import numpy as np
import pytest

from labflow.afm.precision import needs_float64, storage_precision
from labflow.io.afm import read_afm
from labflow.recipes._runtime.runner import run_recipe
from labflow.store import Store
from labflow.store.bundle import export_bundle, import_bundle

NID = 256 * 256  # nid-1.nid: 8 images of 256 x 256 (README of ../shared/data)


def _store_bytes(store: Store) -> int:
    return sum(f.stat().st_size for f in store.root.rglob("*") if f.is_file())


def _ingest(store: Store, path: Path, channel: str = "all"):
    return run_recipe(store, "afm.ingest", {"files": [str(path)], "channel": channel}).outputs


def test_nid_ingest_and_a_level_step_store_the_file_once(store, shared_data):
    src = shared_data / "afm" / "nid-1.nid"
    size = src.stat().st_size
    before = _store_bytes(store)
    outputs = _ingest(store, src)
    (source,) = [r for r in outputs if r.kind == "afm_source"]
    scans = [r for r in outputs if r.kind == "afm_scan"]
    assert len(scans) == 8
    z = next(r for r in scans if r.metadata["channel"] == "Forward Z-Axis")
    (levelled,) = run_recipe(store, "afm.level", {"scan": z.id, "steps": ["plane"]}).outputs
    growth = _store_bytes(store) - before
    # the brief's bound: the file at most twice (here once) plus every channel as float32
    assert growth <= 2 * size + 8 * NID * 4, growth
    # exactly one record holds the file's bytes, and nothing else holds a copy
    holders = [(r.kind, n) for r in store.log() for n, a in r.arrays.items() if a.shape == (size,)]
    assert holders == [("afm_source", "file")]
    digest = hashlib.sha256(src.read_bytes()).hexdigest()
    assert source.read("file").tobytes() == src.read_bytes()
    assert source.metadata["sha256"] == source.arrays["file"].sha256 == digest
    assert source.metadata["size_bytes"] == size and source.metadata["format"] == "nid"
    for rec in scans + [levelled]:
        assert rec.metadata["source"]["sha256"] == digest  # exact provenance in every channel record
    assert all(r.parents == (source.id,) for r in scans) and levelled.parents == (z.id,)
    assert set(levelled.arrays) == {"height"} and levelled.arrays["height"].dtype == z.arrays["height"].dtype


def test_the_reader_reads_the_file_once(store, shared_data, monkeypatch):
    src = (shared_data / "afm" / "nid-1.nid").resolve()
    reads, opens = [], []
    read_bytes, real_open = Path.read_bytes, builtins.open

    def counting_read_bytes(self):
        data = read_bytes(self)
        if self.resolve() == src:
            reads.append(len(data))
        return data

    def counting_open(file, *args, **kwargs):
        if isinstance(file, (str, Path)) and Path(file).resolve() == src:
            opens.append(file)
        return real_open(file, *args, **kwargs)

    monkeypatch.setattr(Path, "read_bytes", counting_read_bytes)
    monkeypatch.setattr(builtins, "open", counting_open)
    _ingest(store, src)
    assert reads == [src.stat().st_size] and opens == []


@pytest.mark.parametrize("name, dtypes", [
    # Nanoscope 16-bit counts: float32 holds every level
    ("di-3.di", {"ZSensor": "<f4", "Height": "<f4", "AmplitudeError": "<f4", "Phase": "<f4"}),
    # Nanosurf 32-bit counts: Z at ~1 fm per count needs float64; friction (2.3e-9 per count at
    # most 0.02) does not
    ("nid-1.nid", {"Forward Z-Axis": "<f8", "Forward Friction force": "<f4"}),
])
def test_values_are_the_vendor_values_at_the_precision_the_file_needs(store, shared_data, name, dtypes):
    src = shared_data / "afm" / name
    vendor = {c.name: c.data for c in read_afm(src).channels}
    scans = {r.metadata["channel"]: r for r in _ingest(store, src) if r.kind == "afm_scan"}
    for channel, dtype in dtypes.items():
        rec = scans[channel]
        (array,) = rec.arrays
        stored, want = rec.read(array), vendor[channel]
        assert rec.arrays[array].dtype == dtype
        if dtype == "<f4":  # the nearest float32 of each vendor value: within 2**-24 relative
            assert np.array_equal(stored, want.astype(np.float32))
            assert np.all(np.abs(stored - want) <= 2.0 ** -24 * np.abs(want))
            assert np.unique(stored).size == np.unique(want).size  # no level merged
        else:
            assert np.array_equal(stored, want)


def test_a_bundle_of_a_levelled_scan_carries_its_vendor_file(store, shared_data, tmp_path):
    src = shared_data / "afm" / "di-3.di"
    scan = next(r for r in _ingest(store, src, channel="") if r.metadata.get("channel") == "Height")
    (levelled,) = run_recipe(store, "afm.level", {"scan": scan.id}).outputs
    export_bundle(store, [levelled.id], tmp_path / "b.h5")
    other = Store.create(tmp_path / "other")
    imported, _ = import_bundle(other, tmp_path / "b.h5")
    (source,) = other.log(kind="afm_source")
    assert source.id in imported and source.read("file").tobytes() == src.read_bytes()
    assert other.get(levelled.id).metadata["source"]["sha256"] == source.metadata["sha256"]
    assert other.verify() and store.verify()


def test_precision_rule_on_known_sources():
    rng = np.random.default_rng(3)
    counts16 = rng.integers(-2**15, 2**15, (64, 64))
    step = 4.81331e-06 / 2**16
    assert storage_precision(-2.4e-6 + (counts16 + 2**15) * step).dtype == np.float32
    # consecutive 32-bit counts (as a smooth surface has them) of a 4.8 um range: 1.1 fm apart
    counts32 = 2**31 + 2**30 + np.arange(64 * 64).reshape(64, 64)
    assert storage_precision(-2.4e-6 + counts32 * (4.8e-6 / 2**32)).dtype == np.float64
    f32 = rng.normal(size=(64, 64)).astype(np.float32).astype(np.float64)
    assert storage_precision(f32).dtype == np.float32  # float32 data stored as such: exact
    assert needs_float64(rng.normal(size=(64, 64)))  # float64 values that float32 cannot keep apart
    assert needs_float64(np.array([1.0, 1e39])) and needs_float64(np.array([0.0, 1e-40]))
    assert not needs_float64(np.array([np.nan, 0.0, 1.0])) and not needs_float64(np.full(3, np.nan))
