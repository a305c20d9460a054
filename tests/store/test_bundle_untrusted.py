"""A bundle is untrusted input: only declared arrays and attributes come in, by value, all or nothing."""

from __future__ import annotations

import json
import multiprocessing
import random
import sys

import h5py
import numpy as np
import pytest

from labflow.errors import InputError, LabflowError
from labflow.store import Array, Store
from labflow.store.bundle import export_bundle, import_bundle, stage_bundle
from tests.conftest import design_meta


def _lineage(store, n_children=2):
    a = store.put("design", "lens", design_meta(),
                  {"height": Array(np.random.default_rng(0).random((6, 7)) * 1e-6, "m",
                                   pitch=(1e-6, 1e-6))})
    children = [store.put("layout", f"lens{i}", {"pitch_m": [1e-6, 1e-6], "levels": 1024,
                                                 "polarity": "depth"},
                          {"gray": Array(np.arange(12, dtype=np.uint16).reshape(3, 4) + i, "1")},
                          parents=[a.id]) for i in range(n_children)]
    return [a, *children]


@pytest.fixture()
def bundle(tmp_path, store):
    recs = _lineage(store)
    path = tmp_path / "b.h5"
    export_bundle(store, [r.ref for r in recs[1:]], path)
    return path, recs


@pytest.fixture()
def target(tmp_path):
    return Store.create(tmp_path / "target")


def _refused(target, path, match, stage=stage_bundle):
    """The bundle is refused in one line with nothing stored (checked in-process: the child process
    that import_bundle reads bundles in runs this same stage_bundle; see the tests further down)."""
    with pytest.raises(InputError, match=match) as info:
        stage(target, path)
    assert "\n" not in str(info.value)
    assert target.log() == []
    assert not list((target.root / "tmp").glob("*.part"))
    assert not list((target.root / "records").rglob("*.h5"))
    return str(info.value)


def _last(path):
    with h5py.File(path, "r") as b:
        return json.loads(b.attrs["order"])[-1]


def test_external_link_is_refused(bundle, target, tmp_path):
    path, recs = bundle
    with h5py.File(tmp_path / "outside.h5", "w") as o:
        o["secret"] = np.arange(12, dtype=np.uint16).reshape(3, 4)
    with h5py.File(path, "r+") as b:
        g = b[f"records/{recs[-1].id}/gray"]
        del g["data"]
        g["data"] = h5py.ExternalLink(str(tmp_path / "outside.h5"), "secret")
    _refused(target, path, "is an external link to .*outside.h5:secret")


def test_soft_link_is_refused(bundle, target):
    path, recs = bundle
    with h5py.File(path, "r+") as b:
        g = b[f"records/{recs[-1].id}/gray"]
        g.move("data", "real")
        g["data"] = h5py.SoftLink(f"/records/{recs[-1].id}/gray/real")
    _refused(target, path, "gray/data is a soft link")


def test_dangling_soft_link_in_last_record_imports_nothing(bundle, target):
    path, recs = bundle
    with h5py.File(path, "r+") as b:
        g = b[f"records/{recs[-1].id}/gray"]
        del g["data"]
        g["data"] = h5py.SoftLink("/nowhere")
    _refused(target, path, "gray/data is a soft link")


def test_external_raw_storage_is_refused(bundle, target, tmp_path):
    path, recs = bundle
    raw = tmp_path / "raw.bin"
    raw.write_bytes((np.arange(12, dtype="<u2") + 1).tobytes())
    with h5py.File(path, "r+") as b:
        g = b[f"records/{recs[-1].id}/gray"]
        del g["data"]
        g.create_dataset("data", shape=(3, 4), dtype="<u2", external=[(str(raw), 0, 24)])
    _refused(target, path, "keeps its data in external file")


def test_virtual_dataset_is_refused(bundle, target, tmp_path):
    path, recs = bundle
    with h5py.File(tmp_path / "src.h5", "w") as o:
        o["secret"] = np.arange(12, dtype=np.uint16).reshape(3, 4)
    with h5py.File(path, "r+") as b:
        g = b[f"records/{recs[-1].id}/gray"]
        del g["data"]
        layout = h5py.VirtualLayout(shape=(3, 4), dtype="<u2")
        layout[:] = h5py.VirtualSource(str(tmp_path / "src.h5"), "secret", shape=(3, 4))
        g.create_virtual_dataset("data", layout)
    _refused(target, path, "is a virtual dataset")


