"""One band of rows painted from placed rectangles by filling their pixels; overlaps found by counting.

:class:`Fill` writes each rectangle's gray into its pixels and marks them covered: a rectangle
of many pixels by slicing, small ones (up to :data:`SMALL` pixels) all at once by expanding them
into pixel indices with ``np.repeat`` and a cumulative sum, a group of at most :data:`GROUP`
pixels at a time. The pixels of the rectangles (clipped to the band) are summed as they come:
they cover every pixel at most once exactly when that sum equals the number of pixels marked,
so an overlap is always found, and a sum beyond the band's pixels stops the filling at once.
Where that happens :meth:`Fill.result` gives ``None`` and the caller paints the band again with
per-pixel cover counts to name the first pixel covered twice.

Time: one scatter of a gray and one of a mark per covered pixel, plus a few passes over the
rectangles; no pass over the band's pixels but the final count of marks. Memory: the band's
gray (2 bytes a pixel) and marks (1 byte a pixel), and at most :data:`GROUP` pixel indices.
"""

from __future__ import annotations

import numpy as np

SMALL = 1024  # pixels of a rectangle expanded into indices; larger ones are sliced
GROUP = 1 << 20  # pixel indices expanded at a time


def _expand(start: np.ndarray, count: np.ndarray, step: int) -> tuple[np.ndarray, np.ndarray]:
    """``start[i] + step * k`` for ``k < count[i]`` of every ``i``, and the ``i`` of each."""
    which = np.repeat(np.arange(start.size), count)
    first = np.cumsum(count) - count
    return start[which] + step * (np.arange(which.size) - first[which]), which


class Fill:
    """Gray and cover of the band of rows ``band = (r0, r1)`` of a ``shape`` layout of ``pitch`` nm,
    from rectangles ``(x0, y0, x1, y1, layer, datatype)`` (nm, inside the layout, grid-aligned:
    checked before painting) and the level table ``lut`` (sorted keys ``layer * 65536 +
    datatype``) with their ``grays``."""

    def __init__(self, band: tuple[int, int], shape: tuple[int, int], pitch: tuple[int, int],
                 lut: np.ndarray, grays: np.ndarray) -> None:
        self.band, self.shape, self.pitch, self.lut, self.grays = band, shape, pitch, lut, grays
        self.pixels = (band[1] - band[0]) * shape[1]
        self.gray = np.zeros(self.pixels, np.uint16)
        self.covered = np.zeros(self.pixels, bool)
        self.area = 0  # pixels of the rectangles added, overlaps counted as often as covered

    def add(self, rects: tuple[np.ndarray, ...], dx: int, dy: int) -> None:
        """Rectangles placed at ``(dx, dy)`` nm; those outside the band are passed over."""
        if self.area > self.pixels:
            return  # an overlap is certain: the band is painted again by cover counts
        (r0, r1), (h, w), (py, px) = self.band, self.shape, self.pitch
        x0, y0, x1, y1, layer, datatype = rects
        top = np.maximum(h - (y1 + dy) // py, r0)
        bottom = np.minimum(h - (y0 + dy) // py, r1)
        keep = np.flatnonzero(top < bottom)
        if not keep.size:
            return
        if keep.size < top.size:
            top, bottom, x0, x1 = top[keep], bottom[keep], x0[keep], x1[keep]
            layer, datatype = layer[keep], datatype[keep]
        c0 = (x0 + dx) // px
        rows, cols = bottom - top, (x1 + dx) // px - c0
        size = rows * cols
        self.area += int(size.sum())
        if self.area > self.pixels:
            return
        gray = self.grays[np.searchsorted(self.lut, layer * 65536 + datatype)].astype(np.uint16)
        start = (top - r0) * w + c0
        small = size <= SMALL
        if not small.all():
            self._slices(start[~small], rows[~small], cols[~small], gray[~small])
            start, rows, cols, gray, size = start[small], rows[small], cols[small], gray[small], size[small]
        bounds = np.searchsorted(np.cumsum(size), np.arange(GROUP, int(size.sum()), GROUP), "right")
        for lo, hi in zip(np.r_[0, bounds], np.r_[bounds, size.size]):
            self._small(start[lo:hi], rows[lo:hi], cols[lo:hi], gray[lo:hi])

    def _small(self, start: np.ndarray, rows: np.ndarray, cols: np.ndarray, gray: np.ndarray) -> None:
        if (rows != 1).any():
            start, which = _expand(start, rows, self.shape[1])
            cols, gray = cols[which], gray[which]
        if (cols != 1).any():
            start, which = _expand(start, cols, 1)
            gray = gray[which]
        self.gray[start] = gray
        self.covered[start] = True

    def _slices(self, start: np.ndarray, rows: np.ndarray, cols: np.ndarray, gray: np.ndarray) -> None:
        w = self.shape[1]
        g2, c2 = self.gray.reshape(-1, w), self.covered.reshape(-1, w)
        for s, nr, nc, g in zip(start.tolist(), rows.tolist(), cols.tolist(), gray.tolist()):
            r, c = divmod(s, w)
            g2[r:r + nr, c:c + nc] = g
            c2[r:r + nr, c:c + nc] = True

    def result(self) -> tuple[np.ndarray, np.ndarray] | None:
        """Gray (uint16) and covered (bool) of the band's pixels, or ``None`` where some pixel is
        covered more than once (the rectangles' pixels outnumber those marked)."""
        if self.area > self.pixels or int(np.count_nonzero(self.covered)) != self.area:
            return None
        shape = (self.band[1] - self.band[0], self.shape[1])
        return self.gray.reshape(shape), self.covered.reshape(shape)
