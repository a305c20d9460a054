"""With more than one job, verify takes a layout file's sha256 while it reads the file's pixels: a file
whose pixels read well but whose bytes differ from the manifest's still gets the changed file's verdict,
the same as with one job."""

from __future__ import annotations

import pytest

from labflow.handoff.package import ExportOptions, export_package
from labflow.handoff.verify import verify_package
from tests.handoff.conftest import LAYOUTS, source

GRAY, LEVELS = LAYOUTS["odd-1024-levels"]


@pytest.mark.parametrize(("at", "what"), [(12, "its BGNLIB date"), (40, "its library name")])
def test_a_gds_changed_where_no_pixel_is_gets_the_same_verdict_for_any_jobs(tmp_path, at, what):
    export_package(source(GRAY, LEVELS), tmp_path / "pkg", ExportOptions(formats=("gds", "tiff")))
    path = tmp_path / "pkg" / "layout.gds"
    data = bytearray(path.read_bytes())
    data[at] ^= 0x01  # same size, same pixels, another sha256
    path.write_bytes(bytes(data))
    verdicts = {jobs: verify_package(tmp_path / "pkg", source(GRAY, LEVELS), jobs=jobs) for jobs in (1, 2, 3)}
    assert all(not r.ok for r in verdicts.values()), what
    assert len({r.verdict for r in verdicts.values()}) == 1, what
    assert "layout.gds: size or sha256 differs from the manifest" in verdicts[2].verdict


def test_an_untouched_package_is_proved_with_its_checksums_taken_meanwhile(tmp_path):
    export_package(source(GRAY, LEVELS), tmp_path / "pkg", ExportOptions(formats=("gds", "oasis")))
    reports = [verify_package(tmp_path / "pkg", source(GRAY, LEVELS), jobs=jobs) for jobs in (1, 2)]
    assert all(r.ok for r in reports) and reports[0].verdict == reports[1].verdict
