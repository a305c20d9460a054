"""A run stores its outputs together with its run record, or nothing: a recipe failing after its
first output, a failing rename and a process killed mid-commit all leave the store as it was."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
import types
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from labflow.errors import InputError, StoreError
from labflow.recipes._runtime import runner
from labflow.store import Array, Store
from tests.conftest import design_meta

ROOT = Path(__file__).resolve().parents[2]


@dataclass(frozen=True)
class Params:
    outputs: int = 2
    fail_after: int = -1


OPEN_FILES: list[int] = []


def _open_files() -> int:
    return len(os.listdir("/proc/self/fd")) if os.path.isdir("/proc/self/fd") else 0


def _run(ctx, p: Params) -> None:
    first = None
    OPEN_FILES.clear()
    for i in range(p.outputs):
        OPEN_FILES.append(_open_files())
        if i == p.fail_after:
            raise InputError(f"injected failure after output {i}")
        rid = ctx.put("design", f"out-{i}", design_meta(description=str(i)),
                      {"height": Array(np.full((8, 8), float(i)) * 1e-7, "m")},
                      parents=[first] if first else None)
        first = first or rid


@pytest.fixture()
def fake_recipe(monkeypatch):
    monkeypatch.setattr(runner, "load_recipe", lambda name: types.SimpleNamespace(Params=Params, run=_run))


def _files(store: Store) -> list[Path]:
    return sorted(p for p in (store.root / "records").rglob("*") if p.is_file()) + \
        sorted((store.root / "tmp").glob("*"))


def test_outputs_and_run_are_committed_together(store, fake_recipe):
    result = runner.run_recipe(store, "fake", {"outputs": 3})
    assert [r.name for r in result.outputs] == ["out-0", "out-1", "out-2"]
    assert result.run.metadata["outputs"] == [r.id for r in result.outputs]
    assert result.outputs[2].parents == (result.outputs[0].id,)  # a staged output as parent
    assert [r.kind for r in store.produced_by(result.outputs[1].id)] == ["run"]
    assert store.verify() and not store.verify().untracked


def test_staged_outputs_hold_no_file_open(store, fake_recipe):
    """Ingesting many files stages a record per channel: each must not keep its file open."""
    result = runner.run_recipe(store, "fake", {"outputs": 40})
    assert len(result.outputs) == 40
    assert OPEN_FILES[-1] - OPEN_FILES[1] <= 2


def test_failure_after_the_first_output_stores_nothing(store, fake_recipe):
    with pytest.raises(InputError, match="injected failure after output 1"):
        runner.run_recipe(store, "fake", {"outputs": 3, "fail_after": 1})
    assert store.log() == [] and _files(store) == []


def test_failing_rename_of_the_run_record_stores_nothing(store, fake_recipe, monkeypatch):
    real, calls = os.replace, []

    def replace(src, dst):
        calls.append(dst)
        if len(calls) == 3:  # two outputs in place, then the run record's rename fails
            raise OSError(28, "No space left on device")
        real(src, dst)

    monkeypatch.setattr("labflow.store.store.os.replace", replace)
    with pytest.raises(StoreError, match="(?i)no space left on device; nothing was stored"):
        runner.run_recipe(store, "fake", {"outputs": 2})
    assert len(calls) == 3
    assert store.log() == [] and _files(store) == []


def test_a_process_killed_between_renames_leaves_no_output_without_its_run(store):
    """The child dies (os._exit) after renaming its first output; the next writer cleans up."""
    child = textwrap.dedent(f"""
        import os, sys
        sys.path.insert(0, {str(ROOT)!r})
        import labflow.store.store as st
        from labflow.recipes._runtime import runner
        from tests.recipes.test_runner_atomic import Params, _run
        import types
        runner.load_recipe = lambda name: types.SimpleNamespace(Params=Params, run=_run)
        real, calls = os.replace, []
        def replace(src, dst):
            calls.append(dst)
            real(src, dst)
            if len(calls) == 1:
                os._exit(9)
        st.os.replace = replace
        runner.run_recipe(st.Store.open({str(store.root)!r}), "fake", {{"outputs": 2}})
    """)
    proc = subprocess.run([sys.executable, "-c", child], capture_output=True, text=True,
                          cwd=ROOT, timeout=120)
    assert proc.returncode == 9, proc.stderr
    assert len(list((store.root / "records").rglob("*.h5"))) == 1  # one output renamed, no run
    reopened = Store.open(store.root)
    reopened.put("design", "next", design_meta(), {"height": Array(np.zeros((4, 4)), "m")})
    assert [r.name for r in reopened.log()] == ["next"]
    report = reopened.verify()
    assert report and not report.untracked


def _page(records) -> bytes:
    return "\n".join(f"{r.ref} {r.id} {r.read('height')[0, 0]:g}" for r in records).encode()


def test_a_file_is_written_with_its_run_and_names_the_committed_refs(store, fake_recipe, tmp_path):
    page = tmp_path / "page.txt"
    result = runner.run_recipe(store, "fake", {"outputs": 2}, files=[runner.OutputFile(page, _page)])
    assert page.read_bytes() == _page(result.outputs)
    assert page.read_text().splitlines()[1].startswith("design:out-1@1 ")
    again = runner.run_recipe(store, "fake", {"outputs": 2}, files=[runner.OutputFile(page, _page)])
    assert [r.ref for r in again.outputs] == ["design:out-0@1", "design:out-1@1"]  # the same records
    assert page.read_bytes() == _page(again.outputs) and not list(tmp_path.glob(".*.part"))


def test_a_file_whose_ref_changed_during_the_commit_is_rewritten(store, fake_recipe, tmp_path):
    page, calls = tmp_path / "page.txt", []

    def content(records) -> bytes:
        if not calls:  # another writer stores the same name between the staging and the commit
            store.put("design", "out-0", design_meta(description="other"),
                      {"height": Array(np.ones((8, 8)) * 1e-7, "m")})
        calls.append([r.ref for r in records])
        return _page(records)

    result = runner.run_recipe(store, "fake", {"outputs": 1}, files=[runner.OutputFile(page, content)])
    assert calls == [["design:out-0@1"], ["design:out-0@2"]]
    assert result.outputs[0].ref == "design:out-0@2" and page.read_bytes() == _page(result.outputs)


def test_a_file_that_cannot_be_written_stores_nothing(store, fake_recipe, tmp_path):
    """The folder vanishes between the command's check and the write: no record, no run, no file."""
    page = tmp_path / "gone" / "page.txt"
    with pytest.raises(InputError, match=r"cannot write .*page.txt: no such file or directory; nothing was"):
        runner.run_recipe(store, "fake", {"outputs": 2}, files=[runner.OutputFile(page, _page)])
    assert store.log() == [] and _files(store) == []


def test_a_failed_commit_leaves_no_file_and_no_temporary_file(store, fake_recipe, tmp_path, monkeypatch):
    real = os.replace

    def replace(src, dst):
        if str(dst).endswith(".h5"):
            raise OSError(28, "No space left on device")
        real(src, dst)

    monkeypatch.setattr("labflow.store.store.os.replace", replace)
    page = tmp_path / "page.txt"
    with pytest.raises(StoreError, match="nothing was stored"):
        runner.run_recipe(store, "fake", {"outputs": 2}, files=[runner.OutputFile(page, _page)])
    assert not page.exists() and not list(tmp_path.glob(".*.part"))
    assert store.log() == [] and _files(store) == []
