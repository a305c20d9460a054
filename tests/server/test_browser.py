"""The server's pages in a real headless chromium (over the DevTools pipe of the report's browser test).

Logged in through the form, the records page, a record page with its images, an array's zoom page,
a report record's page (opened from its record's page) and the lineage page load with no console
error and every image decoded; the filter narrows the table; the scale bar's length in screen
pixels times the image's pixel size is the length its text states; a box of the lineage graph is a
link that opens its record.
"""

from __future__ import annotations

import json

import pytest

from tests.report.test_report_browser import IMAGES_JS, DevTools, _chromium
from tests.server.conftest import lineage
from tests.server.test_packages import put_report


def _wait_for_load(browser: DevTools) -> None:
    while not any(e.get("method") == "Page.loadEventFired" for e in browser.events):
        browser.events.append(browser._receive())


def _go(browser: DevTools, url: str) -> None:
    browser.events.clear()
    browser.load(url)


def _act(browser: DevTools, script: str) -> None:
    """Run ``script`` (which navigates) and wait for the next page to load."""
    browser.events.clear()
    browser.evaluate(f"{script}; true")
    _wait_for_load(browser)


def _clean(browser: DevTools) -> None:
    assert browser.errors() == []
    images = json.loads(browser.evaluate(IMAGES_JS))
    assert images and all(done and width > 0 for done, width, _ in images), images


@pytest.mark.slow  # ~10 s: a browser and six page loads
def test_pages_in_a_real_browser(store, served, keys, tmp_path):
    a, lay, _ = lineage(store)
    report = put_report(store, a.id)
    server = served(store)
    browser = DevTools(_chromium(), tmp_path / "profile")
    try:
        _go(browser, server.url + "/records")
        assert "401" in browser.evaluate("document.title")
        _go(browser, server.url + "/login")
        _act(browser, f"document.querySelector('input[name=token]').value = '{keys['read']}'; "
                      f"document.forms[0].submit()")
        assert browser.evaluate("location.pathname") == "/records"
        assert browser.errors() == []
        rows = "document.querySelectorAll('#records tbody tr').length"
        assert browser.evaluate(rows) == 4
        _act(browser, "document.querySelector('input[name=q]').value = 'unrelated'; "
                      "document.querySelector('form').submit()")
        assert browser.evaluate(rows) == 1 and browser.errors() == []

        _go(browser, f"{server.url}/records/{a.id}")
        _clean(browser)
        text = browser.evaluate("document.querySelector('.scale-text').textContent")
        bar_px = browser.evaluate("document.querySelector('.scalebar rect').getBoundingClientRect().width")
        shown_px = browser.evaluate("document.querySelector('img.data').getBoundingClientRect().width")
        number, unit = text.split()
        stated = float(number) * {"µm": 1e-6, "mm": 1e-3, "nm": 1e-9, "m": 1.0}[unit]
        pixel_m = a.arrays["height"].pitch[1] * a.arrays["height"].shape[1] / shown_px
        assert bar_px * pixel_m == pytest.approx(stated, rel=1e-9)

        _go(browser, f"{server.url}/records/{a.id}/arrays/height?y0=0&y1=150&x0=0&x1=100")
        _clean(browser)

        _go(browser, f"{server.url}/records/{report.id}")
        _act(browser, "document.querySelector('#report-page').click()")
        assert browser.evaluate("location.pathname") == f"/records/{report.id}/page"
        assert browser.evaluate("document.querySelector('h1').textContent") == "Step wedge: contrast"
        _clean(browser)

        _go(browser, f"{server.url}/records/{lay.id}/lineage")
        assert browser.errors() == []
        assert browser.evaluate("document.querySelectorAll('#lineage g.node').length") == 2
        _act(browser, f"document.querySelector('#lineage a[href=\"/records/{a.id}\"] rect')"
                      f".dispatchEvent(new MouseEvent('click', {{bubbles: true}}))")
        assert browser.evaluate("location.pathname") == f"/records/{a.id}"
        _clean(browser)
    finally:
        browser.close()
