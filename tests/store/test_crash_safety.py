"""A writer killed by SIGKILL at any moment never loses or damages a record committed before."""

from __future__ import annotations

import os
import random
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from labflow.store import Array, Store
from tests.conftest import design_meta

CHILD = Path(__file__).with_name("writer_child.py")
ROOT = Path(__file__).resolve().parents[2]


def _start(root: Path, tag: str, count: int, timeout: float = 60.0) -> subprocess.Popen:
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    proc = subprocess.Popen([sys.executable, str(CHILD), str(root), tag, str(count), str(timeout)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    assert proc.stdout.readline().strip() == "ready", proc.stderr.read()
    return proc


def _committed(output: str) -> list[tuple[str, str, int]]:
    rows = [line.split() for line in output.splitlines() if line.startswith("committed")]
    return [(r[1], r[2], int(r[3])) for r in rows]


def _check_all(root: Path, committed: list[tuple[str, str, int]]) -> None:
    sys.path.insert(0, str(CHILD.parent))
    from writer_child import content

    store = Store.open(root)  # no repair step: it must simply open
    report = store.verify()
    assert report, report.damaged
    for rid, tag, i in committed:
        rec = store.get(rid)
        np.testing.assert_array_equal(rec.read("height"), content(tag, i))
    versions = [r.version for r in store.log(name="shared-name")]
    assert len(versions) == len(set(versions))


@pytest.mark.slow
def test_sigkill_at_random_moments_never_loses_committed_records(tmp_path):
    root = tmp_path / "labstore"
    Store.create(root)
    rng = random.Random(20261212)
    committed: list[tuple[str, str, int]] = []
    kills = 0
    for attempt in range(55):
        proc = _start(root, f"w{attempt}", 1000)
        time.sleep(rng.uniform(0.0, 0.25))
        proc.send_signal(signal.SIGKILL)
        out, _ = proc.communicate()
        kills += proc.returncode == -signal.SIGKILL
        committed += _committed(out)
        if attempt % 10 == 9:
            _check_all(root, committed)
    assert kills >= 50
    assert len(committed) > 20  # kills landed after some commits, not only before the first
    _check_all(root, committed)
    # after crashes, a writer still works and the catalog rebuilds to the same records
    store = Store.open(root)
    assert not store.rebuild()
    _check_all(root, committed)
    leftovers = list((root / "tmp").glob("*.part"))
    store.put("design", "after", design_meta(), {"height": Array(np.ones((3, 3)), "m")})
    assert not any(p.exists() for p in leftovers)  # the next writer removed the dead ones' temp files


@pytest.mark.slow
def test_two_writers_at_once_both_succeed(tmp_path):
    root = tmp_path / "labstore"
    Store.create(root)
    procs = [_start(root, tag, 12) for tag in ("a", "b")]
    reads = 0
    while any(p.poll() is None for p in procs):  # a reader at the same time never waits or fails
        for rec in Store.open(root).log():
            assert rec.read("height").shape == rec.arrays["height"].shape
            reads += 1
    outs = [p.communicate(timeout=300) for p in procs]
    assert reads > 0
    assert [p.returncode for p in procs] == [0, 0], [o[1] for o in outs]
    committed = _committed(outs[0][0]) + _committed(outs[1][0])
    assert len(committed) == 24
    _check_all(root, committed)
    assert sorted(r.version for r in Store.open(root).log(name="shared-name")) == list(range(1, 25))


def test_second_writer_waits_then_fails_clearly(tmp_path):
    from labflow.errors import StoreError
    from labflow.store.lock import writer_lock

    root = tmp_path / "labstore"
    store = Store.create(root, lock_timeout_s=0.3)
    with writer_lock(root / "writer.lock"):
        t0 = time.monotonic()
        with pytest.raises(StoreError, match=r"locked by another writer \(pid \d+ .*0.3 s"):
            store.put("design", "x", design_meta(), {"height": Array(np.zeros((2, 2)), "m")})
        assert time.monotonic() - t0 >= 0.3
    assert store.log() == [] and list((root / "tmp").iterdir()) == []
