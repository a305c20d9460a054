"""The browser view: the records table from the catalog, record pages, arrays drawn from the chunks shown."""

from __future__ import annotations

import base64
import io
import re

import h5py
import numpy as np
import pytest
from PIL import Image

from labflow.server import images
from labflow.store import Array
from tests.conftest import design_meta
from tests.server.conftest import lineage


def _pngs(html: bytes) -> list[Image.Image]:
    return [Image.open(io.BytesIO(base64.b64decode(m)))
            for m in re.findall(rb'src="data:image/png;base64,([A-Za-z0-9+/=]+)"', html)]


def test_records_table_filters_sorts_and_pages_from_the_catalog(store, served, keys, monkeypatch):
    for i in range(12):
        store.put("design", f"cat-{i:02d}", design_meta(), {"height": Array(np.full((2, 2), i * 1e-8), "m")})
    lineage(store)
    server = served(store)
    # the table never opens a record file
    monkeypatch.setattr(h5py, "File", lambda *a, **k: pytest.fail("a record file was opened"))
    page = server.request("GET", "/records?per=25", keys["read"]).body.decode()
    assert "15 record(s); page 1 of 1" in page
    assert page.count('<tr>\n<td class="id">') == 15
    first = server.request("GET", "/records?name=cat-*&sort=name&order=asc&per=25&page=1", keys["read"]).body
    names = re.findall(rb"<td>(cat-\d\d)</td>", first)
    assert names == sorted(names) and len(names) == 12
    desc = re.findall(rb"<td>(cat-\d\d)</td>", server.request(
        "GET", "/records?name=cat-*&sort=name&order=desc", keys["read"]).body)
    assert desc == names[::-1]
    assert b"1 record(s)" in server.request("GET", "/records?kind=layout", keys["read"]).body
    assert b"1 record(s)" in server.request("GET", "/records?q=unrelated", keys["read"]).body
    assert b"0 record(s)" in server.request("GET", "/records?q=%25", keys["read"]).body  # LIKE escaped
    monkeypatch.undo()
    for i in range(40):
        store.put("design", f"more-{i:02d}", design_meta(), {"height": Array(np.full((1, 1), i * 1e-9), "m")})
    p2 = server.request("GET", "/records?per=25&page=2&sort=created&order=asc", keys["read"]).body.decode()
    assert "55 record(s); page 2 of 3" in p2 and p2.count('<tr>\n<td class="id">') == 25
    assert "page=3" in p2 and "page=1" in p2


def test_record_page_shows_metadata_lineage_arrays_and_images(store, served, keys):
    a, lay, _ = lineage(store)
    server = served(store)
    page = server.request("GET", f"/records/{a.id}", keys["read"]).body
    text = page.decode()
    assert "<td>pitch_m</td><td><code>[1e-06, 1e-06]</code></td><td>m</td>" in text
    assert f'href="/records/{lay.id}">layout:lens@1</a>' in text  # its child
    assert "300 × 200</td><td>&lt;f8</td><td>m</td>" in text and "2 µm × 2 µm" in text
    assert f'href="/records/{a.id}/bundle"' in text
    assert "<polyline" in text  # the 1-D loss as a profile
    (img,) = _pngs(page)
    assert img.size == (200, 300)
    pixels = np.asarray(img.convert("RGB"))
    height = a.read("height")
    lut = images._lut()
    expected = lut[np.clip(((height - height.min()) / np.ptp(height) * 255).round().astype(int), 0, 255)]
    np.testing.assert_array_equal(pixels, expected)  # drawn sample for sample, viridis, full range
    # the scale bar: 200 px of 2 µm = 400 µm, a fifth 80 µm -> a 50 µm bar of 25 px
    assert '<span class="scale-text">50 µm</span>' in text and 'width="25" height="4"' in text
    lay_page = server.request("GET", f"/records/{lay.id}", keys["read"]).body
    assert f'href="/records/{a.id}">design:lens@1</a>' in lay_page.decode()  # its parent
    (small,) = _pngs(lay_page)
    assert small.size == (5, 4) and 'width="40" height="32"' in lay_page.decode()  # drawn 8x larger
    # 5 samples of 2 µm drawn as 40 px of 0.25 µm: a fifth of 10 µm is a 2 µm bar of 8 px
    assert '<span class="scale-text">2 µm</span>' in lay_page.decode()
    assert 'width="8" height="4"' in lay_page.decode()


