"""The demo's report page: every image a figure with its scale bar (and its colour bar where it shows a
field), the hologram target whole and beside its reconstructions, a link to the PSF report, the handoff."""

from __future__ import annotations

import html
import json
import re

import numpy as np
import pytest


def _figures(page: str) -> list[tuple[str, list[dict] | None]]:
    """(caption, data-panels or None) of each image on a page."""
    out = []
    for tag in re.findall(r"<img [^>]*>", page):
        panels = re.search(r"data-panels='([^']*)'", tag)
        alt = re.search(r'alt="([^"]*)"', tag)
        out.append((html.unescape(alt.group(1) if alt else ""),
                    json.loads(html.unescape(panels.group(1))) if panels else None))
    return out


def test_the_hologram_target_is_whole_inside_its_frame():
    """The letters fit the target with a margin: no lit pixel on its border (they were cut at the right)."""
    from labflow.demo.hologram import TARGET_PX, target_image

    image = target_image()
    assert image.shape == (TARGET_PX, TARGET_PX) and image.max() == 255
    rows, cols = np.nonzero(image)
    assert rows.min() >= 2 and cols.min() >= 2 and rows.max() <= TARGET_PX - 3 and cols.max() <= TARGET_PX - 3


@pytest.mark.slow
def test_every_demo_image_has_its_scale_and_colour_bar_and_the_page_links_the_psf_report(demo_pages):
    page = demo_pages["report"].read_text(encoding="utf-8")
    figures = _figures(page)
    assert len(figures) >= 8, [c for c, _ in figures]
    for caption, panels in figures:
        assert panels is not None, f"bare pixels: {caption}"
        for p in panels:
            assert p["scale_bar"], f"no scale bar: {caption}"
            assert p["kind"] == "picture" or p["colour_key"], f"no colour bar: {caption}"
    keys = {p["colour_key"] for _, panels in figures for p in panels or []}
    assert {"gray level (0 to 1023)", "height (µm)", "height (nm)", "intensity (target peak = 1)",
            "intensity (brightest peak = 1)"} <= keys
    psfs = next(panels for caption, panels in figures if caption.startswith("PSF at each wavelength"))
    assert len(psfs) == 3                                              # one colour bar for the three
    far = next(panels for caption, panels in figures if "the target (32² far-field pixels" in caption)
    assert len(far) == 4                                               # the target, then three designs
    assert "pixelated" not in page
    assert f'<a href="{demo_pages["psf"].name}">' in page
    handoff = page.split("6. The lens handed to the writer</h2>")[1].split("<h2>")[0]
    assert "pixel-identical to layout:demo-lens" in handoff and "gds" in handoff and "tif" in handoff


@pytest.mark.slow
def test_a_defocused_channel_shows_no_dark_ring_number(demo_pages):
    """Only the design wavelength is in focus at the focal plane: the others' dark-ring cells say so."""
    page = demo_pages["report"].read_text(encoding="utf-8")
    table = next(t for t in re.findall(r"<table>(.*?)</table>", page, re.S) if "dark ring" in t)
    rows = {cells[0]: cells for cells in (re.findall(r"<td>(.*?)</td>", row) for row in table.split("<tr>"))
            if cells}
    assert set(rows) == {"450", "550", "650"}, rows
    assert rows["450"][2:4] == rows["650"][2:4] == ["n/a (out of focus)"] * 2, rows
    assert float(rows["550"][2]) == pytest.approx(float(rows["550"][3]), rel=0.05)  # the Airy ring


@pytest.mark.slow
def test_the_readmes_psf_report_of_the_demos_captures_is_the_demos_own(demo_pages, tmp_path, monkeypatch):
    """The README's ``report psf`` on the demo's two captures, with its defaults, gives the metrics of
    the demo's own report: one crop rule for both (they gave R MTF50 8.06 and 7.56 cy/mm)."""
    import shutil

    from labflow.store import Store
    from tests.test_readme import readme_block, run_as_written

    shutil.copytree(demo_pages["report"].parents[1], tmp_path / "demo-lab", symlinks=True)
    steps = [line for line in readme_block("capture")[1:] if " report psf " in f" {line} "
             or " capture ingest " in f" {line} "]
    assert len(steps) == 3, steps
    run_as_written(steps, tmp_path, monkeypatch)
    store = Store.open(tmp_path / "demo-lab")
    demo, readme = (store.get(ref).metadata for ref in ("report:demo-lens@1", "report:psf-spot@1"))
    for channel, metrics in demo["metrics"]["channels"].items():
        assert readme["metrics"]["channels"][channel] == pytest.approx(metrics, rel=1e-6), channel
    assert readme["warnings"] == demo["warnings"]


@pytest.mark.slow
def test_the_contrast_curve_plot_is_shown_at_its_own_size(demo_pages):
    """The stored plot is drawn pixel for pixel (it was resampled to 480 px and drawn pixelated)."""
    import base64
    import struct

    page = demo_pages["report"].read_text(encoding="utf-8")
    tag = next(t for t in re.findall(r"<img [^>]*>", page) if "contrast curve" in t)
    png = base64.b64decode(re.search(r"base64,([^\"]+)", tag).group(1))
    width, height = struct.unpack(">II", png[16:24])                   # the IHDR chunk's size
    assert f'width="{width}"' in tag and width >= 900 and height > 100, (width, height)
    assert "pixelated" not in page