@pytest.mark.parametrize("where", ["record", "array", "root"])
def test_undeclared_objects_are_refused(bundle, target, where):
    path, recs = bundle
    with h5py.File(path, "r+") as b:
        group = {"record": b[f"records/{recs[-1].id}"], "array": b[f"records/{recs[-1].id}/gray"],
                 "root": b}[where]
        group["smuggled"] = np.arange(3)
    _refused(target, path, "undeclared object.*'smuggled'")


@pytest.mark.parametrize("name", ["../../x", "evil:x@1", "", "x" * 5000, "a\x1bb"])
def test_bad_names_are_refused_as_put_refuses_them(bundle, target, name):
    path, recs = bundle
    with h5py.File(path, "r+") as b:
        b[f"records/{recs[-1].id}"].attrs["name"] = name
    _refused(target, path, "record rejected: name .* must be 1-128")


@pytest.mark.parametrize("created", ["yesterday", "2026-13-45T00:00:00+00:00", "2026-12-01T00:00:00"])
def test_bad_created_is_refused(bundle, target, created):
    path, recs = bundle
    with h5py.File(path, "r+") as b:
        b[f"records/{recs[-1].id}"].attrs["created"] = created
    _refused(target, path, "created .*(is not an ISO 8601 time|has no time zone)")


@pytest.mark.parametrize("shape", [[10**12, 10**12], [4, 3], [3, 4, 1]])
def test_declared_shape_must_match_the_stored_data(bundle, target, shape):
    path, recs = bundle
    with h5py.File(path, "r+") as b:
        entry = b[f"records/{recs[-1].id}"]
        arrays = json.loads(entry.attrs["arrays"])
        arrays["gray"]["shape"] = shape
        entry.attrs["arrays"] = json.dumps(arrays)
    _refused(target, path, r"gray/data has shape \[3, 4\], declared")


@pytest.mark.parametrize("edit", [
    lambda b: b.attrs.__delitem__("order"),
    lambda b: b.attrs.__setitem__("order", json.dumps(["0" * 64])),
    lambda b: b.attrs.__setitem__("order", "[not json"),
    lambda b: b.attrs.__setitem__("order", json.dumps({"a": 1})),
    lambda b: b.attrs.__setitem__("bundle_format", 7),
    lambda b: b.attrs.__setitem__("bundle_format", "one"),
    lambda b: b.__delitem__("records"),
    lambda b: b[f"records/{json.loads(b.attrs['order'])[-1]}"].attrs.__delitem__("name"),
    lambda b: b[f"records/{json.loads(b.attrs['order'])[-1]}"].attrs.__setitem__("arrays", "[1]"),
    lambda b: b[f"records/{json.loads(b.attrs['order'])[-1]}"].attrs.__setitem__("metadata", "{"),
    lambda b: b[f"records/{json.loads(b.attrs['order'])[-1]}"].attrs.__setitem__("parents", "7"),
], ids=["no-order", "unknown-id", "bad-json", "order-not-list", "format-7", "format-str",
        "no-records", "no-name", "arrays-not-dict", "metadata-bad-json", "parents-not-list"])
def test_malformed_structure_is_one_line(bundle, target, edit):
    path, _ = bundle
    with h5py.File(path, "r+") as b:
        edit(b)
    _refused(target, path,
             r"(@order|bundle.format|lacks 'records'|@name|arrays is not|@metadata|parents is not)")


def test_records_left_out_of_order_are_refused(bundle, target):
    path, _ = bundle
    with h5py.File(path, "r+") as b:
        b.attrs["order"] = json.dumps(json.loads(b.attrs["order"])[:-1])
    _refused(target, path, "not listed")


def test_parent_in_neither_bundle_nor_store(bundle, target):
    path, recs = bundle
    with h5py.File(path, "r+") as b:
        b.attrs["order"] = json.dumps(json.loads(b.attrs["order"])[1:])
        del b[f"records/{recs[0].id}"]
    _refused(target, path, "parent [0-9a-f]{12} is in neither the bundle nor the store")


CRASHING_READER = (
    "import json, os, signal, sys; r = json.load(sys.stdin); "
    "open(os.path.join(r['root'], 'tmp', r['prefix'] + '0.part'), 'w').write('half a record'); "
    "os.kill(os.getpid(), signal.SIGSEGV)")


