"""A band filled pixel by pixel (labflow.handoff.paint.Fill) holds what the cover-count painter paints, for
rectangles of every size (sliced or expanded into indices, in groups), and gives way wherever two overlap."""

from __future__ import annotations

import numpy as np
import pytest

from labflow.handoff import paint
from labflow.handoff.band_check import _Painter
from labflow.handoff.rects import rectangles

PITCH = (1000, 1000)
LUT, GRAYS = np.arange(1, 40) * 65536, np.arange(1, 40)  # layer g, datatype 0 -> gray g


def _layout(seed: int) -> np.ndarray:
    """Blocks of 1 to 120 px a side (so rectangles of one pixel up to some 14,000), levels 0..39."""
    rng = np.random.default_rng(seed)
    h, w = 300, 260
    gray = np.zeros((h, w), np.int64)
    r = 0
    while r < h:
        rows, c = int(rng.choice([1, 2, 7, 40, 120])), 0
        while c < w:
            cols = int(rng.choice([1, 3, 9, 60, 120]))
            gray[r:r + rows, c:c + cols] = rng.integers(0, 40)
            c += cols
        r += rows
    return gray


def _rects(gray: np.ndarray) -> tuple[np.ndarray, ...]:
    h = gray.shape[0]
    rc = rectangles(gray)
    zero = np.zeros(len(rc), int)
    return rc.c0 * 1000, (h - rc.r1) * 1000, rc.c1 * 1000, (h - rc.r0) * 1000, rc.level, zero


def _both(rects, shape, band, batch: int):
    fill = paint.Fill(band, shape, PITCH, LUT, GRAYS)
    old = _Painter(band, shape, PITCH, LUT, GRAYS)
    for i in range(0, rects[0].size, batch):
        part = tuple(a[i:i + batch] for a in rects)
        fill.add(part, 0, 0)
        old.add(part, 0, 0)
    return fill.result(), old.result()


@pytest.mark.parametrize("seed", [1, 2, 3])
@pytest.mark.parametrize("band", [(0, 300), (0, 37), (113, 260), (299, 300)])
def test_a_band_fills_as_the_cover_counts_paint_it(seed, band, monkeypatch):
    monkeypatch.setattr(paint, "GROUP", 5000)  # several groups of pixel indices per batch
    gray = _layout(seed)
    rects = _rects(gray)
    area = (rects[2] - rects[0]) * (rects[3] - rects[1]) // 10**6  # px
    assert (area > paint.SMALL).any() and (area <= 64).any()  # some sliced, some expanded
    filled, (count, want) = _both(rects, gray.shape, band, batch=700)
    assert filled is not None
    got, covered = filled
    r0, r1 = band
    assert np.array_equal(got, want) and np.array_equal(got, gray[r0:r1])
    assert np.array_equal(covered, count == 1) and np.array_equal(covered, gray[r0:r1] != 0)


@pytest.mark.parametrize("extra", ["one pixel", (0, 0, 260, 300), (100, 100, 230, 250)])
def test_any_overlap_gives_way_to_the_cover_counts(extra):
    gray = _layout(4)
    rects = _rects(gray)
    h = gray.shape[0]
    if extra == "one pixel":  # on a written pixel
        r, c = np.argwhere(gray != 0)[1000]
        extra = (c, r, c + 1, r + 1)
    x0, y0, x1, y1 = extra  # px, from the top-left, over rectangles already there
    added = (np.array([x0 * 1000]), np.array([(h - y1) * 1000]), np.array([x1 * 1000]),
             np.array([(h - y0) * 1000]), np.array([3]), np.array([0]))
    rects = tuple(np.concatenate([a, b]) for a, b in zip(rects, added))
    filled, (count, _) = _both(rects, gray.shape, (0, h), batch=1000)
    assert filled is None and (count > 1).any()
