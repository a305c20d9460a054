"""Every report page in a real headless browser (Debian's chromium, driven over the DevTools protocol):
the PSF report, a Table S2 page, the imaging report, and the demo's report with the PSF report it links.

Chromium is started with ``--remote-debugging-pipe``: DevTools messages are NUL-terminated JSON on
file descriptors 3 (to the browser) and 4 (from it), so no websocket client is needed. The test
collects every console message of level error, every uncaught exception and every failed load,
asks the page whether each image decoded, and takes a screenshot. :func:`check_pages` also reads each
image's pixels in the page (not blank, whole or inside a field's frame), what it shows (``data-panels``:
a scale bar on every image panel, a colour bar on every field) and whether its links lead to files.
In CI (``CI=true``) a missing chromium fails the test; elsewhere it skips.
"""

from __future__ import annotations

import base64
import json
import os
import select
import shutil
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest

IMAGES_JS = "JSON.stringify([...document.images].map(i => [i.complete, i.naturalWidth, i.alt]))"
PIXELS_JS = r"""JSON.stringify([...document.images].map(img => {
  const out = {complete: img.complete, width: img.naturalWidth, alt: img.alt,
               drawn: img.getBoundingClientRect().width,
               panels: img.dataset.panels === undefined ? null : JSON.parse(img.dataset.panels)};
  if (!img.complete || !img.naturalWidth) return out;
  const canvas = document.createElement('canvas');
  canvas.width = img.naturalWidth; canvas.height = img.naturalHeight;
  const g = canvas.getContext('2d');
  g.drawImage(img, 0, 0);
  const px = g.getImageData(0, 0, canvas.width, canvas.height).data;
  const stats = (x0, y0, x1, y1, skip) => {
    let n = 0, sum = 0, sum2 = 0;
    const seen = new Set();
    for (let y = Math.max(y0, 0); y < Math.min(y1, canvas.height); y++) {
      for (let x = Math.max(x0, 0); x < Math.min(x1, canvas.width); x++) {
        if (skip && x >= skip[0] && x < skip[2] && y >= skip[1] && y < skip[3]) continue;
        const i = 4 * (y * canvas.width + x), v = (px[i] + px[i + 1] + px[i + 2]) / 3;
        n++; sum += v; sum2 += v * v; seen.add((px[i] << 16) | (px[i + 1] << 8) | px[i + 2]);
      }
    }
    const mean = n ? sum / n : 0;
    return {std: n ? Math.sqrt(Math.max(sum2 / n - mean * mean, 0)) : 0, distinct: seen.size};
  };
  out.whole = stats(0, 0, canvas.width, canvas.height, null);
  out.inside = (out.panels || []).map(p => stats(p.box[0] + 2, p.box[1] + 2, p.box[2] - 2, p.box[3] - 2,
                                                  p.bar_box));
  return out;
}))"""
LINKS_JS = "JSON.stringify([...document.links].map(a => a.href))"
BLANK_STD, BLANK_DISTINCT = 2.0, 16
"""An image is blank when its gray-level std (of 255) is at most 2 or it has at most 16 distinct colours;
a figure's panel, inside its frame and without its scale bar, when its std is at most 1 or it has one
colour (a two-level target is not blank)."""


def _chromium() -> str:
    path = shutil.which("chromium") or shutil.which("chromium-browser")
    if path:
        return path
    if os.environ.get("CI") == "true":
        pytest.fail("chromium is not installed; .ci/run installs it (apt-get install -y chromium)")
    pytest.skip("chromium is not installed (apt-get install -y chromium); required in CI")