def test_a_crash_of_the_reader_leaves_the_store_untouched(bundle, target, monkeypatch):
    """A reader that writes a temporary file and then dies as a segfaulting HDF5 read does."""
    from labflow.store import bundle as bundle_module

    path, _ = bundle
    monkeypatch.setattr(bundle_module, "READER", [sys.executable, "-c", CRASHING_READER])
    message = _refused(target, path, "crashed", stage=import_bundle)
    assert "nothing was imported" in message


def test_refusal_through_the_child_process(bundle, target):
    path, recs = bundle
    with h5py.File(path, "r+") as b:
        b[f"records/{recs[-1].id}"].attrs["name"] = "../../x"
    _refused(target, path, r"record .*: .*name '\.\./\.\./x'.*nothing was imported",
             stage=import_bundle)


def test_cli_malformed_bundle_is_one_line_exit_2(bundle, target):
    from typer.testing import CliRunner

    from labflow.cli import app

    path, _ = bundle
    with h5py.File(path, "r+") as b:
        b.attrs["order"] = "[not json"
    result = CliRunner().invoke(app, ["import-bundle", str(path), "--store", str(target.root)])
    assert result.exit_code == 2
    assert result.output.count("\n") == 1 and "order" in result.output, result.output
    assert target.log() == []


def test_import_of_an_intact_bundle_is_one_transaction_with_ids_kept(bundle, target):
    path, recs = bundle
    imported, present = import_bundle(target, path)
    assert sorted(imported) == sorted(r.id for r in recs) and present == []
    assert target.verify()
    for r in recs:
        got = target.get(r.id)
        assert (got.ref, got.created, got.arrays) == (r.ref, r.created, r.arrays)


def _snapshot(store):
    return sorted((r.id, r.ref) for r in store.log())


def _flip_outcome(target: Store, bad, recs, expected) -> str:
    """Stage one damaged bundle (in a forked child): "refused", "identical", or what went wrong."""
    try:
        staged = stage_bundle(target, bad)
    except LabflowError as e:
        return "refused" if "\n" not in str(e) else f"a message of several lines: {e}"
    except Exception as e:  # noqa: BLE001 - the fuzz reports any other exception as a failure
        return f"{type(e).__name__}: {e}"
    # what would be committed: the same records, each file's arrays equal to the original's
    if sorted((h["id"], h["kind"], h["name"], h["created"]) for h, _ in staged) != expected:
        return "imported records that differ from the originals"
    for header, tmp in staged:
        original = next(r for r in recs if r.id == header["id"])
        if header["arrays"] != {n: a.to_json() for n, a in original.arrays.items()}:
            return f"imported {header['id'][:12]} with other array headers"
        with h5py.File(tmp, "r") as f:
            for name in original.arrays:
                if not np.array_equal(f[f"entry/{name}/data"][()], original.read(name)):
                    return f"imported {header['id'][:12]} with other data in {name}"
        tmp.unlink()
    return "identical"


def _in_child(queue, *args) -> None:
    queue.put(_flip_outcome(*args))


@pytest.mark.slow
def test_bundle_fuzz_single_byte_flips(bundle, tmp_path):
    """Hundreds of single-byte flips: each is refused in one line, or imports records identical to the
    originals; never a traceback, never a partial import, no temporary file left.

    Each flip is staged in a forked child through the same stage-then-commit that import_bundle's
    reader process runs, so that hundreds take seconds; a child that does not finish in 10 s stands
    for the HDF5 library hanging on the damaged file, which import_bundle's read timeout turns into
    a refusal (tested below).
    """
    path, recs = bundle
    expected = sorted((r.id, r.kind, r.name, r.created) for r in recs)
    data = path.read_bytes()
    rng = random.Random(15)
    positions = sorted(rng.sample(range(len(data)), min(250, len(data))))
    outcomes = {"refused": 0, "identical": 0, "hung": 0}
    target = Store.create(tmp_path / "s")
    bad = tmp_path / "flip.h5"
    fork = multiprocessing.get_context("fork")
    for pos in positions:
        flipped = bytearray(data)
        flipped[pos] ^= 1 << rng.randrange(8)
        bad.write_bytes(flipped)
        queue = fork.Queue()
        child = fork.Process(target=_in_child, args=(queue, target, bad, recs, expected))
        child.start()
        child.join(10)
        if child.is_alive():
            child.kill()
            child.join()
            outcome = "hung"
            for part in (target.root / "tmp").glob("*.part"):  # what the reader's timeout removes
                part.unlink()
        else:
            outcome = queue.get(timeout=5) if child.exitcode == 0 else f"child died ({child.exitcode})"
        assert outcome in outcomes, (pos, outcome)
        outcomes[outcome] += 1
        assert not list((target.root / "tmp").glob("*.part")), pos
    assert target.log() == [] and not list((target.root / "records").rglob("*.h5"))
    assert outcomes["refused"] > 0 and sum(outcomes.values()) == len(positions)
    print(outcomes)


