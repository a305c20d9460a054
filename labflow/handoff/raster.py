"""Polygons back onto the pitch grid: exact, vectorised rasterisation of Manhattan polygons.

Each polygon's vertical edges add its orientation-corrected winding number to the pixels to their
left (a 2-D difference array summed by two cumulative sums), so every pixel learns how many
polygons cover its centre and which level they carry. Overlaps show as a count above 1; nothing
is sampled, so the result is exact for any polygon whose vertices sit on pixel corners.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np

from labflow.errors import InputError
from labflow.handoff.grid import Grid
from labflow.handoff.rects import Rects


@dataclass(frozen=True, eq=False)
class Polygons:
    """Polygons as one vertex table: polygon ``i`` is ``points[offsets[i]:offsets[i+1]]``.

    Attributes
    ----------
    points : numpy.ndarray
        (N, 2) int64 vertices (x, y) in nm, not repeating the first vertex at the end.
    offsets : numpy.ndarray
        (n + 1,) int64 start of each polygon in ``points``.
    level : numpy.ndarray
        (n,) int64 gray level of each polygon.
    """

    points: np.ndarray
    offsets: np.ndarray
    level: np.ndarray

    def __len__(self) -> int:
        return int(self.level.size)

    @property
    def n_vertices(self) -> np.ndarray:
        """Vertices of each polygon."""
        return np.diff(self.offsets)

    @classmethod
    def from_rects(cls, rects: Rects, grid: Grid) -> Polygons:
        """The 4-corner polygons (counter-clockwise in GDS coordinates) of pixel rectangles."""
        x0, x1 = grid.x_nm(rects.c0), grid.x_nm(rects.c1)
        y0, y1 = grid.y_nm(rects.r1), grid.y_nm(rects.r0)
        pts = np.stack([np.stack([x0, y0], -1), np.stack([x1, y0], -1), np.stack([x1, y1], -1),
                        np.stack([x0, y1], -1)], axis=1).reshape(-1, 2)
        return cls(pts.astype(np.int64), np.arange(len(rects) + 1, dtype=np.int64) * 4,
                   rects.level.astype(np.int64))

    @classmethod
    def concat(cls, parts: list[Polygons]) -> Polygons:
        """All polygons of ``parts`` in one table."""
        if not parts:
            return cls(np.zeros((0, 2), np.int64), np.zeros(1, np.int64), np.zeros(0, np.int64))
        sizes = np.concatenate([p.n_vertices for p in parts])
        return cls(np.concatenate([p.points for p in parts]), np.r_[0, np.cumsum(sizes)].astype(np.int64),
                   np.concatenate([p.level for p in parts]))

    def edges(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(start, end, polygon index) of every edge, the closing edge included."""
        return self._edges

    @cached_property
    def _next(self) -> np.ndarray:
        """Index of the next vertex of each vertex's polygon (the first after the last)."""
        nxt = np.arange(1, self.points.shape[0] + 1)
        has = self.n_vertices > 0
        nxt[self.offsets[1:][has] - 1] = self.offsets[:-1][has]
        return nxt

    @cached_property
    def rectangles(self) -> np.ndarray | None:
        """(n, 4) x0, y0, x1, y1 when every polygon is an axis-parallel rectangle with area, else None."""
        if not len(self) or not np.all(self.n_vertices == 4):
            return None
        p = self.points.reshape(-1, 4, 2)
        a = ((p[:, 0, 0] == p[:, 1, 0]) & (p[:, 1, 1] == p[:, 2, 1]) & (p[:, 2, 0] == p[:, 3, 0])
             & (p[:, 3, 1] == p[:, 0, 1]))
        b = ((p[:, 0, 1] == p[:, 1, 1]) & (p[:, 1, 0] == p[:, 2, 0]) & (p[:, 2, 1] == p[:, 3, 1])
             & (p[:, 3, 0] == p[:, 0, 0]))
        lo, hi = p.min(1), p.max(1)
        if not np.all((a | b) & np.all(hi > lo, axis=1)):
            return None
        return np.concatenate([lo, hi], axis=1)

    @cached_property
    def _edges(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        n = self.points.shape[0]
        owner = np.repeat(np.arange(len(self)), self.n_vertices)
        nxt = np.arange(1, n + 1)
        ends = self.offsets[1:] - 1
        nxt[ends[self.n_vertices > 0]] = self.offsets[:-1][self.n_vertices > 0]
        return self.points, self.points[nxt], owner

    def signed_area2(self) -> np.ndarray:
        """Twice each polygon's signed area (nm², positive counter-clockwise), float64."""
        return self._area2

    @cached_property
    def _area2(self) -> np.ndarray:
        a, b, owner = self.edges()
        cross = a[:, 0].astype(np.float64) * b[:, 1] - b[:, 0].astype(np.float64) * a[:, 1]
        return np.bincount(owner, cross, minlength=len(self))


@dataclass(frozen=True, eq=False)
class Raster:
    """Polygons rasterised to the grid.

    Attributes
    ----------
    gray : numpy.ndarray
        Level of the polygon covering each pixel centre (0 where none; meaningless where ``count > 1``).
    count : numpy.ndarray
        Polygons covering each pixel centre.
    conflict : numpy.ndarray or None
        With ``union``: where polygons of different levels cover one pixel centre.
    """

    gray: np.ndarray
    count: np.ndarray
    conflict: np.ndarray | None = None

    @property
    def overlaps(self) -> int:
        """Pixels covered by more than one polygon."""
        return int(np.count_nonzero(self.count > 1))


def on_grid(polys: Polygons, grid: Grid, where: str = "layout file") -> tuple[np.ndarray, np.ndarray]:
    """Vertices as (row edge, column edge) indices; refuses any off the pitch grid or the layout.

    Raises
    ------
    InputError
        Naming the first vertex that is not a multiple of the pitch, or lies outside the layout.
    """
    x, y = polys.points[:, 0], polys.points[:, 1]
    py, px = grid.pitch
    off = (x % px != 0) | (y % py != 0)
    if off.any():
        i = int(np.argmax(off))
        raise InputError(f"{where}: vertex ({x[i] / 1e3:g} µm, {y[i] / 1e3:g} µm) is not on the "
                         f"{px} x {py} nm pitch grid; snap it or give the file's true pitch")
    col, row = x // px, grid.shape[0] - y // py
    out = (col < 0) | (col > grid.shape[1]) | (row < 0) | (row > grid.shape[0])
    if out.any():
        i = int(np.argmax(out))
        w, h = grid.size_nm
        raise InputError(f"{where}: vertex ({x[i] / 1e3:g} µm, {y[i] / 1e3:g} µm) lies outside the "
                         f"layout [0, {w / 1e3:g}] x [0, {h / 1e3:g}] µm")
    return row, col


def require_manhattan(polys: Polygons, where: str = "layout file") -> None:
    """Refuse a polygon with an edge that is neither horizontal nor vertical, naming the edge."""
    a, b, _ = polys.edges()
    bad = (a[:, 0] != b[:, 0]) & (a[:, 1] != b[:, 1])
    if bad.any():
        i = int(np.argmax(bad))
        raise InputError(f"{where}: edge ({a[i, 0] / 1e3:g}, {a[i, 1] / 1e3:g}) -> ({b[i, 0] / 1e3:g}, "
                         f"{b[i, 1] / 1e3:g}) µm is not axis-parallel; a pixel layout holds only "
                         f"Manhattan polygons")


def rasterise(polys: Polygons, grid: Grid, where: str = "layout file", union: bool = False,
              window: tuple[int, int, int, int] | None = None) -> Raster:
    """Rasterise Manhattan polygons with vertices on pixel corners onto ``grid``.

    A pixel's value is the sum over the polygons covering its centre of their level, and its count
    the number of such polygons (each counted +1 whatever its orientation). With ``union``,
    overlapping polygons of one level merge (the value is that level) and ``conflict`` marks the
    pixels where levels differ (found from the sum of squares: equal levels iff c·Σv² = (Σv)²).
    ``window`` = (row0, row1, col0, col1) rasterises only that part of the grid (polygons must lie
    inside it), so memory follows the window, not the layout.
    """
    rect = polys.rectangles
    if rect is None:
        require_manhattan(polys, where)
    row, col = on_grid(polys, grid, where)
    r0, r1, c0, c1 = window or (0, grid.shape[0], 0, grid.shape[1])
    if row.size and (row.min() < r0 or row.max() > r1 or col.min() < c0 or col.max() > c1):
        raise InputError(f"{where}: polygons reach outside the window rows {r0}..{r1}, cols {c0}..{c1}")
    row, col = row - r0, col - c0
    h, w = r1 - r0, c1 - c0
    if rect is not None:  # each rectangle: its right edge +1 and its left edge -1 over its rows
        rr, cc = row.reshape(-1, 4), col.reshape(-1, 4)
        lo, hi = np.repeat(rr.min(1), 2), np.repeat(rr.max(1), 2)
        c = np.stack([cc.max(1), cc.min(1)], 1).ravel()
        s = np.tile(np.array([1, -1]), len(polys))
        lv = np.repeat(polys.level, 2)
    else:
        _, _, owner = polys.edges()
        sign = np.sign(polys.signed_area2()).astype(np.int64)
        nxt = polys._next
        vertical = (col == col[nxt]) & (row != row[nxt])
        i = np.flatnonzero(vertical)
        ra, rb, c = row[i], row[nxt[i]], col[i]
        up = rb < ra  # rows decrease as y increases: an upward edge
        s = np.where(up, 1, -1) * sign[owner[i]]
        lo, hi = np.minimum(ra, rb), np.maximum(ra, rb)
        lv = polys.level[owner[i]]
    size = (h + 1) * (w + 1)
    i_lo, i_hi = lo * (w + 1) + c, hi * (w + 1) + c

    def scatter(weight: np.ndarray) -> np.ndarray:  # bincount: far faster than np.add.at
        out = np.bincount(i_lo, weight, size) - np.bincount(i_hi, weight, size)
        return np.rint(out).astype(np.int64).reshape(h + 1, w + 1)

    count, total = scatter(s.astype(np.float64)), scatter((s * lv).astype(np.float64))
    arrays = [count, total]
    if union:
        arrays.append(scatter((s * lv * lv).astype(np.float64)))
    for a in arrays:
        np.cumsum(a, axis=0, out=a)
        # winding at pixel column j: sum of edges at column edges j+1..W
        a[:, :] = np.cumsum(a[:, ::-1], axis=1)[:, ::-1]
    count, total = count[:h, 1:].copy(), total[:h, 1:].copy()
    if not union:
        return Raster(total, count)
    square = arrays[2][:h, 1:]
    conflict = (count > 1) & (square * count != total * total)
    many = count > 1
    total[many] //= count[many]
    return Raster(total, np.minimum(count, 1), conflict)


def crossing_edges(polys: Polygons) -> int:
    """Index of the first polygon with two edges crossing each other (self-crossing), else -1.

    Checks Manhattan polygons: a horizontal edge crossing a vertical one at interior points of
    both, two collinear edges overlapping (a spike that doubles back), or no area. Rectangles (4
    vertices with positive area) are simple by construction and are passed without pairwise tests.
    """
    if polys.rectangles is not None:
        return -1
    a, b, _ = polys.edges()
    nv = polys.n_vertices
    rect = (nv == 4) & (polys.signed_area2() != 0)
    if rect.any():  # an axis-parallel 4-gon with area is a rectangle iff opposite corners differ
        p = polys.points[polys.offsets[:-1][rect][:, None] + np.arange(4)]
        ok = (((p[:, 0, 0] == p[:, 1, 0]) & (p[:, 1, 1] == p[:, 2, 1]) & (p[:, 2, 0] == p[:, 3, 0])
               & (p[:, 3, 1] == p[:, 0, 1]))
              | ((p[:, 0, 1] == p[:, 1, 1]) & (p[:, 1, 0] == p[:, 2, 0]) & (p[:, 2, 1] == p[:, 3, 1])
                 & (p[:, 3, 0] == p[:, 0, 0])))
        rect[np.flatnonzero(rect)[~ok]] = False
    area2 = polys.signed_area2()
    for k in np.flatnonzero(~rect):  # a polygon's edges are its contiguous run of vertices
        sel = slice(polys.offsets[k], polys.offsets[k + 1])
        pa, pb = a[sel], b[sel]
        horiz = pa[:, 1] == pb[:, 1]
        hx0, hx1 = np.minimum(pa[horiz, 0], pb[horiz, 0]), np.maximum(pa[horiz, 0], pb[horiz, 0])
        hy = pa[horiz, 1]
        vx = pa[~horiz, 0]
        vy0, vy1 = np.minimum(pa[~horiz, 1], pb[~horiz, 1]), np.maximum(pa[~horiz, 1], pb[~horiz, 1])
        if area2[k] == 0 or _collinear_overlap(hy, hx0, hx1) or _collinear_overlap(vx, vy0, vy1):
            return int(k)
        step = max(1, (1 << 22) // max(vx.size, 1))  # horizontal edges at a time: 4 M pairs, bounded memory
        for i in range(0, hy.size, step):
            h0, h1, y = hx0[i:i + step, None], hx1[i:i + step, None], hy[i:i + step, None]
            if ((h0 < vx) & (vx < h1) & (vy0 < y) & (y < vy1)).any():
                return int(k)
    return -1


def _collinear_overlap(line: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> bool:
    """Whether two of the edges ``[lo, hi]`` on the lines ``line`` overlap (share more than a point).

    Sorted by line, then start, two edges overlap somewhere iff some edge starts before the end of
    the one just before it on the same line.
    """
    order = np.lexsort((lo, line))
    line, lo, hi = line[order], lo[order], hi[order]
    return bool(np.any((line[1:] == line[:-1]) & (lo[1:] < hi[:-1])))


def doubled_vertices(polys: Polygons) -> int:
    """Index of the first polygon with two equal consecutive vertices (closing pair included), else -1."""
    if polys.rectangles is not None:
        return -1  # distinct corners by construction
    a, b, owner = polys.edges()
    same = np.all(a == b, axis=1)
    return int(owner[np.argmax(same)]) if same.any() else -1
