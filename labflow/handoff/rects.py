"""Gray levels to rectangles: run lengths along each row, identical runs merged down the rows.

Every pixel of a written level belongs to exactly one rectangle, rectangles never overlap, and
each has 4 vertices (far below the GDSII limit of 8,190). All work is whole-array numpy: the cost
is a few passes over the pixels plus one sort of the runs, never a Python object per pixel.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from labflow.errors import InputError


@dataclass(frozen=True, eq=False)
class Rects:
    """Axis-aligned rectangles in pixel indices: rows ``[r0, r1)``, columns ``[c0, c1)``, one level each.

    All five arrays have one entry per rectangle (int64).
    """

    level: np.ndarray
    r0: np.ndarray
    r1: np.ndarray
    c0: np.ndarray
    c1: np.ndarray

    def __len__(self) -> int:
        return int(self.level.size)

    def shifted(self, rows: int, cols: int) -> Rects:
        """The same rectangles moved by ``rows`` and ``cols`` pixels."""
        return Rects(self.level, self.r0 + rows, self.r1 + rows, self.c0 + cols, self.c1 + cols)

    @classmethod
    def concat(cls, parts: list[Rects]) -> Rects:
        """All rectangles of ``parts`` in one set."""
        if not parts:
            e = np.zeros(0, np.int64)
            return cls(e, e, e, e, e)
        fields = ("level", "r0", "r1", "c0", "c1")
        return cls(*(np.concatenate([getattr(p, f) for p in parts]) for f in fields))


def check_gray(gray: np.ndarray, levels: int, where: str = "layout") -> np.ndarray:
    """``gray`` as an integer array after checking it holds gray levels ``0..levels-1``.

    Raises
    ------
    InputError
        For a non-2-D array, non-integer or non-finite values, or values outside ``0..levels-1``,
        naming the first offending pixel.
    """
    gray = np.asarray(gray)
    if gray.ndim != 2:
        raise InputError(f"{where}: gray levels must be a 2-D image; got shape {gray.shape}")
    if gray.dtype.kind == "f":
        bad = ~np.isfinite(gray) | (gray != np.rint(gray))
        if bad.any():
            r, c = np.argwhere(bad)[0]
            raise InputError(f"{where}: pixel (row {r}, col {c}) holds {float(gray[r, c]):g}, not an integer "
                             f"gray level; quantise the layout first")
        gray = gray.astype(np.int64)
    elif gray.dtype.kind not in "ui" and gray.dtype.kind != "b":
        raise InputError(f"{where}: gray levels must be integers; got dtype {gray.dtype}")
    if gray.size:
        bad = (gray < 0) | (gray >= levels)
        if bad.any():
            r, c = np.argwhere(bad)[0]
            raise InputError(f"{where}: pixel (row {r}, col {c}) has gray {int(gray[r, c])}, outside the "
                             f"layout's {levels} levels 0..{levels - 1}; fix the layout or its levels")
    return gray


def rectangles(gray: np.ndarray, skip_zero: bool = True) -> Rects:
    """Rectangles covering every pixel of ``gray`` (level 0 left out when ``skip_zero``).

    Parameters
    ----------
    gray
        2-D integer gray levels (already checked with :func:`check_gray`); row 0 is the top.

    Returns
    -------
    Rects
        In pixel indices of ``gray``. Runs of equal level along a row become one run; a run with
        the same columns and level as a run in the row above continues that rectangle downward.
    """
    gray = np.asarray(gray)
    h, w = gray.shape
    if gray.size == 0:
        return Rects.concat([])
    start = np.ones((h, w), dtype=bool)
    np.not_equal(gray[:, 1:], gray[:, :-1], out=start[:, 1:])
    if start.all() and not (gray[1:] == gray[:-1]).any():
        return _pixels(gray, skip_zero)
    flat = start.ravel()
    pos = np.flatnonzero(flat)  # run starts in row-major order
    r, c0 = np.divmod(pos, w)
    c1 = np.empty_like(c0)
    c1[:-1] = c0[1:]
    row_last = np.empty(pos.size, dtype=bool)
    np.not_equal(r[1:], r[:-1], out=row_last[:-1])
    row_last[-1] = True
    c1[row_last] = w
    level = gray.ravel()[pos].astype(np.int64)
    # a run continues the rectangle of the run right above it when that run starts at the same
    # column, ends at the same column and has the same level
    above = pos - w
    has = above >= 0
    has[has] = flat[above[has]]
    j = np.cumsum(flat, dtype=np.int64)[np.maximum(above, 0)] - 1
    cont = has & (c1[j] == c1) & (level[j] == level)
    parent = np.where(cont, j, np.arange(pos.size))
    while True:  # pointer jumping to the first run of each rectangle: log2(height) passes
        up = parent[parent]
        if np.array_equal(up, parent):
            break
        parent = up
    heads = np.flatnonzero(~cont)
    rows = np.bincount(parent, minlength=pos.size)[heads]
    keep = level[heads] != 0 if skip_zero else slice(None)
    heads, rows = heads[keep], rows[keep]
    return Rects(level[heads], r[heads], r[heads] + rows, c0[heads], c1[heads])


def _pixels(gray: np.ndarray, skip_zero: bool) -> Rects:
    """:func:`rectangles` of a layout where every pixel differs from its left and upper neighbours:
    a rectangle per pixel, in row-major order, without looking for runs to merge."""
    h, w = gray.shape
    level = gray.ravel().astype(np.int64)
    r, c = np.repeat(np.arange(h, dtype=np.int64), w), np.tile(np.arange(w, dtype=np.int64), h)
    if skip_zero and not level.all():
        keep = level != 0
        level, r, c = level[keep], r[keep], c[keep]
    return Rects(level, r, r + 1, c, c + 1)


def tiled_rectangles(gray: np.ndarray, block: int = 1024, skip_zero: bool = True) -> Rects:
    """:func:`rectangles` over blocks of at most ``block`` x ``block`` pixels (bounded temporaries).

    Rectangles do not cross block edges; coverage and the absence of overlaps are unchanged.
    """
    h, w = gray.shape
    parts = [rectangles(gray[i:i + block, j:j + block], skip_zero).shifted(i, j)
             for i in range(0, h, block) for j in range(0, w, block)]
    return Rects.concat(parts)
