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
