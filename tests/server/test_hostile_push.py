"""Hostile pushed bundles are refused whole; concurrent pushers lose nothing and duplicate nothing."""

from __future__ import annotations

import json
import shutil
import threading

import h5py
import numpy as np
import pytest

from labflow.server import remotes
from labflow.store import Array, Store
from labflow.store.bundle import export_bundle, import_bundle
from tests.conftest import design_meta
from tests.server.conftest import lineage
from tests.server.test_transfer import _damage_a_chunk, _state, invoke


def _external_link(b, rid, tmp_path):
    with h5py.File(tmp_path / "outside.h5", "w") as o:
        o["secret"] = np.arange(20, dtype=np.uint16).reshape(4, 5)
    g = b[f"records/{rid}/gray"]
    del g["data"]
    g["data"] = h5py.ExternalLink(str(tmp_path / "outside.h5"), "secret")


def _soft_link(b, rid, tmp_path):
    g = b[f"records/{rid}/gray"]
    g.move("data", "real")
    g["data"] = h5py.SoftLink(f"/records/{rid}/gray/real")


def _name_escaping(b, rid, tmp_path):
    b[f"records/{rid}"].attrs["name"] = "../../catalog"


def _id_clash(b, rid, tmp_path):
    """A record filed under another record's id (both in the bundle)."""
    other = next(k for k in b["records"] if k != rid)
    b[f"records/{rid}"].attrs["name"] = b[f"records/{other}"].attrs["name"]
    b[f"records/{rid}"].attrs["id"] = other


def _size_lie(b, rid, tmp_path):
    """The declaration claims ten times the rows the stored array has."""
    import json

    arrays = json.loads(b[f"records/{rid}"].attrs["arrays"])
    arrays["gray"]["shape"][0] *= 10
    b[f"records/{rid}"].attrs["arrays"] = json.dumps(arrays)


def test_hostile_bundles_pushed_are_refused_with_the_store_unchanged(tmp_path, served, store, keys):
    source = Store.create(tmp_path / "source")
    a, lay, _ = lineage(source)
    good = tmp_path / "good.h5"
    export_bundle(source, [lay.id], good)
    server = served(store)
    before = _state(store)
    for edit in (_external_link, _soft_link, _name_escaping, _id_clash, _size_lie, "chunk"):
        bad = tmp_path / "bad.h5"
        shutil.copy(good, bad)
        if edit == "chunk":
            _damage_a_chunk(bad, lay.id, "gray")
        else:
            with h5py.File(bad, "r+") as b:
                edit(b, lay.id, tmp_path)
        r = server.request("POST", "/api/bundles", keys["write"], bad.read_bytes())
        assert r.status == 400, (edit, r.body)
        assert "nothing was imported" in r.json()["error"] and "\n" not in r.json()["error"], edit
        assert _state(store) == before, edit
    assert store.verify() and store.log() == []


@pytest.mark.slow  # ~15-25 s: two rounds of eight imports, each read in its own child process
def test_eight_concurrent_pushers_of_overlapping_records(tmp_path, served, store, keys):
    """Two rounds, eight pushers at once in each, of overlapping records: in the first each pushes the
    same two records and one of its own made from them; in the second each pushes the same new record
    (equal content, so one id) and another of its own. After each round `labflow verify` passes on the
    server's store, and it holds every record once, each with its parents, and no file besides."""
    common = Store.create(tmp_path / "common")
    a, lay, _ = lineage(common)
    shared = tmp_path / "shared.h5"
    export_bundle(common, [lay.id], shared)
    (tmp_path / "w.token").write_text(keys["write"])
    server = served(store)
    remote = remotes.Remote("lab", server.url, str(tmp_path / "w.token"))
    pushers = []
    for i in range(8):
        s = Store.create(tmp_path / f"pc{i}")
        import_bundle(s, shared)
        pushers.append(s)
    expected = {a.id, lay.id}
    imported = 0

    def all_at_once(make) -> None:
        """Each pusher ``i`` makes its records with ``make(i, store)`` (the ids to push); all push at once."""
        nonlocal imported
        refs = [make(i, s) for i, s in enumerate(pushers)]
        expected.update(i for r in refs for i in r)
        barrier = threading.Barrier(8)
        outcome: dict[int, object] = {}

        def push(i: int) -> None:
            barrier.wait()
            try:
                outcome[i] = remotes.push(pushers[i], remote, refs[i])
            except Exception as e:  # noqa: BLE001 - reported by the assertion below
                outcome[i] = e

        threads = [threading.Thread(target=push, args=(i,)) for i in range(8)]
        for t in threads:
            t.start()
        for t in threads:
            t.join(300)
        assert all(isinstance(m, remotes.Moved) for m in outcome.values()) and len(outcome) == 8, outcome
        r = invoke("verify", "--store", store.root, "--json")
        assert r.exit_code == 0 and json.loads(r.stdout)["untracked"] == [], r.output
        ids = [r.id for r in store.log()]
        assert sorted(ids) == sorted(expected)  # nothing lost, nothing twice
        assert len(list(store.records_dir.rglob("*.h5"))) == len(ids)  # no orphan file
        assert all(set(r.parents) <= set(ids) for r in store.log())  # no record without its parents
        assert not list(store.tmp_dir.iterdir())
        imported += sum(len(m.imported) for m in outcome.values())  # type: ignore[union-attr]
        assert imported == len(ids)  # each record imported once

    own = [s.put("design", f"pc{i}-design", design_meta(), {"height": Array(np.full((3, 3), i * 1e-8), "m")},
                 parents=[lay.id]).id for i, s in enumerate(pushers)]
    all_at_once(lambda i, s: [own[i]])
    all_at_once(lambda i, s: [s.put("design", "second", design_meta(),
                                    {"height": Array(np.ones((4, 4)) * 1e-7, "m")}, parents=[lay.id]).id,
                              s.put("design", f"pc{i}-second", design_meta(),
                                    {"height": Array(np.full((2, 2), i * 1e-9), "m")}, parents=[own[i]]).id])
    assert len(expected) == 2 + 8 + 1 + 8
