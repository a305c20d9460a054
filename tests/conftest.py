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


# glibc malloc settings under which a process's address space follows its live memory: every block
# from 128 KiB is a mapping of its own, returned when freed, and a freed heap top is trimmed at once.
# Without them the allocator keeps what a thread once used, and an RLIMIT_AS test measures its habits
# (which thread first decoded a chunk) rather than the recipe's memory.
EXACT_MALLOC = {"MALLOC_MMAP_THRESHOLD_": "131072", "MALLOC_TRIM_THRESHOLD_": "131072",
                "MALLOC_ARENA_MAX": "1"}


def straight_curve(top: float, gray=None, depth=None, *, n_levels: int = 1024, noise: float = 1e-9):
    """A contrast curve through two knots, depth 0 at gray 0 and ``top`` (m) at gray L − 1: the
    monotone PCHIP through them is the straight line, so ``forward()`` is known exactly. Measured at
    ``gray`` with ``depth`` (default: both ends, on the line)."""
    import numpy as np

    from labflow.litho.contrast_curve import ContrastCurve

    ends = np.array([0.0, n_levels - 1.0])
    gray = ends if gray is None else np.asarray(gray, float)
    depth = top * gray / (n_levels - 1) if depth is None else np.asarray(depth, float)
    return ContrastCurve(gray=gray, depth=depth, sigma=None, noise=noise, knots_gray=ends,
                         knots_depth=np.array([0.0, top]), dead_zone=None, saturation=None,
                         n_levels=n_levels, ok=True, message="line")
