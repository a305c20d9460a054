"""What import_bundle reports as imported is what it stored, even when another writer stored some first."""

from __future__ import annotations

import numpy as np

from labflow.store import Array, Store
from labflow.store.bundle import export_bundle, import_bundle
from tests.conftest import design_meta


def test_records_another_writer_stored_meanwhile_count_as_present(tmp_path, store, monkeypatch):
    a = store.put("design", "lens", design_meta(), {"height": Array(np.ones((3, 4)) * 1e-7, "m")})
    b = store.put("design", "lens2", design_meta(), {"height": Array(np.ones((2, 2)) * 1e-7, "m")},
                  parents=[a.id])
    export_bundle(store, [a.id], tmp_path / "first.h5")
    export_bundle(store, [b.id], tmp_path / "both.h5")
    target = Store.create(tmp_path / "target")
    commit = target.commit_files
    calls = []

    def another_writer_commits_first(staged, *args):
        if not calls:  # after this import's checks, before its commit, another import stores `a`
            calls.append(1)
            import_bundle(target, tmp_path / "first.h5")
        return commit(staged, *args)

    monkeypatch.setattr(target, "commit_files", another_writer_commits_first)
    assert import_bundle(target, tmp_path / "both.h5") == ([b.id], [a.id])
    assert [r.id for r in target.log()] == [a.id, b.id] and target.verify()