def test_a_window_reads_only_its_chunks(store, served, keys):
    """A record with a damaged chunk far from the window still shows the window; the whole view fails."""
    data = np.arange(1024 * 1024, dtype=np.float32).reshape(1024, 1024)
    with store.writer("design", "big", design_meta()) as w:
        w.add_array("height", data * 1e-12, "m", pitch=(1e-6, 1e-6), chunks=(128, 128))
    rec = w.record
    with h5py.File(rec.path, "r") as f:
        info = f["entry"]["height"]["data"].id.get_chunk_info_by_coord((896, 896))
    with open(rec.path, "r+b") as f:
        f.seek(info.byte_offset + 10)
        f.write(b"\xff\xff\xff\xff")
    server = served(store)
    window = server.request("GET", f"/records/{rec.id}/arrays/height?y0=0&y1=256&x0=0&x1=512", keys["read"])
    assert window.status == 200
    (img,) = _pngs(window.body)
    assert img.size == (512, 256)
    assert b"rows 0\xe2\x80\x93256, columns 0\xe2\x80\x93512, every 1 sample" in window.body
    whole = server.request("GET", f"/records/{rec.id}/arrays/height", keys["read"])
    assert whole.status == 500 and b"labflow verify" in whole.body


def test_views_and_scale_bars():
    assert images.view_of((10_000, 20_000)) == images.View(0, 10_000, 0, 20_000, 20)
    assert images.view_of((10_000, 20_000)).size == (500, 1000)
    assert images.view_of((100, 100), (-5, 50, 90, 500)) == images.View(0, 50, 90, 100, 1)
    assert images.scale_bar(2e-6, 200) == (5e-5, 25)
    assert images.scale_bar(250e-9, 1000) == (5e-5, 200)
    assert images.scale_bar(1.0, 3) == (1.0, 1)  # never shorter than a pixel
    assert images.si_length(2e-5) == "20 µm" and images.si_length(3e-3) == "3 mm"
    assert images.si_length(0.0) == "0 m"


def test_record_page_shows_the_run_that_made_it_with_its_parameters(store, served, keys):
    a, _, _ = lineage(store)
    run = store.put("run", "design.hologram", {
        "recipe": "design.hologram", "config": {"pitch_m": 2e-6, "steps": 40, "optimiser": {"lr": 0.05}},
        "inputs": [], "outputs": [a.id], "labflow_version": "0.1.0", "git_commit": None, "host": "gpu-1",
        "started": "2026-12-01T10:00:00+00:00", "ended": "2026-12-01T10:00:03+00:00", "wall_time_s": 3.25,
        "peak_memory_bytes": 1000})
    text = served(store).request("GET", f"/records/{a.id}", keys["read"]).body.decode()
    assert f'Made by <a href="/records/{run.id}">run:design.hologram@1</a>' in text
    assert "<td>pitch_m</td><td><code>2e-06</code></td><td>m</td>" in text
    assert "<td>optimiser.lr</td><td><code>0.05</code></td>" in text and "3.25 s" in text


def test_lineage_graph_links_every_ancestor_left_to_right(store, served, keys):
    a, lay, other = lineage(store)
    psf = store.put("design", "psf-report", design_meta(), {"height": Array(np.ones((2, 2)) * 1e-7, "m")},
                    parents=[lay.id, other.id, a.id])
    server = served(store)
    text = server.request("GET", f"/records/{psf.id}/lineage", keys["read"]).body.decode()
    boxes = dict(re.findall(r'<a href="/records/([0-9a-f]{64})"><g class="node"><rect x="(\d+)"', text))
    assert set(boxes) == {a.id, lay.id, other.id, psf.id}
    x = {rid: int(v) for rid, v in boxes.items()}
    assert x[a.id] == x[other.id] < x[lay.id] < x[psf.id]  # raw inputs left, generation by generation
    assert text.count('class="edge"') == 4  # psf <- lay, other, a; lay <- a
    record_page = server.request("GET", f"/records/{psf.id}", keys["read"]).body.decode()
    assert f'href="/records/{psf.id}/lineage"' in record_page
    with store.catalog.connect() as con:  # a parent the store does not hold is drawn, marked, not linked
        con.execute("DELETE FROM records WHERE id=?", (other.id,))
    text = server.request("GET", f"/records/{psf.id}/lineage", keys["read"]).body.decode()
    assert f"{other.id[:12]} (not in this store)" in text and f'href="/records/{other.id}"' not in text
