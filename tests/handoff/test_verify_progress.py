"""Verify tells how far it has come band by band (the fraction of a vector file's rows checked), in
`handoff verify` and in an export's read-back; silent off a terminal and with --json."""

from __future__ import annotations

import contextlib
import json

import pytest
from typer.testing import CliRunner

from labflow.cli import app
from labflow.handoff import band_check
from labflow.handoff.package import ExportOptions, export_package
from labflow.handoff.verify import verify_package
from tests.handoff.conftest import LAYOUTS, source

GRAY, LEVELS = LAYOUTS["odd-1024-levels"]  # 29 x 41 px
BAND_ROWS = 3  # 10 bands, the last of 2 rows
RISING = pytest.approx([k * BAND_ROWS / GRAY.shape[0] for k in range(1, 10)])


@pytest.fixture()
def small_bands(monkeypatch):
    monkeypatch.setattr(band_check, "BAND_PIXELS", GRAY.shape[1] * BAND_ROWS)


@pytest.fixture()
def package(tmp_path):
    export_package(source(GRAY, LEVELS), tmp_path / "pkg", ExportOptions(formats=("gds", "oasis", "tiff")))
    return tmp_path / "pkg"


@pytest.mark.parametrize("jobs", [1, 2])
def test_each_band_but_the_last_is_told_with_the_rows_checked(package, small_bands, jobs):
    told: list[tuple[str, float]] = []
    report = verify_package(package, source(GRAY, LEVELS), jobs=jobs,
                            progress=lambda message, fraction: told.append((message, fraction)))
    assert report.ok, report.verdict
    for name in ("layout.gds", "layout.oas"):  # each vector file from its first band; the TIFF is read whole
        assert [f for m, f in told if m == f"checking {name}"] == RISING
    assert {m for m, _ in told} == {"checking layout.gds", "checking layout.oas"}


def test_a_layout_of_one_band_tells_nothing_more(package):
    told: list[tuple[str, float]] = []
    assert verify_package(package, source(GRAY, LEVELS), progress=lambda *a: told.append(a)).ok
    assert told == []


def test_the_export_read_back_tells_its_bands(tmp_path, small_bands):
    told: list[tuple[str, float]] = []
    export_package(source(GRAY, LEVELS), tmp_path / "pkg", ExportOptions(formats=("gds",)),
                   progress=lambda message, fraction: told.append((message, fraction)))
    start = told.index(("verifying by read-back", 0.0))
    assert [f for _, f in told[start + 1:]] == RISING
    assert {m for m, _ in told[start + 1:]} == {"verifying by read-back, checking layout.gds"}


def _recorded(monkeypatch) -> list:
    """The progress bars `handoff verify` opens: (description, quiet, updates)."""
    bars: list = []

    @contextlib.contextmanager
    def bar(description, quiet=False):
        updates: list = []
        bars.append((description, quiet, updates))
        yield lambda message, fraction: updates.append((message, fraction))

    monkeypatch.setattr("labflow.cli.handoff.progress_bar", bar)
    return bars


@pytest.mark.parametrize("as_json", [False, True])
def test_the_cli_draws_its_bands_on_the_bar_quiet_with_json(package, small_bands, monkeypatch, as_json):
    bars = _recorded(monkeypatch)
    args = ["handoff", "verify", str(package), "--store", str(package.parent / "nowhere")]
    res = CliRunner().invoke(app, args + ["--json"] * as_json)
    assert res.exit_code == 0, res.output
    ((description, quiet, updates),) = bars
    assert description == "handoff.verify" and quiet == as_json
    assert [f for m, f in updates if m == "checking layout.gds"] == RISING


def test_off_a_terminal_the_cli_prints_the_verdict_alone(package, small_bands):
    res = CliRunner().invoke(app, ["handoff", "verify", str(package), "--store",
                                                   str(package.parent / "nowhere")])
    assert res.exit_code == 0 and res.stderr == "", res.stderr
    assert len(res.stdout.splitlines()) == 1 and "OK" in res.stdout
    res = CliRunner().invoke(app, ["handoff", "verify", str(package), "--json", "--store",
                                                   str(package.parent / "nowhere")])
    assert res.exit_code == 0 and res.stderr == "" and json.loads(res.stdout)["ok"]
