"""The child process that checks a package's GDS/OASIS file: ``python -m labflow.handoff.vector_check``.

Request (:mod:`labflow.child_process`): ``path``, ``format`` (``gds``/``oasis``), ``size_px``,
``pitch_m``, ``table`` (``[layer, datatype, gray]`` rows of the manifest's level table), ``bbox_m``,
``written_levels``, ``out``. The child reads the file with gdstk, checks the structure rules
(units, one top cell, cells and references, depth) and the per-polygon DWL 66 rules, rasterises
it reference by reference onto the pitch grid and, where every rule holds, saves the gray image
to ``out`` (``.npy``, uint16). Reply: ``{"status": "ok", "problems": [...], "image": bool,
"polygons": n, "vertices": n, "per_level": {gray: [polygons, vertices]}, "top_cell", "cells",
"references"}``. gdstk crashes (SIGSEGV, SIGABRT) and hangs on some damaged files: then only this
process dies and the parent reports the file as damaged.

Memory: a count (int16) and a gray (int32) image of the layout's size, plus one reference's
polygons (a GDS is read cell by cell; an OASIS file is read whole, about 150 bytes per polygon).
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

from labflow.errors import InputError
from labflow.handoff.grid import MAX_EXTENT_M, Grid
from labflow.handoff.package import MAX_CELLS_AND_REFS
from labflow.handoff.raster import Polygons, crossing_edges, doubled_vertices, rasterise

MAX_VERTICES = 8190
MAX_REF_DEPTH = 16


def _structure(path: Path, fmt: str, problems: list[str]):
    """The file as gdstk reads it, with the structure rules checked into ``problems``; ``None`` where it
    cannot be used."""
    from labflow.io.gds import read_vector

    try:
        vf = read_vector(path, fmt)
    except InputError as e:
        problems.append(str(e).split(": ", 1)[-1])
        return None
    if fmt == "gds" and not (math.isclose(vf.unit_m, 1e-6, rel_tol=1e-9)
                             and math.isclose(vf.precision_m, 1e-9, rel_tol=1e-9)):
        problems.append(f"units are {vf.unit_m:g} m user / {vf.precision_m:g} m database; the manifest "
                        f"says 1 µm / 1 nm")
    if fmt == "oasis" and not math.isclose(vf.precision_m, 1e-9, rel_tol=1e-9):
        problems.append(f"database unit is {vf.precision_m:g} m, not 1 nm")
    if len(vf.top_cells) != 1:
        problems.append(f"has {len(vf.top_cells)} top cells; a writer needs exactly one")
        return None
    if vf.cells + vf.references > MAX_CELLS_AND_REFS:
        problems.append(f"{vf.cells} cells and {vf.references} references exceed the DWL 66 limit "
                        f"of {MAX_CELLS_AND_REFS}")
    if vf.undefined:
        problems.append(f"references undefined cell {vf.undefined[0]!r}")
    if vf.depth - 1 > MAX_REF_DEPTH:
        problems.append(f"reference depth exceeds {MAX_REF_DEPTH}")
    return vf


def _chunk_polygons(chunk, table: dict[tuple[int, int], int], problems: list[str]) -> Polygons | None:
    """One chunk of polygons in integer nm with their gray levels, and the per-polygon DWL rules."""
    raw, sizes, layer, datatype = chunk
    if not np.isfinite(raw).all() or np.abs(raw).max() > MAX_EXTENT_M * 1e9:
        problems.append("coordinates beyond ±2000 mm of the origin")
        return None
    pts = np.rint(raw).astype(np.int64)
    if np.abs(raw - pts).max() > 1e-3:
        i = int(np.argmax(np.abs(raw - pts).max(1)))
        problems.append(f"vertex ({raw[i, 0]:g}, {raw[i, 1]:g}) nm is not on the 1 nm grid")
        return None
    keys = sorted(table)
    lut = np.array([a * 65536 + b for a, b in keys], np.int64)
    key = layer * 65536 + datatype
    pos = np.clip(np.searchsorted(lut, key), 0, max(len(keys) - 1, 0))
    known = (lut[pos] == key) if len(keys) else np.zeros(key.size, bool)
    if not known.all():
        i = int(np.argmax(~known))
        problems.append(f"polygon on layer {layer[i]}/{datatype[i]}, which the manifest's level table "
                        f"does not list")
        return None
    grays = np.array([table[k] for k in keys], np.int64)
    polys = Polygons(pts, np.r_[0, np.cumsum(sizes)].astype(np.int64), grays[pos])
    if sizes.max() > MAX_VERTICES:
        problems.append(f"a polygon has {int(sizes.max())} vertices, over the GDSII limit of {MAX_VERTICES}")
    k = doubled_vertices(polys)
    if k >= 0:
        problems.append(f"a polygon of gray {polys.level[k]} has two equal consecutive vertices")
    k = crossing_edges(polys)
    if k >= 0:
        problems.append(f"a polygon of gray {polys.level[k]} crosses itself or has no area")
    return polys


def check_vector(request: dict[str, Any]) -> dict[str, Any]:
    """Check and rasterise the requested file; the reply (see the module docstring)."""
    path, fmt = Path(request["path"]), request["format"]
    h, w = (int(v) for v in request["size_px"])
    grid = Grid.from_layout((h, w), tuple(request["pitch_m"]))
    table = {(int(a), int(b)): int(g) for a, b, g in request["table"]}
    problems: list[str] = []
    reply: dict[str, Any] = {"problems": problems, "image": False, "polygons": None, "vertices": None,
                             "per_level": {}, "top_cell": None, "cells": None, "references": None}
    vf = _structure(path, fmt, problems)
    if vf is None or problems:
        return reply
    reply.update(top_cell=vf.top_cells[0], cells=vf.cells, references=vf.references)
    count = np.zeros((h, w), np.int16)
    gray = np.zeros((h, w), np.int32)
    py, px = grid.pitch
    lo, hi = np.full(2, np.iinfo(np.int64).max), np.full(2, np.iinfo(np.int64).min)
    per_level = np.zeros((max(table.values(), default=0) + 1, 2), np.int64)
    for chunk in vf.chunks():
        polys = _chunk_polygons(chunk, table, problems)
        if polys is None or problems:
            return reply
        nv = polys.n_vertices
        per_level[:, 0] += np.bincount(polys.level, minlength=len(per_level))
        per_level[:, 1] += np.bincount(polys.level, nv, minlength=len(per_level)).astype(np.int64)
        a, b = polys.points.min(0), polys.points.max(0)
        lo, hi = np.minimum(lo, a), np.maximum(hi, b)
        window = (int(h - -(-b[1] // py)), int(h - a[1] // py), int(a[0] // px), int(-(-b[0] // px)))
        window = (max(window[0], 0), min(window[1], h), max(window[2], 0), min(window[3], w))
        try:
            raster = rasterise(polys, grid, path.name, window=window)
        except InputError as e:
            problems.append(str(e).split(": ", 1)[-1])
            return reply
        r0, r1, c0, c1 = window
        if np.any(count[r0:r1, c0:c1] + raster.count > 1):  # before the int16 count can overflow
            count[r0:r1, c0:c1] += raster.count.astype(np.int16).clip(0, 2)
            break
        count[r0:r1, c0:c1] += raster.count.astype(np.int16)
        gray[r0:r1, c0:c1] += raster.gray.astype(np.int32)
    used = np.flatnonzero(per_level[:, 0])
    reply.update(per_level={str(g): [int(per_level[g, 0]), int(per_level[g, 1])] for g in used},
                 polygons=int(per_level[:, 0].sum()), vertices=int(per_level[:, 1].sum()))
    over = count > 1
    if over.any():
        r, c = np.argwhere(over)[0]
        problems.append(f"{int(over.sum())} pixel(s) covered by more than one polygon, first at "
                        f"(row {r}, col {c}): overlapping or nested polygons")
        return reply
    want = request.get("bbox_m")
    if want is not None and reply["polygons"]:
        wnm = np.rint(np.array(want, float) * 1e9).astype(np.int64)
        if not (np.array_equal(lo, wnm[0]) and np.array_equal(hi, wnm[1])):
            problems.append(f"bounding box ({lo[0]}, {lo[1]})..({hi[0]}, {hi[1]}) nm differs from the "
                            f"manifest's ({wnm[0][0]}, {wnm[0][1]})..({wnm[1][0]}, {wnm[1][1]}) nm")
    if request.get("written_levels") == "all" and (count == 0).any():
        r, c = np.argwhere(count == 0)[0]
        problems.append(f"pixel (row {r}, col {c}) is covered by no polygon")
    if not problems:
        np.save(request["out"], gray.astype(np.uint16), allow_pickle=False)
        reply["image"] = True
    return reply


if __name__ == "__main__":
    from labflow.child_process import serve

    serve(check_vector, lambda request, detail: f"cannot be read as {request['format'].upper()} ({detail})")
