"""A layout where every pixel differs from its left and upper neighbours is a rectangle per pixel, in
row-major order, found without looking for runs to merge; one pair of equal pixels one above the other
is merged as before."""

from __future__ import annotations

import numpy as np
import pytest

from labflow.handoff.rects import rectangles


def _noise(h: int, w: int) -> np.ndarray:
    r, c = np.indices((h, w))
    return ((r + 2 * c) % 1023 + 1).astype(np.uint16)  # the benchmark's worst case


@pytest.mark.parametrize("skip_zero", [True, False])
@pytest.mark.parametrize("zeros", [False, True])
def test_every_pixel_its_own_rectangle_in_row_major_order(skip_zero, zeros):
    gray = _noise(37, 53)
    if zeros:
        gray[gray % 7 == 0] = 0  # 0 where a neighbour is never 0 too
        assert not (np.diff(gray, axis=1) == 0).any() and not (gray[1:] == gray[:-1]).any()
    rc = rectangles(gray, skip_zero)
    at = np.argwhere(gray != 0) if skip_zero else np.argwhere(np.ones_like(gray, bool))
    assert np.array_equal(rc.r0, at[:, 0]) and np.array_equal(rc.c0, at[:, 1])
    assert np.array_equal(rc.r1, rc.r0 + 1) and np.array_equal(rc.c1, rc.c0 + 1)
    assert np.array_equal(rc.level, gray[at[:, 0], at[:, 1]]) and rc.level.dtype == np.int64


def test_one_pixel_equal_to_the_one_above_it_merges_with_it():
    gray = _noise(20, 30)
    gray[6, 4] = gray[5, 4]
    rc = rectangles(gray)
    assert len(rc) == gray.size - 1
    tall = np.flatnonzero(rc.r1 - rc.r0 == 2)
    assert tall.tolist() == [int(np.flatnonzero((rc.r0 == 5) & (rc.c0 == 4))[0])]
    cover = np.zeros(gray.shape, int)
    for r0, r1, c0, c1 in zip(rc.r0, rc.r1, rc.c0, rc.c1):
        cover[r0:r1, c0:c1] += 1
    assert (cover == 1).all()
