"""`--force` replaces only a package labflow wrote, only once the new one is complete, folder and zip as one.

The SIGKILL tests run an export in a forked process that kills itself (SIGKILL: nothing runs after it)
at one moment of the export: while the PNG is written, while the zip is written, at the commit
point, between each of the four renames and before the transaction folder is removed. After
each, verify must refuse a half-replaced pair or accept a consistent one, and recovery (the next
export) must leave the folder and zip both old or both new, with no hidden folder left.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from labflow.cli import app
from labflow.errors import InputError
from labflow.handoff.package import ExportOptions, export_package
from labflow.handoff.swap import recover, zip_manifest_bytes
from labflow.handoff.verify import verify_package
from labflow.store import Array, Store
from tests.handoff.conftest import LAYOUTS, source


def invoke(*args):
    return CliRunner().invoke(app, [str(a) for a in args])


def _tree(path: Path) -> dict[str, bytes]:
    return {str(p.relative_to(path)): p.read_bytes() for p in sorted(path.rglob("*")) if p.is_file()}


@pytest.fixture()
def store(tmp_path):
    s = Store.create(tmp_path / "labstore")
    gray = (np.add.outer(np.arange(9), np.arange(11)) % 5).astype(np.uint16)
    s.put("layout", "ramp", {"pitch_m": [1e-6, 1e-6], "levels": 5, "polarity": "depth"},
          {"gray": Array(gray, "1", pitch=(1e-6, 1e-6))})
    return s


def _export(store, out, *extra):
    return invoke("handoff", "export", "layout:ramp", "--format", "tiff", "-o", out, "--store", store.root,
                  *extra)


def _one_line_refusal(res, *words):
    assert res.exit_code == 2, res.output
    assert len(res.stderr.strip().splitlines()) == 1 and "Traceback" not in res.output, res.output
    for w in words:
        assert w in res.stderr, res.stderr


def test_force_never_replaces_the_store_a_folder_holding_it_or_a_users_folder(store, tmp_path):
    before = _tree(store.root)
    _one_line_refusal(_export(store, store.root, "--force"), "store")
    _one_line_refusal(_export(store, tmp_path, "--force"), "store")  # a parent of the store
    assert _tree(store.root) == before
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "thesis.tex").write_text("years of work")
    _one_line_refusal(_export(store, mine, "--force"), "not a labflow handoff package")
    hidden = tmp_path / "hidden"
    (hidden / "deep").mkdir(parents=True)
    (hidden / "deep" / "labflow-store.json").write_text("{}")
    _one_line_refusal(_export(store, hidden, "--force"), "labflow store")
    assert (mine / "thesis.tex").read_text() == "years of work"
    assert (hidden / "deep" / "labflow-store.json").exists()


def test_force_refuses_a_package_holding_a_file_labflow_did_not_write(store, tmp_path):
    out = tmp_path / "pkg"
    assert _export(store, out).exit_code == 0
    (out / "notes.txt").write_text("the cleanroom's notes")
    _one_line_refusal(_export(store, out, "--force"), "notes.txt", "does not list")
    assert (out / "notes.txt").read_text() == "the cleanroom's notes"
    (out / "notes.txt").unlink()
    res = _export(store, out, "--force")
    assert res.exit_code == 0, res.output


def test_force_replaces_only_a_labflow_zip_and_never_leaves_a_stale_one(store, tmp_path):
    out = tmp_path / "pkg"
    (tmp_path / "pkg.zip").write_bytes(b"PK\x05\x06" + bytes(18))  # an empty zip, not labflow's
    _one_line_refusal(_export(store, out, "--zip", "--force"), "pkg.zip", "not the zip of a labflow")
    (tmp_path / "pkg.zip").unlink()
    assert _export(store, out, "--zip").exit_code == 0
    _one_line_refusal(_export(store, out, "--force"), "pkg.zip", "--zip")  # would leave an old zip beside it
    res = _export(store, out, "--force", "--zip")
    assert res.exit_code == 0, res.output
    assert zip_manifest_bytes(tmp_path / "pkg.zip") == (out / "manifest.json").read_bytes()
    assert [p.name for p in tmp_path.iterdir() if p.name.startswith(".")] == []


def test_stale_transactions_are_cleaned_only_when_labflows_and_dead(store, tmp_path):
    out = tmp_path / "pkg"
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True,
                          text=True, check=True)
    pid = int(dead.stdout)
    stale = tmp_path / f".pkg.part-{pid}-0123abcd"  # a killed export's: journal and a half-written package
    (stale / "new").mkdir(parents=True)
    journal = {"format": "labflow-handoff-export", "target": "pkg", "pid": pid}
    (stale / "labflow-export.json").write_text(json.dumps(journal))
    (stale / "new" / "layout.gds").write_bytes(b"half")
    empty = tmp_path / f".pkg.part-{pid}-0123abce"
    empty.mkdir()
    lookalike = tmp_path / f".pkg.part-{pid}-0123abcf"  # named like one but holding a user's file
    lookalike.mkdir()
    (lookalike / "keep.txt").write_text("mine")
    live = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    try:
        running = tmp_path / f".pkg.part-{live.pid}-0123abd0"  # a live export's
        running.mkdir()
        assert _export(store, out).exit_code == 0
        assert not stale.exists() and not empty.exists()
        assert (lookalike / "keep.txt").read_text() == "mine" and running.exists()
    finally:
        live.kill()
        live.wait()


def _die_at(moment: str) -> None:
    """Make this process SIGKILL itself at ``moment`` of an export (run only in a forked child)."""
    from labflow.handoff import package, swap
    from labflow.io import bitmap

    def die(*_a, **_k):
        os.kill(os.getpid(), signal.SIGKILL)

    def on_call(real, n):
        count = [0]

        def wrapped(*a, **k):
            if count[0] == n:
                die()
            count[0] += 1
            return real(*a, **k)
        return wrapped

    if moment == "write":  # the PNG's first IDAT chunk: the file is half-written
        bitmap._chunk = on_call(bitmap._chunk, 1)
    elif moment == "zip":  # the second member of the zip
        zipfile.ZipFile.write = on_call(zipfile.ZipFile.write, 1)
    elif moment == "ready":
        real_commit = swap.commit
        package.commit = lambda t: (real_commit(t), die())
    else:  # before rename n (0..3) of the swap, or before the transaction folder's removal (4)
        real_swap, n = swap.swap, int(moment[-1])

        def swap_then(t, target):
            os.replace = on_call(os.replace, n)  # only now: verify's temporary files use them too
            swap.shutil.rmtree = die
            real_swap(t, target)
        package.swap = swap_then


def _killed_export(moment: str, src, out: Path) -> int:
    """Run a ``--force --zip`` export of ``src`` to ``out`` in a forked child killed at ``moment``; its
    wait status."""
    pid = os.fork()
    if pid == 0:  # the child: never returns into pytest
        try:
            _die_at(moment)
            export_package(src, out, ExportOptions(formats=("png",), zip=True, force=True))
        finally:
            os._exit(0)
    return os.waitpid(pid, 0)[1]


# moment -> what recovery leaves: the old package or the new one
MOMENTS = {"write": "old", "zip": "old", "ready": "new", "rename0": "new", "rename1": "new", "rename2": "new",
           "rename3": "new", "cleanup4": "new"}


def test_a_sigkill_at_any_moment_leaves_folder_and_zip_both_old_or_both_new(tmp_path):
    gray, levels = LAYOUTS["odd-1024-levels"]
    src = source(gray, levels)
    for moment, after in MOMENTS.items():
        out = tmp_path / moment / "pkg"
        export_package(src, out, ExportOptions(formats=("tiff",), zip=True))  # the old package
        old = (out / "manifest.json").read_bytes()
        status = _killed_export(moment, source(gray, levels), out)
        assert os.WIFSIGNALED(status) and os.WTERMSIG(status) == signal.SIGKILL, moment
        zipped = out.with_name("pkg.zip")
        reports = [verify_package(p, reference=src) if p.exists() else None for p in (out, zipped)]
        folder_manifest = (out / "manifest.json").read_bytes() if (out / "manifest.json").exists() else None
        same = folder_manifest is not None and zip_manifest_bytes(zipped) == folder_manifest
        for rep in reports:  # a consistent pair verifies; a half-replaced one is refused in one line
            if rep is not None:
                assert rep.ok == (same and after == "old" or moment == "cleanup4"), (moment, rep.verdict)
                assert rep.ok or "interrupted" in rep.verdict, (moment, rep.verdict)
        recover(out)
        now = (out / "manifest.json").read_bytes()
        assert zip_manifest_bytes(zipped) == now, moment
        assert (now == old) == (after == "old"), moment
        assert sorted(p.name for p in out.parent.iterdir()) == ["pkg", "pkg.zip"], moment  # no hidden folder
        assert verify_package(out, reference=src).ok and verify_package(zipped, reference=src).ok, moment
        formats = [f["format"] for f in json.loads(now)["files"]]
        assert formats == (["tiff", "preview"] if after == "old" else ["png", "preview"]), moment


def test_a_recovery_refuses_to_replace_what_labflow_did_not_write(tmp_path):
    gray, levels = LAYOUTS["one-level"]
    src = source(gray, levels)
    out = tmp_path / "pkg"
    export_package(src, out, ExportOptions(formats=("tiff",)))
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True,
                          text=True, check=True)
    t = tmp_path / f".pkg.part-{int(dead.stdout)}-0123abcd"
    (t / "new").mkdir(parents=True)
    (t / "labflow-export.json").write_text(json.dumps({"format": "labflow-handoff-export", "target": "pkg"}))
    (t / "READY").touch()
    (out / "mine.txt").write_text("added after the kill")  # the folder is no longer only labflow's
    with pytest.raises(InputError, match="mine.txt"):
        recover(out)
    assert (out / "mine.txt").exists() and t.exists()
    rep = verify_package(out)
    assert not rep.ok and "interrupted" in rep.verdict
    os.remove(out / "mine.txt")


def test_a_file_added_to_the_old_package_during_the_export_is_kept(tmp_path):
    gray, levels = LAYOUTS["one-level"]
    src = source(gray, levels)
    out = tmp_path / "pkg"
    export_package(src, out, ExportOptions(formats=("tiff",)))

    def verify_while_the_user_writes(folder):
        (out / "notes.txt").write_text("written while the export ran")
        return verify_package(folder, reference=src)

    with pytest.raises(InputError, match="notes.txt"):
        export_package(src, out, ExportOptions(formats=("png",), force=True),
                       verify=verify_while_the_user_writes)
    assert (out / "notes.txt").exists() and [p.name for p in tmp_path.iterdir()] == ["pkg"]
