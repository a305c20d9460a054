"""Layouts made by other tools (KLayout, gdsfactory, LinkCAD): GDSII/OASIS polygons onto the pitch grid.

Layer = gray by default. Snapping rounds each vertex to its nearest grid point; a polygon it
collapses to no area writes nothing.
"""

from __future__ import annotations

import sys
import tempfile
from pathlib import Path
from typing import TYPE_CHECKING

from labflow.child_process import ask_child
from labflow.errors import InputError

if TYPE_CHECKING:
    import numpy as np

    from labflow.handoff.raster import Polygons

READER = [sys.executable, "-m", "labflow.handoff.vector_reader"]


RASTER_BYTES_PER_PX = 64  # peak memory of an import per pixel: 56 B measured (peak RSS, 9 and 16 Mpx)


def read_timeout_s(size_bytes: int) -> float:
    """How long the child may read and rasterise a layout (wall clock, and CPU time by its own
    limit): two minutes plus a second per 2 MB."""
    return 120.0 + size_bytes / 2e6


def rasterise_vector_file(path: Path, pitch_m: float, levels: int, layer_map: tuple[str, ...],
                          snap: bool, *, budget_bytes: int | None = None):
    """:func:`rasterise_here`, run in a limited child process (:mod:`labflow.handoff.vector_reader`).

    gdstk aborts its process on some damaged files and could loop on others: here that ends only
    the child, and the file is reported as damaged. The child's memory (``RLIMIT_AS``) and CPU
    time (:func:`read_timeout_s`) are limited by the kernel, and it dies with this process
    (:func:`labflow.child_process.ask_child`). Same arguments and result as :func:`rasterise_here`.
    """
    import numpy as np

    path = Path(path)
    with tempfile.TemporaryDirectory(prefix="labflow-layout-") as tmp:
        out = Path(tmp) / "gray.npy"
        request = {"path": str(path.resolve()), "pitch_m": pitch_m, "levels": levels,
                   "layer_map": list(layer_map), "snap": snap, "out": str(out), "budget_bytes": budget_bytes}
        reply = ask_child(READER, request, read_timeout_s(path.stat().st_size), f"layout {path}", "gdstk",
                          "the file is damaged, export it again")
        return np.load(out, allow_pickle=False), reply["levels"], reply["extra"]


def raster_bytes(shape: tuple[int, int]) -> int:
    """Memory to rasterise a layout of ``shape`` pixels, bytes (:data:`RASTER_BYTES_PER_PX` each)."""
    return (shape[0] + 1) * (shape[1] + 1) * RASTER_BYTES_PER_PX


def _require_raster_memory(path: Path, shape: tuple[int, int], pitch_nm: int,
                           budget_bytes: int | None) -> None:
    """Refuse, before any pixel is allocated, a raster that needs more memory than there is."""
    from labflow.child_process import gigabytes, memory_budget_bytes

    if budget_bytes is None:
        budget_bytes = memory_budget_bytes()
    need = raster_bytes(shape)
    if need > budget_bytes:
        raise InputError(f"{path}: the layout is {shape[0]:,} x {shape[1]:,} px at {pitch_nm / 1e3:g} µm "
                         f"({gigabytes(need)} to rasterise); this machine has {gigabytes(budget_bytes)} "
                         f"available; use a coarser pitch, or import it where more memory is free")


def _polygon_name(path: Path, polys: Polygons, layer: np.ndarray, datatype: np.ndarray, k: int) -> str:
    x, y = polys.points[polys.offsets[k]]
    return f"{path}: the polygon on layer {layer[k]}/{datatype[k]} starting at ({x / 1e3:g}, {y / 1e3:g}) µm"