class DevTools:
    """One headless chromium and one page, over the DevTools pipe."""

    def __init__(self, exe: str, profile: Path, timeout_s: float = 60.0) -> None:
        to_browser_r, self._to_browser = os.pipe()
        self._from_browser, from_browser_w = os.pipe()
        keep = (os.dup(to_browser_r), os.dup(from_browser_w))  # numbers above 4, moved to 3 and 4 below

        def to_fds_3_and_4() -> None:
            os.dup2(keep[0], 3)
            os.dup2(keep[1], 4)

        self.proc = subprocess.Popen(
            [exe, "--headless", "--no-sandbox", "--disable-gpu", "--remote-debugging-pipe",
             "--no-first-run", f"--user-data-dir={profile}", "--window-size=1200,900", "about:blank"],
            preexec_fn=to_fds_3_and_4, close_fds=False, stdin=subprocess.DEVNULL,
            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        for fd in (to_browser_r, from_browser_w, *keep):
            os.close(fd)
        self.deadline = time.monotonic() + timeout_s
        self.events: list[dict] = []
        self._buffer, self._id = b"", 0
        target = self.call("Target.createTarget", url="about:blank")["targetId"]
        self.session = self.call("Target.attachToTarget", targetId=target, flatten=True)["sessionId"]
        for domain in ("Page", "Runtime", "Log"):
            self.call(f"{domain}.enable", self.session)
        self.call("Emulation.setDeviceMetricsOverride", self.session, width=1200, height=900,
                  deviceScaleFactor=1, mobile=False)

    def _receive(self) -> dict:
        while b"\0" not in self._buffer:
            left = self.deadline - time.monotonic()
            if left <= 0 or not select.select([self._from_browser], [], [], left)[0]:
                raise TimeoutError("chromium did not answer over the DevTools pipe in time")
            chunk = os.read(self._from_browser, 1 << 20)
            if not chunk:
                raise RuntimeError("chromium closed the DevTools pipe")
            self._buffer += chunk
        message, _, self._buffer = self._buffer.partition(b"\0")
        return json.loads(message)

    def call(self, method: str, session: str | None = None, **params) -> dict:
        self._id += 1
        message = {"id": self._id, "method": method, "params": params}
        if session:
            message["sessionId"] = session
        os.write(self._to_browser, json.dumps(message).encode() + b"\0")
        while True:
            reply = self._receive()
            if reply.get("id") == self._id:
                if "error" in reply:
                    raise RuntimeError(f"{method}: {reply['error']}")
                return reply["result"]
            self.events.append(reply)

    def load(self, url: str) -> None:
        self.call("Page.navigate", self.session, url=url)
        while not any(e.get("method") == "Page.loadEventFired" for e in self.events):
            self.events.append(self._receive())

    def evaluate(self, expression: str):
        return self.call("Runtime.evaluate", self.session, expression=expression,
                         returnByValue=True)["result"]["value"]

    def screenshot(self) -> bytes:
        return base64.b64decode(self.call("Page.captureScreenshot", self.session, format="png")["data"])

    def errors(self) -> list[str]:
        """Console errors, uncaught exceptions and failed loads seen so far."""
        out = []
        for e in self.events:
            p = e.get("params", {})
            if e.get("method") == "Runtime.consoleAPICalled" and p["type"] in ("error", "assert"):
                args = (str(a.get("value", a.get("description"))) for a in p["args"])
                out.append("console: " + " ".join(args))
            elif e.get("method") == "Runtime.exceptionThrown":
                d = p["exceptionDetails"]
                out.append(f"exception: {d.get('exception', {}).get('description', d['text'])}")
            elif e.get("method") == "Log.entryAdded" and p["entry"]["level"] == "error":
                out.append(f"log: {p['entry']['text']} {p['entry'].get('url', '')}")
        return out

    def close(self) -> None:
        try:
            self.call("Browser.close")
        except (RuntimeError, TimeoutError, OSError):
            pass
        try:
            self.proc.wait(10)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait(10)
        os.close(self._to_browser)
        os.close(self._from_browser)


def open_page(path: Path, profile: Path) -> tuple[list[str], list, np.ndarray]:
    """Load ``path``; return its errors, ``[complete, naturalWidth, alt]`` per image, and a screenshot."""
    import cv2

    browser = DevTools(_chromium(), profile)
    try:
        browser.load(path.resolve().as_uri())
        images = json.loads(browser.evaluate(IMAGES_JS))
        shot = cv2.imdecode(np.frombuffer(browser.screenshot(), np.uint8), cv2.IMREAD_GRAYSCALE)
        return browser.errors(), images, shot
    finally:
        browser.close()


def image_problems(n: int, img: dict) -> list[str]:
    """What is wrong with one image of a report page (``img`` from ``PIXELS_JS``)."""
    name = f"image {n} ({img['alt'][:60]})"
    if not img["complete"] or not img["width"]:
        return [f"{name} did not decode"]
    found = []
    if img["whole"]["std"] <= BLANK_STD or img["whole"]["distinct"] <= BLANK_DISTINCT:
        found.append(f"{name} is blank: {img['whole']}")
    if img["panels"] is None:
        return [*found, f"{name} is bare pixels: it says nothing of what it shows (no data-panels)"]
    if abs(img["drawn"] - img["width"]) > 0.5:
        found.append(f"{name} is drawn {img['drawn']:g} px wide, not at its own {img['width']} px "
                     "(resampled)")
    for k, (panel, inside) in enumerate(zip(img["panels"], img["inside"])):
        if not panel["scale_bar"]:
            found.append(f"{name} panel {k} ({panel['kind']}) has no scale bar")
        if panel["kind"] == "field" and not panel["colour_key"]:
            found.append(f"{name} panel {k} shows a field without its colour bar")
        if inside["std"] <= 1.0 or inside["distinct"] < 2:
            found.append(f"{name} panel {k} is blank inside: {inside}")
    return found


def check_pages(pages: list[Path], profile: Path) -> dict[str, list[str]]:
    """Every page in one headless chromium: per page, its console errors, failed loads, broken links to
    files beside it, and each image that did not decode, is blank (whole, or inside a field panel),
    is bare pixels, is drawn at another width than its own (resampled), or shows a field without its
    scale bar or colour bar."""
    from urllib.parse import unquote, urlparse

    browser = DevTools(_chromium(), profile)
    found: dict[str, list[str]] = {}
    try:
        for page in pages:
            browser.events.clear()
            browser.load(page.resolve().as_uri())
            images = json.loads(browser.evaluate(PIXELS_JS))
            links = json.loads(browser.evaluate(LINKS_JS))
            problems = [*browser.errors()]
            problems += [p for n, img in enumerate(images) for p in image_problems(n, img)]
            for href in links:
                url = urlparse(href)
                if url.scheme == "file" and not Path(unquote(url.path)).exists():
                    problems.append(f"link to {href} leads nowhere")
            found[page.name] = problems
    finally:
        browser.close()
    return found


@pytest.mark.slow
def test_report_loads_without_errors_every_image_decodes_and_the_page_is_not_blank(tmp_path):
    from labflow.report.psf_report import Restorations, build
    from tests.report.test_psf_report import comparison

    y, x = np.indices((96, 128))
    star = np.stack([(np.cos(np.arctan2(y - 48, x - 64) * 12 + k) > 0) * 200 for k in range(3)], -1)
    rest = Restorations(*(star.astype(np.uint8),) * 3, 35.0, 1e-3, (4e-6, 4e-6))
    rep, _ = build(comparison(), rest, {"measured": "psf_capture:demo@1"},
                   ["channel G: 3 pixels at the white level"], "PSF report")
    page = rep.write(tmp_path / "report.html")
    assert check_pages([page], tmp_path / "checked") == {"report.html": []}
    errors, images, shot = open_page(page, tmp_path / "profile")
    assert errors == []
    assert len(images) == 4 and all(done and width > 0 for done, width, _ in images), images
    # a blank page is one gray level; the figures and text spread it widely (measured std ~60 of 255)
    print("screenshot gray-level std", shot.std())
    assert shot.shape == (900, 1200) and shot.std() > 20


@pytest.mark.slow
def test_the_browser_check_sees_broken_images_and_console_errors(tmp_path):
    """The same check on a page that is broken in each way the report must not be."""
    page = tmp_path / "broken.html"
    page.write_text("<!DOCTYPE html><html><body><p>x</p><img alt=a src='data:image/png;base64,AAAA'>"
                    "<img alt=b src='missing.png'><script>console.error('boom'); nosuch();</script>"
                    "</body></html>")
    errors, images, shot = open_page(page, tmp_path / "profile")
    assert any("boom" in e for e in errors) and any("nosuch" in e for e in errors)
    assert any("missing.png" in e for e in errors)
    assert [width for _, width, _ in images] == [0, 0]
    assert shot.std() < 20                                   # white page, one word of text


@pytest.mark.slow
def test_the_page_check_finds_blank_bare_and_unlabelled_images_broken_links_and_console_errors(tmp_path):
    """Each defect planted in one page, one per image: the check names each, and nothing on the good one."""
    from labflow.report.figures import HEIGHT_NM, field_figure, pyplot, show_field
    from labflow.report.html import Report, encode_png

    rng = np.random.default_rng(0)
    field = rng.uniform(0, 1e-6, (48, 64))
    rep = Report("planted")
    rep.figure(field_figure(field, (1e-6, 1e-6), HEIGHT_NM), "0: good")
    rep._png(encode_png(np.full((60, 90, 3), 200, np.uint8)), "1: a blank plot", 90, False, shown=[])
    fig, ax = pyplot().subplots()
    show_field(ax, field, (1e-6, 1e-6), HEIGHT_NM)
    rep.figure(fig, "2: no colour bar")
    fig, ax = pyplot().subplots()
    fig.colorbar(ax.imshow(field), ax=ax, label="height (nm)")
    rep.figure(fig, "3: no scale bar")
    rep.figure(field_figure(np.zeros((48, 64)), (1e-6, 1e-6), HEIGHT_NM), "4: a blank field")
    rep.image(field, "5: bare pixels")
    rep.figure(field_figure(field, (1e-6, 1e-6), HEIGHT_NM), "6: shrunk", width_px=240)
    rep.link("a page that is not there", "missing.html")
    rep.parts.append("<script>console.error('planted')</script>")
    page = rep.write(tmp_path / "planted.html")
    (problems,) = check_pages([page], tmp_path / "profile").values()
    by_image = {n: [p for p in problems if p.startswith(f"image {n} ")] for n in range(7)}
    assert by_image[0] == []
    assert len(by_image[1]) == 1 and "is blank" in by_image[1][0]
    assert len(by_image[2]) == 1 and "without its colour bar" in by_image[2][0]
    assert len(by_image[3]) == 1 and "no scale bar" in by_image[3][0]
    assert len(by_image[4]) == 1 and "blank inside" in by_image[4][0]
    assert len(by_image[5]) == 1 and "bare pixels" in by_image[5][0]
    assert len(by_image[6]) == 1 and "drawn 240 px wide, not at its own" in by_image[6][0]
    assert any("missing.html" in p and "leads nowhere" in p for p in problems)
    assert any("planted" in p and p.startswith("console") for p in problems)
    assert len(problems) == 8, problems


@pytest.mark.slow
def test_the_table_and_imaging_report_pages_pass_the_page_check(tmp_path):
    from tests.report.test_cross_table_page import table_page
    from tests.report.test_quantities import imaging_page

    (tmp_path / "table.html").write_text(table_page(), encoding="utf-8")
    imaging_page().write(tmp_path / "imaging.html")
    found = check_pages([tmp_path / "table.html", tmp_path / "imaging.html"], tmp_path / "profile")
    assert found == {"table.html": [], "imaging.html": []}


@pytest.mark.slow
def test_the_demo_report_and_the_psf_report_it_links_pass_the_page_check(request, tmp_path):
    _chromium()  # skip (or fail in CI) before the demo runs
    pages = request.getfixturevalue("demo_pages")
    found = check_pages([pages["report"], pages["psf"]], tmp_path / "profile")
    assert found == {pages["report"].name: [], pages["psf"].name: []}
