"""An export tells how far it has come: after every vector tile, at each bitmap, and at its read-back."""

from __future__ import annotations

import numpy as np
import pytest

from labflow.handoff import package
from labflow.handoff.package import ExportOptions, export_package
from tests.handoff.conftest import source

GRAY = np.repeat(np.random.default_rng(25).integers(0, 16, (64, 48)), 2, axis=1).astype(np.uint16)


def test_progress_rises_tile_by_tile_to_the_whole_layout_then_the_read_back(tmp_path, monkeypatch):
    monkeypatch.setattr(package, "BLOCK", 32)  # a 64 x 96 layout in one flat cell: 2 x 3 blocks
    told: list[tuple[str, float]] = []
    export_package(source(GRAY, 16), tmp_path / "pkg", ExportOptions(formats=("gds", "tiff"), tile_mm=0),
                   progress=lambda message, fraction: told.append((message, fraction)))
    writing = [f for m, f in told if m == "writing gds"]
    assert writing == pytest.approx([k / 6 for k in range(1, 7)])  # one per block, by pixels written
    assert [m for m, _ in told[len(writing):]] == ["writing tiff", "verifying by read-back"]


def test_the_progress_bar_is_silent_with_json_even_on_a_terminal(monkeypatch, capsys):
    from labflow.cli.common import progress_bar

    monkeypatch.setattr("sys.stderr.isatty", lambda: True)
    with progress_bar("handoff.export", quiet=True) as update:
        update("writing gds", 0.5)
    assert capsys.readouterr().err == ""
