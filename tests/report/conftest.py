"""A demo store shared by the report tests that read its pages (one run of ``labflow demo``)."""

from __future__ import annotations

from pathlib import Path

import pytest


@pytest.fixture(scope="session")
def demo_pages(tmp_path_factory) -> dict[str, Path]:
    """The demo's report pages: ``report`` (its own) and ``psf`` (the PSF report it links to)."""
    from labflow.demo import run_demo

    out = run_demo(tmp_path_factory.mktemp("demo") / "store")
    return {"report": Path(out["report"]), "psf": Path(out["psf_report"]["html"])}