def test_a_hanging_reader_is_given_up_in_one_line(bundle, target, monkeypatch):
    """The HDF5 library can loop forever on a damaged file: the child's read is then given up."""
    import labflow.store.bundle as bundle_module

    path, _ = bundle
    monkeypatch.setattr(bundle_module, "READER", [sys.executable, "-c", "import time; time.sleep(30)"])
    monkeypatch.setattr(bundle_module, "read_timeout_s", lambda size: 0.5)
    with pytest.raises(InputError, match=r"did not finish in 0 s .* nothing was imported"):
        import_bundle(target, path)
    assert target.log() == [] and not list((target.root / "tmp").glob("*.part"))


def test_export_refuses_existing_file_and_folder(store, tmp_path):
    recs = _lineage(store, 1)
    out = tmp_path / "b.h5"
    out.write_bytes(b"keep me")
    with pytest.raises(InputError, match="--force"):
        export_bundle(store, [recs[-1].ref], out)
    assert out.read_bytes() == b"keep me"
    with pytest.raises(InputError, match="folder"):
        export_bundle(store, [recs[-1].ref], tmp_path)
    with pytest.raises(InputError, match="is not a labflow bundle"):  # --force replaces only a bundle
        export_bundle(store, [recs[-1].ref], out, force=True)
    assert out.read_bytes() == b"keep me"
    out.unlink()
    export_bundle(store, [recs[0].ref], out)
    export_bundle(store, [recs[-1].ref], out, force=True)
    assert h5py.is_hdf5(out)
    assert [p.name for p in tmp_path.iterdir() if p.suffix == ".part"] == []


def test_failed_export_leaves_no_part_file(store, tmp_path, monkeypatch):
    recs = _lineage(store, 1)
    from labflow.store import h5layout

    def fail(path):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(h5layout, "fsync_file", fail)
    with pytest.raises(LabflowError, match="(?i)no space left"):
        export_bundle(store, [recs[-1].ref], tmp_path / "b.h5")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["labstore"]


def test_portable_export_uses_gzip(store, tmp_path):
    recs = _lineage(store, 1)
    export_bundle(store, [recs[-1].ref], tmp_path / "b.h5", portable=True)
    with h5py.File(tmp_path / "b.h5") as b:
        for rid in json.loads(b.attrs["order"]):
            entry = b[f"records/{rid}"]
            for name in json.loads(entry.attrs["arrays"]):
                assert entry[name]["data"].compression == "gzip"
    target = Store.create(tmp_path / "t")
    assert sorted(import_bundle(target, tmp_path / "b.h5")[0]) == sorted(r.id for r in recs)


def test_cli_export_refuses_to_overwrite_and_init_refuses_unknown_codec(store, tmp_path):
    from typer.testing import CliRunner

    from labflow.cli import app

    recs = _lineage(store, 1)
    out = tmp_path / "b.h5"
    out.write_bytes(b"keep me")
    run = CliRunner().invoke
    result = run(app, ["export-bundle", recs[-1].ref, "-o", str(out), "--store", str(store.root)])
    assert result.exit_code == 2 and "--force" in result.output and out.read_bytes() == b"keep me"
    result = run(app, ["export-bundle", recs[-1].ref, "-o", str(out), "--force", "--portable",
                       "--store", str(store.root)])  # --force replaces only a labflow bundle
    assert result.exit_code == 2 and "is not a labflow bundle" in result.output
    assert out.read_bytes() == b"keep me"
    out.unlink()
    assert run(app, ["export-bundle", recs[0].ref, "-o", str(out), "--store", str(store.root)]).exit_code == 0
    result = run(app, ["export-bundle", recs[-1].ref, "-o", str(out), "--force", "--portable",
                       "--store", str(store.root)])
    assert result.exit_code == 0 and h5py.is_hdf5(out)
    result = run(app, ["init", "--store", str(tmp_path / "new"), "--codec", "zip"])
    assert result.exit_code == 2 and result.output.strip().count("\n") == 0
    assert "blosc2-lz4, gzip" in result.output and not (tmp_path / "new").exists()
