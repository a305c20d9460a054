"""The step-wedge test pattern that calibrates a writer's contrast curve (supplement Fig. S1).

A grid of uniform square patches, each written at one gray level, separated by unexposed gaps and
surrounded by an unexposed margin that serves as the zero-depth reference. Optional crosses in the
four margin corners, written at the highest gray level, let a measurement be registered to the
layout. A stored layout keeps the wedge as its gray map plus a patch table (:func:`patch_table`),
from which :func:`wedge_from_table` rebuilds it.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from labflow.errors import InputError


@dataclass(frozen=True)
class Patch:
    """One patch of the wedge: its grid position, gray level and pixel box.

    ``bbox`` is ``(y0, y1, x0, x1)`` in layout pixels, half-open (``image[y0:y1, x0:x1]``).
    """

    row: int
    col: int
    gray: int
    bbox: tuple[int, int, int, int]


@dataclass(frozen=True)
class StepWedge:
    """A step-wedge layout: the gray-level image, its patch table and fiducial centres.

    Attributes
    ----------
    image : numpy.ndarray
        (H, W) uint16 gray levels, 0 = unexposed.
    patches : tuple of Patch
        One entry per patch, row-major.
    fiducials : tuple of (int, int)
        (y, x) pixel centres of the registration crosses (empty if none were drawn).
    n_levels : int
        Number of gray levels L of the writer; levels are 0..L-1.
    """

    image: np.ndarray
    patches: tuple[Patch, ...]
    fiducials: tuple[tuple[int, int], ...]
    n_levels: int

    @property
    def grays(self) -> np.ndarray:
        """Gray level of each patch, in patch-table order."""
        return np.array([p.gray for p in self.patches])


def default_levels(n_patches: int, n_levels: int) -> np.ndarray:
    """Gray levels spread evenly over 1..L-1, as in Fig. S1 (1..1023 for L = 1024).

    Parameters
    ----------
    n_patches : int
        How many patches (levels) to return.
    n_levels : int
        Number of gray levels L of the writer.
    """
    levels = np.unique(np.round(np.linspace(1, n_levels - 1, n_patches)).astype(int))
    if len(levels) != n_patches:
        raise InputError(
            f"cannot spread {n_patches} distinct patches over gray levels 1..{n_levels - 1}; "
            "use fewer patches or more levels"
        )
    return levels


def _draw_cross(image: np.ndarray, cy: int, cx: int, size: int, width: int, gray: int) -> None:
    arm, w = size // 2, width // 2
    image[cy - arm : cy + arm + 1, cx - w : cx + w + 1] = gray
    image[cy - w : cy + w + 1, cx - arm : cx + arm + 1] = gray


def wedge_shape(shape: tuple[int, int], patch: int, gap: int, margin: int | None = None) -> tuple[int, int]:
    """Size of the :func:`step_wedge` image: along each axis ``n`` patches with ``n - 1`` gaps between
    them, inside a margin each side, ``2 margin + n (patch + gap) - gap``.

    Parameters
    ----------
    shape : (int, int)
        Patch grid (rows, columns).
    patch, gap : int
        Patch side and the gap between neighbouring patches, layout pixels.
    margin : int, optional
        Unexposed border around the grid, layout pixels; defaults to ``2 * gap``.

    Returns
    -------
    (int, int)
        Image rows and columns, layout pixels.
    """
    margin = 2 * gap if margin is None else margin
    rows, cols = shape
    return 2 * margin + rows * (patch + gap) - gap, 2 * margin + cols * (patch + gap) - gap


def wedge_memory_bytes(shape: tuple[int, int], patch: int, gap: int) -> int:
    """Peak memory of drawing and storing a :func:`step_wedge` with the default margin, bytes: its uint16
    image twice, as drawn and as stored (4 B per pixel of :func:`wedge_shape`), and ~256 B of patch
    table per patch.

    Parameters
    ----------
    shape : (int, int)
        Patch grid (rows, columns).
    patch, gap : int
        Patch side and the gap between neighbouring patches, layout pixels.
    """
    height, width = wedge_shape(shape, patch, gap)
    return 4 * height * width + 256 * shape[0] * shape[1]


def step_wedge(
    shape: tuple[int, int] = (7, 7),
    patch: int = 64,
    gap: int = 32,
    *,
    n_levels: int = 1024,
    levels: Sequence[int] | None = None,
    margin: int | None = None,
    fiducials: bool = True,
    fiducial_size: int | None = None,
    fiducial_width: int | None = None,
) -> StepWedge:
    """Build the step-wedge layout.

    Parameters
    ----------
    shape : (int, int)
        Patch grid (rows, columns); Fig. S1 uses 7×7.
    patch : int
        Patch side, in layout pixels.
    gap : int
        Unexposed gap between neighbouring patches, in layout pixels.
    n_levels : int
        Number of gray levels L of the writer (1024 for the DWL 66+); at most 65536.
    levels : sequence of int, optional
        One gray level per patch, row-major, each in 0..L-1. Defaults to
        :func:`default_levels` (evenly spread over 1..L-1).
    margin : int, optional
        Unexposed border around the grid, in layout pixels (the zero-depth reference and the room
        for the fiducials); defaults to ``2 * gap``.
    fiducials : bool
        Draw a cross in each margin corner at gray L-1.
    fiducial_size, fiducial_width : int, optional
        Cross length and line width, in layout pixels; default ``margin // 2`` and
        ``max(1, fiducial_size // 8)``. Even values are drawn one pixel wider, so each cross is
        centred on its fiducial pixel.

    Returns
    -------
    StepWedge
        The uint16 image and its patch table.
    """
    rows, cols = shape
    margin = 2 * gap if margin is None else margin
    if min(rows, cols, patch) < 1 or min(gap, margin) < 0 or not 2 <= n_levels <= 65536:
        raise InputError(
            f"step wedge needs rows, cols, patch >= 1, gap, margin >= 0 and 2 <= L <= 65536; "
            f"got shape={shape}, patch={patch}, gap={gap}, margin={margin}, L={n_levels}"
        )
    grays = default_levels(rows * cols, n_levels) if levels is None else np.asarray(levels)
    if grays.shape != (rows * cols,) or grays.min() < 0 or grays.max() > n_levels - 1:
        raise InputError(
            f"step wedge levels must be {rows * cols} values (one per patch) in 0..{n_levels - 1}; "
            f"got {grays.size} values in {grays.min()}..{grays.max()}"
        )
    pitch = patch + gap
    height, width = wedge_shape(shape, patch, gap, margin)
    image = np.zeros((height, width), np.uint16)
    patches = []
    for i, gray in enumerate(grays.astype(int)):
        r, c = divmod(i, cols)
        y0, x0 = margin + r * pitch, margin + c * pitch
        image[y0 : y0 + patch, x0 : x0 + patch] = gray
        patches.append(Patch(r, c, int(gray), (y0, y0 + patch, x0, x0 + patch)))
    centres: tuple[tuple[int, int], ...] = ()
    if fiducials:
        size = margin // 2 if fiducial_size is None else fiducial_size
        line = max(1, size // 8) if fiducial_width is None else fiducial_width
        if not 1 <= line <= size < margin:
            raise InputError(
                f"fiducial crosses need 1 <= width <= size < margin; got width={line}, "
                f"size={size}, margin={margin} px; enlarge the margin or pass fiducials=False"
            )
        lo, hi_y, hi_x = margin // 2, height - margin // 2 - 1, width - margin // 2 - 1
        centres = ((lo, lo), (lo, hi_x), (hi_y, lo), (hi_y, hi_x))
        for cy, cx in centres:
            _draw_cross(image, cy, cx, size, line, n_levels - 1)
    return StepWedge(image, tuple(patches), centres, n_levels)


def patch_table(wedge: StepWedge) -> list[list[int]]:
    """The wedge's patches as ``[row, col, gray, y0, x0, y1, x1]`` rows (pixels, half-open boxes)."""
    return [[p.row, p.col, p.gray, p.bbox[0], p.bbox[2], p.bbox[1], p.bbox[3]] for p in wedge.patches]


def wedge_from_table(gray: np.ndarray, extra: Mapping[str, Any], levels: int, where: str) -> StepWedge:
    """Rebuild the :class:`StepWedge` of a stored step-wedge layout from its gray map and table.

    Parameters
    ----------
    gray : numpy.ndarray
        (H, W) gray levels of the layout record.
    extra : mapping
        The stored layout's ``extra`` metadata, with ``patches`` (rows of :func:`patch_table`)
        and ``fiducials`` ((y, x) pixel centres).
    levels : int
        Number of gray levels L of the writer.
    where : str
        The record's reference, for messages.

    Returns
    -------
    StepWedge

    Raises
    ------
    InputError
        If the table is missing or malformed, or a patch box does not hold its gray level in
        ``gray``.
    """
    if not extra.get("patches"):
        raise InputError(f"{where} has no step-wedge patch table (extra.patches); "
                         f"make the wedge with recipe layout.step-wedge")
    patches = []
    for i, entry in enumerate(extra["patches"]):
        try:
            row, col, level, y0, x0, y1, x1 = (int(v) for v in entry)
        except (TypeError, ValueError):
            raise InputError(f"{where}: step-wedge patch table row {i} is {entry!r}, not 7 integers "
                             f"[row, col, gray, y0, x0, y1, x1]; remake the wedge with recipe "
                             f"layout.step-wedge") from None
        box = gray[max(y0, 0):y1, max(x0, 0):x1]
        if box.shape != (y1 - y0, x1 - x0) or box.size == 0 or (box != level).any():
            raise InputError(f"{where}: patch ({row}, {col}) box y {y0}..{y1}, x {x0}..{x1} does not "
                             f"hold gray {level} in the {gray.shape} image; the table and image disagree")
        patches.append(Patch(row, col, level, (y0, y1, x0, x1)))
    fiducials = tuple((int(y), int(x)) for y, x in extra.get("fiducials", ()))
    return StepWedge(gray, tuple(patches), fiducials, levels)
