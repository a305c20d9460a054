"""Layouts made by other tools (KLayout, gdsfactory, LinkCAD): GDSII/OASIS polygons onto the pitch grid.

Layer = gray by default. Snapping rounds each vertex to its nearest grid point; a polygon it
collapses to no area writes nothing.
"""

from __future__ import annotations

import sys
import tempfile
from pathlib import Path

from labflow.child_process import ask_child
from labflow.errors import InputError

READER = [sys.executable, "-m", "labflow.handoff.vector_reader"]


def read_timeout_s(size_bytes: int) -> float:
    """How long the child may read and rasterise a layout: two minutes plus a second per 2 MB."""
    return 120.0 + size_bytes / 2e6


def rasterise_vector_file(path: Path, pitch_m: float, levels: int, layer_map: tuple[str, ...],
                          snap: bool):
    """:func:`rasterise_here`, run in a child process (:mod:`labflow.handoff.vector_reader`).

    gdstk aborts its process on some damaged files and could loop on others: here that ends only
    the child, and the file is reported as damaged. Same arguments and result as
    :func:`rasterise_here`.
    """
    import numpy as np

    path = Path(path)
    with tempfile.TemporaryDirectory(prefix="labflow-layout-") as tmp:
        out = Path(tmp) / "gray.npy"
        request = {"path": str(path.resolve()), "pitch_m": pitch_m, "levels": levels,
                   "layer_map": list(layer_map), "snap": snap, "out": str(out)}
        reply = ask_child(READER, request, read_timeout_s(path.stat().st_size), f"layout {path}", "gdstk",
                          "the file is damaged, export it again")
        return np.load(out, allow_pickle=False), reply["levels"], reply["extra"]


def rasterise_here(path: Path, pitch_m: float, levels: int, layer_map: tuple[str, ...], snap: bool):
    """Gray levels (row 0 = top = largest y) and metadata notes of a GDS/OASIS layout.

    The layout spans the bounding box of all polygons. Every vertex must sit on the pitch grid
    (else refused naming the vertex, unless ``snap`` rounds it to the nearest grid point).
    Polygons of one gray may overlap (their union is written); polygons of different grays may not.

    Returns
    -------
    tuple
        (gray levels as int64, levels, ``{"gds_origin_m": lower-left corner, ...}``).
    """
    import numpy as np

    from labflow.handoff.grid import Grid, pitch_nm
    from labflow.handoff.layers import parse_layer_map
    from labflow.handoff.raster import Polygons, rasterise
    from labflow.io.gds import read_vector

    vf = read_vector(path)
    if len(vf.top_cells) != 1:
        raise InputError(f"{path} has {len(vf.top_cells)} top cells ({', '.join(vf.top_cells[:5])}); "
                         f"a layout needs exactly one")
    points, sizes, layer, datatype = vf.flat()
    if not sizes.size:
        raise InputError(f"{path} holds no polygons in its top cell {vf.top_cells[0]}")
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
    p = pitch_nm(pitch_m, "--pitch")
    pts = points
    grid_pts = np.rint(pts / p).astype(np.int64)
    off = np.abs(pts - grid_pts * p) > 1e-3
    if off.any() and not snap:
        i = int(np.argmax(off.any(1)))
        raise InputError(f"{path}: vertex ({pts[i, 0] / 1e3:g}, {pts[i, 1] / 1e3:g}) µm is not on the {p} nm "
                         f"pitch grid; give the file's pitch, or --snap to round vertices to the grid")
    lo = grid_pts.min(0)
    shape = (int(grid_pts[:, 1].max() - lo[1]), int(grid_pts[:, 0].max() - lo[0]))
    polys = Polygons((grid_pts - lo) * p, np.r_[0, np.cumsum(sizes)].astype(np.int64), gray_of)
    raster = rasterise(polys, Grid(shape, (p, p)), str(path), union=True)
    if raster.conflict is not None and raster.conflict.any():  # union=True always marks conflicts
        r, c = np.argwhere(raster.conflict)[0]
        x, y = (lo[0] + c + 0.5) * p / 1e3, (lo[1] + shape[0] - r - 0.5) * p / 1e3
        raise InputError(f"{path}: polygons of different gray levels overlap at pixel (row {r}, col {c}), "
                         f"x = {x:g} µm, y = {y:g} µm; a pixel has one level")
    gray = raster.gray
    top = int(gray.max())
    levels = levels or (1024 if top < 1024 else 32768)
    if gray.min() < 0 or top >= levels:
        raise InputError(f"{path} has gray level {top} (from its layers), beyond the {levels} levels "
                         f"(0..{levels - 1}); raise levels or give a layer map")
    return gray, levels, {"gds_origin_m": [float(lo[0] * p * 1e-9), float(lo[1] * p * 1e-9)],
                          "top_cell": vf.top_cells[0], "snapped": bool(off.any())}