def rasterise_here(path: Path, pitch_m: float, levels: int, layer_map: tuple[str, ...], snap: bool,
                   budget_bytes: int | None = None):
    """Gray levels (row 0 = top = largest y) and metadata notes of a GDS/OASIS layout.

    The layout spans the bounding box of all polygons. Every vertex must sit on the pitch grid
    (else refused naming the vertex, unless ``snap`` rounds it to the nearest grid point; a polygon
    snapping collapses to no area writes nothing and does not widen the layout). Polygons of one
    gray may overlap (their union is written); polygons of different grays may not. Refused by
    name: a GDSII record stream that breaks the format's grammar (before gdstk reads it,
    :func:`labflow.io.gds_records.check_records`), references to undefined cells, polygons with
    no area or that cross themselves (the DWL 66 rejects both), and before anything is allocated,
    a hierarchy past the DWL 66 rules, or a flattening or raster that needs more memory than
    ``budget_bytes`` (default: what this process may still allocate).

    Returns
    -------
    tuple
        (gray levels, uint16 up to 65536 levels else uint32, levels,
        ``{"gds_origin_m": lower-left corner, ...}``).
    """
    import numpy as np

    from labflow.handoff.grid import Grid, pitch_nm
    from labflow.handoff.layers import parse_layer_map
    from labflow.handoff.raster import Polygons, crossing_edges, rasterise, require_manhattan
    from labflow.io.gds import read_vector
    from labflow.io.gds_records import check_records

    if path.suffix.lower() not in (".oas", ".oasis"):  # what gdstk would skip without a word
        check_records(path)
    vf = read_vector(path, budget_bytes=budget_bytes)
    if len(vf.top_cells) != 1:
        raise InputError(f"{path} has {len(vf.top_cells)} top cells ({', '.join(map(repr, vf.top_cells[:5]))}"
                         f"); a layout needs exactly one")
    if vf.undefined:
        raise InputError(f"{path} references cell {vf.undefined[0]!r}, which it does not define"
                         f"{f' (and {len(vf.undefined) - 1} more)' if len(vf.undefined) > 1 else ''}; the "
                         f"file is incomplete, export it again with all its cells")
    points, sizes, layer, datatype = vf.flat(str(path), budget_bytes)
    if not sizes.size:
        raise InputError(f"{path} holds no polygons in its top cell {vf.top_cells[0]!r}")
    if layer_map:
        table = {v: g for g, v in parse_layer_map(layer_map, "--layer-map").items()}
        keys = list(zip(layer.tolist(), datatype.tolist()))
        missing = next((k for k in keys if k not in table), None)
        if missing is not None:
            raise InputError(f"{path} has polygons on layer {missing[0]}/{missing[1]}, which the layer map "
                             f"does not list; add GRAY={missing[0]}/{missing[1]}")
        gray_of = np.array([table[k] for k in keys], np.int64)
    else:
        gray_of = layer.copy()  # layer = gray, whatever the datatype
    offsets = np.r_[0, np.cumsum(sizes)].astype(np.int64)
    given = Polygons(points, offsets, gray_of)
    flat = given.signed_area2() == 0
    if flat.any():
        raise InputError(f"{_polygon_name(path, given, layer, datatype, int(np.argmax(flat)))} encloses no "
                         f"area; the DWL 66 rejects such polygons, remove it in the layout tool")
    p = pitch_nm(pitch_m, "--pitch")
    pts = points
    grid_pts = np.rint(pts / p).astype(np.int64)
    off = np.abs(pts - grid_pts * p) > 1e-3
    if off.any() and not snap:
        i = int(np.argmax(off.any(1)))
        raise InputError(f"{path}: vertex ({pts[i, 0] / 1e3:g}, {pts[i, 1] / 1e3:g}) µm is not on the {p} nm "
                         f"pitch grid; give the file's true pitch, or --snap to round vertices to the grid")
    polys = Polygons(grid_pts * p, offsets, gray_of)
    require_manhattan(polys, str(path))
    keep = polys.signed_area2() != 0  # snapping may collapse a polygon: it writes nothing
    if not keep.all():
        grid_pts = grid_pts[np.repeat(keep, sizes)]
        polys = Polygons(grid_pts * p, np.r_[0, np.cumsum(sizes[keep])].astype(np.int64), gray_of[keep])
        layer, datatype = layer[keep], datatype[keep]
        if not len(polys):
            raise InputError(f"{path}: snapping to the {p} nm grid leaves no polygon with area")
    k = crossing_edges(polys)
    if k >= 0:
        raise InputError(f"{_polygon_name(path, polys, layer, datatype, k)} crosses itself"
                         f"{' once snapped to the grid' if off.any() else ''}; the DWL 66 rejects "
                         f"self-crossing polygons, split it in the layout tool")
    lo = grid_pts.min(0)
    shape = (int(grid_pts[:, 1].max() - lo[1]), int(grid_pts[:, 0].max() - lo[0]))
    _require_raster_memory(path, shape, p, budget_bytes)
    polys = Polygons(polys.points - lo * p, polys.offsets, polys.level)
    raster = rasterise(polys, Grid(shape, (p, p)), str(path), union=True)
    if raster.conflict is not None and raster.conflict.any():  # union=True always marks conflicts
        r, c = np.argwhere(raster.conflict)[0]
        x, y = (lo[0] + c + 0.5) * p / 1e3, (lo[1] + shape[0] - r - 0.5) * p / 1e3
        raise InputError(f"{path}: polygons of different gray levels overlap at pixel (row {r}, col {c}), "
                         f"x = {x:g} µm, y = {y:g} µm; a pixel has one level")
    gray = raster.gray
    del raster
    top = int(gray.max())
    levels = levels or (1024 if top < 1024 else 32768)
    if gray.min() < 0 or top >= levels:
        raise InputError(f"{path} has gray level {top} (from its layers), beyond the {levels} levels "
                         f"(0..{levels - 1}); raise levels or give a layer map")
    return gray.astype(np.uint16 if levels <= 65536 else np.uint32), levels, {
        "gds_origin_m": [float(lo[0] * p * 1e-9), float(lo[1] * p * 1e-9)], "top_cell": vf.top_cells[0],
        "snapped": bool(off.any())}
