"""The run record's peak memory is the run's own: a small run after a big one in the same process
reports the small number, not the process's lifetime peak."""

from __future__ import annotations

import types
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from labflow import memory
from labflow.recipes._runtime import runner
from labflow.store import Array
from tests.conftest import design_meta

MB = 1 << 20


@dataclass(frozen=True)
class Params:
    megabytes: int = 1


def _run(ctx, p: Params) -> None:
    block = np.ones(p.megabytes * MB // 8)  # every page written, so resident
    ctx.put("design", f"uses-{p.megabytes}MB", design_meta(description=str(float(block.sum()))),
            {"height": Array(np.zeros((4, 4)), "m")})


@pytest.fixture()
def fake_recipe(monkeypatch):
    monkeypatch.setattr(runner, "load_recipe", lambda name: types.SimpleNamespace(Params=Params, run=_run))


def _peak(store, megabytes: int) -> dict:
    run = runner.run_recipe(store, "memory-test", {"megabytes": megabytes}).run
    return {"peak": run.metadata["peak_memory_bytes"], **run.metadata["extra"]}


def test_a_small_run_after_a_big_one_reports_the_small_peak(store, fake_recipe):
    if not Path("/proc/self/clear_refs").exists():
        pytest.skip("the kernel's peak-memory reset is Linux-only; elsewhere the scope is 'process'")
    big, small = _peak(store, 256), _peak(store, 2)
    assert big["peak_memory_scope"] == small["peak_memory_scope"] == "run"
    # the big run held its 256 MB at its peak; the small one, after it was freed, did not
    assert big["peak"] - big["memory_at_start_bytes"] >= 250 * MB
    assert small["peak"] - small["memory_at_start_bytes"] < 64 * MB
    assert small["peak"] < big["peak"] - 180 * MB


def test_without_the_reset_the_scope_says_process(store, fake_recipe, monkeypatch, tmp_path):
    monkeypatch.setattr(memory, "_CLEAR_REFS", tmp_path / "absent" / "clear_refs")
    rec = _peak(store, 2)
    assert rec["peak_memory_scope"] == "process"
    assert rec["peak"] == memory._lifetime_peak_bytes()
