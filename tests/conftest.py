"""Shared fixtures: where the real measured data lives, and a fresh store per test."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SHARED_DATA = ROOT.parent / "shared" / "data"


@pytest.fixture(scope="session")
def shared_data() -> Path:
    """The folder of real measured files (``../shared/data``); skip where it is absent, fail in CI."""
    if not SHARED_DATA.is_dir():
        if os.environ.get("CI") == "true":
            pytest.fail(f"real data folder {SHARED_DATA} is absent; CI runs the real-data tests (README)")
        pytest.skip(f"real data folder {SHARED_DATA} is absent on this machine")
    return SHARED_DATA


@pytest.fixture()
def store(tmp_path: Path):
    """A new, empty store in a temporary folder."""
    from labflow.store import Store

    return Store.create(tmp_path / "labstore")


def design_meta(**extra) -> dict:
    """Minimal valid metadata of a ``design`` record."""
    return {"pitch_m": [1e-6, 1e-6], "wavelengths_m": [550e-9], "polarity": "height", **extra}
