"""The band painter (labflow.handoff.band_check._Painter): cover counts and grays of placed rectangles,
one-pixel ones counted at their pixel and larger ones through the difference grids, equal to painting
every rectangle pixel by pixel."""

from __future__ import annotations

import numpy as np
import pytest

from labflow.handoff import band_check
from labflow.handoff.band_check import _Painter

H, W, PY, PX = 37, 29, 1000, 700  # rows, columns; nm per pixel


def _rects(rng, n, big):
    """``n`` rectangles on the pixel grid (x0, y0, x1, y1 nm, layer, datatype), a ``big`` share larger
    than one pixel; some overlap."""
    r0, c0 = rng.integers(0, H, n), rng.integers(0, W, n)
    tall = np.where(rng.random(n) < big, rng.integers(1, 6, n), 1)
    wide = np.where(rng.random(n) < big, rng.integers(1, 6, n), 1)
    r1, c1 = np.minimum(r0 + tall, H), np.minimum(c0 + wide, W)
    layer = rng.integers(0, 4, n)
    return (c0 * PX, (H - r1) * PY, c1 * PX, (H - r0) * PY, layer, np.zeros(n, np.int64))


def _naive(rects, band, dx, dy):
    count, gray = np.zeros((H, W), np.int64), np.zeros((H, W), np.int64)
    for x0, y0, x1, y1, layer, _ in zip(*rects):
        rows = slice(H - (y1 + dy) // PY, H - (y0 + dy) // PY)
        cols = slice((x0 + dx) // PX, (x1 + dx) // PX)
        count[rows, cols] += 1
        gray[rows, cols] += 10 * layer + 3
    return count[band[0]:band[1]], gray[band[0]:band[1]]


@pytest.mark.parametrize("big", [0.0, 0.3, 1.0])
@pytest.mark.parametrize("corners", [8, 1 << 22])  # flushed many times, and once
def test_counts_and_grays_equal_painting_pixel_by_pixel(monkeypatch, big, corners):
    monkeypatch.setattr(band_check, "CORNERS", corners)
    rng = np.random.default_rng(int(big * 10) + corners)
    lut, grays = np.arange(4) * 65536, 10 * np.arange(4) + 3
    for band in ((0, H), (5, 19), (36, 37)):
        for n in (1, 40, 400):
            parts = [_rects(rng, n, big) for _ in range(3)]
            paint = _Painter(band, (H, W), (PY, PX), lut, grays)
            for rects in parts:
                paint.add(rects, 0, 0)
            count, gray = paint.result()
            want = [_naive(rects, band, 0, 0) for rects in parts]
            want_count = sum(c for c, _ in want)
            assert np.array_equal(count, want_count)
            one = want_count == 1  # a gray is a pixel's own only where one rectangle covers it
            assert np.array_equal(gray[one], sum(g for _, g in want)[one])
            assert gray.dtype == np.uint16 and count.dtype == np.int64


def test_placement_offsets_move_both_kinds():
    rng = np.random.default_rng(3)
    lut, grays = np.arange(4) * 65536, 10 * np.arange(4) + 3
    rects = _rects(rng, 60, 0.5)
    dx, dy = -2 * PX, -3 * PY  # rectangles drawn 2 px right and 3 px up of where they are placed
    shifted = (rects[0] - dx, rects[1] - dy, rects[2] - dx, rects[3] - dy, *rects[4:])
    paint = _Painter((0, H), (H, W), (PY, PX), lut, grays)
    paint.add(shifted, dx, dy)
    count, gray = paint.result()
    want_count, want_gray = _naive(rects, (0, H), 0, 0)
    assert np.array_equal(count, want_count)
    assert np.array_equal(gray[want_count == 1], want_gray[want_count == 1])


def test_an_empty_band_is_uncovered():
    paint = _Painter((3, 9), (H, W), (PY, PX), np.zeros(1, np.int64), np.ones(1, np.int64))
    count, gray = paint.result()
    assert count.shape == gray.shape == (6, W) and not count.any() and not gray.any()
