"""Export a layout as a writer-ready package folder: layout files, ``manifest.json``, ``preview.png``.

The layout is read tile by tile through :class:`LayoutSource`, so memory stays bounded by one tile
(plus one PNG/TIFF row band) whatever its size; GDS and OASIS are streamed from the same pass over
the tiles (:mod:`labflow.io.gds`, :mod:`labflow.io.oasis`). Everything is written into a hidden
transaction folder beside the target, verified by reading it back
(:func:`labflow.handoff.verify.verify_package`), zipped there where asked, and only then put in
place, the folder and its zip as one unit (:mod:`labflow.handoff.swap`): a crash, a SIGKILL or a
full disk never leaves a folder that looks complete, nor a folder and a zip of different exports,
and ``--force`` replaces only a package labflow wrote.

Every file of the package is listed in the manifest's ``files`` with its size and sha256, the
preview too (format ``"preview"``); only ``manifest.json`` itself is not. The manifest names the
zip written with it (``"zip"``), whose ``manifest.json`` holds the same bytes.
"""

from __future__ import annotations

import collections
import contextlib
import datetime as dt
import functools
import hashlib
import io
import json
import math
import os
import shutil
import time
import zipfile
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, get_args

import numpy as np

from labflow.choices import ExportFormat
from labflow.errors import InputError
from labflow.handoff.grid import DBU_M, USER_UNIT_M, Grid
from labflow.handoff.layers import layer_tables
from labflow.handoff.manifest import (  # noqa: F401  (MANIFEST, sha256_file: the package's names)
    MANIFEST,
    PREVIEW,
    PREVIEW_PX,
    LayoutSource,
    preview_bytes,
    preview_of,
    sha256_file,
)
from labflow.handoff.ordered import default_jobs, in_order
from labflow.handoff.rects import check_gray, tiled_rectangles
from labflow.handoff.swap import (
    READY,
    begin,
    check_replaceable,
    commit,
    recover,
    swap,
    transaction_name,
)

if TYPE_CHECKING:
    from typing_extensions import Buffer

FORMATS: tuple[str, ...] = get_args(ExportFormat)
SUFFIX = {"gds": ".gds", "oasis": ".oas", "tiff": ".tif", "png": ".png", "bmp": ".bmp"}
FORMAT_VERSION = 2  # 2: the preview is a listed file and the manifest names its zip
MAX_CELLS_AND_REFS = 8192  # Heidelberg DWL 66 conversion rule
BLOCK = 1024  # rectangles are found in blocks of at most this many pixels a side
BAND_BYTES = 1 << 24  # bitmap row bands, bytes of gray levels per band

Progress = Callable[[str, float], None]
"""``progress(message, fraction done)``: how an export tells how far it has come."""


def _silent(message: str, fraction: float) -> None:
    """The default :data:`Progress`: tell no one."""


@dataclass(frozen=True)
class ExportOptions:
    """What to write. ``tile_mm`` 0 writes one flat cell; ``write_zero`` also writes gray 0.

    ``layer_map`` maps gray -> (layer, datatype); ``None`` puts gray g on layer g, datatype 0.
    ``depth_columns`` add level-table columns: name -> function of the used grays (metres).
    ``protected`` paths (the store) are never replaced, nor is a folder that holds one.
    ``oasis_compress`` packs the OASIS records into CBLOCKs (DEFLATE). ``jobs`` threads encode
    the GDS/OASIS tiles and the TIFF/PNG row bands (0: :func:`default_jobs`); the files are the
    same bytes for any number.
    """

    formats: tuple[str, ...] = ("gds",)
    tile_mm: float = 1.0
    write_zero: bool = False
    layer_map: dict[int, tuple[int, int]] | None = None
    zip: bool = False
    force: bool = False
    protected: tuple[str, ...] = ()
    depth_columns: dict[str, Callable[[np.ndarray], np.ndarray]] = field(default_factory=dict)
    oasis_compress: bool = True
    jobs: int = 0


def plan_tiles(shape: tuple[int, int], pitch_m: tuple[float, float], tile_mm: float) -> tuple[int, int]:
    """Cell size (rows, cols) in pixels for ``tile_mm`` cells, doubled until cells + references fit.

    A top cell plus one cell and one reference per tile must stay within the DWL 66 limit of
    8,192 cell definitions and references.
    """
    if tile_mm < 0 or not math.isfinite(tile_mm):
        raise InputError(f"tile size {tile_mm} mm must be 0 (one flat cell) or positive")
    if tile_mm == 0:
        return shape
    tile = [max(1, round(tile_mm * 1e-3 / p)) for p in pitch_m]
    while 1 + 2 * math.ceil(shape[0] / tile[0]) * math.ceil(shape[1] / tile[1]) > MAX_CELLS_AND_REFS:
        tile = [2 * t for t in tile]
    return tile[0], tile[1]


def _check_options(src: LayoutSource, opt: ExportOptions) -> None:
    if not opt.formats:
        raise InputError("give at least one format: " + ", ".join(FORMATS))
    for f in opt.formats:
        if f not in FORMATS:
            raise InputError(f"unknown export format {f!r}; known: {', '.join(FORMATS)}")
    if len(set(opt.formats)) != len(opt.formats):
        raise InputError(f"format given twice in {list(opt.formats)}")
    if src.levels < 1 or src.levels > 65536:
        raise InputError(f"layout has {src.levels} levels; labflow exports 1..65536 (16-bit bitmaps)")
    if "bmp" in opt.formats and src.levels > 256:
        raise InputError(f"BMP holds 8-bit gray but the layout has {src.levels} levels; use tiff or png")
    if {"gds", "oasis"} & set(opt.formats):
        Grid.from_layout(src.shape, src.pitch_m)  # whole-nm pitch and ±2000 mm
        layer_tables(src.levels, opt.layer_map, np.zeros(0, np.int64))


def _survey(src: LayoutSource) -> tuple[np.ndarray, np.ndarray, list[int] | None]:
    """One pass: check every value, count pixels per level, sample a preview, find the written bbox."""
    h, w = src.shape
    step = max(1, math.ceil(max(h, w) / PREVIEW_PX))
    preview = np.zeros((math.ceil(h / step), math.ceil(w / step)), np.int64)
    counts = np.zeros(src.levels, np.int64)
    rows, cols = np.zeros(h, bool), np.zeros(w, bool)
    for (ri, ci), block in src.tiles((BLOCK, BLOCK)):
        block = check_gray(block, src.levels, f"layout {src.info.get('ref', '')} tile at row {ri.start}, "
                                              f"col {ci.start}")
        counts += np.bincount(block.ravel(), minlength=src.levels)
        nz = block != 0
        rows[ri] |= nz.any(1)
        cols[ci] |= nz.any(0)
        a, b = (-ri.start) % step, (-ci.start) % step
        sub = block[a::step, b::step]
        preview[(ri.start + a) // step:(ri.start + a) // step + sub.shape[0],
                (ci.start + b) // step:(ci.start + b) // step + sub.shape[1]] = sub
    bbox = None
    if rows.any():
        r, c = np.flatnonzero(rows), np.flatnonzero(cols)
        bbox = [int(r[0]), int(r[-1]) + 1, int(c[0]), int(c[-1]) + 1]
    return counts, preview, bbox


@dataclass(frozen=True)
class _Encoded:
    """One tile's rectangles as file bytes: per-level counts, GDS elements, OASIS records."""

    counts: np.ndarray
    gds: memoryview | None  # bytes, flat
    oasis: bytes | None
    rectangles: int
    records: int


def _encode_tile(block: np.ndarray, rows: int, cols: int, tile_h: int, pitch: tuple[int, int],
                 levels: int, layer: np.ndarray, datatype: np.ndarray, opt: ExportOptions,
                 formats: frozenset[str]) -> _Encoded:
    """A tile (moved by ``rows``, ``cols`` pixels in a flat cell) encoded on its own: a pure function of
    its pixels, so the bytes do not depend on which worker encodes it or when."""
    from labflow.io.gds import pack_boundaries
    from labflow.io.oasis import cblocks, rectangle_records

    rects = tiled_rectangles(block, BLOCK, skip_zero=not opt.write_zero).shifted(rows, cols)
    py, px = pitch
    counts = np.bincount(rects.level, minlength=levels)
    gds = oas = None
    records = 0
    if not len(rects):
        return _Encoded(counts, gds, oas, 0, 0)
    if "gds" in formats:
        packed = pack_boundaries(rects.c0 * px, (tile_h - rects.r1) * py, rects.c1 * px,
                                 (tile_h - rects.r0) * py, layer[rects.level], datatype[rects.level])
        gds = packed.reshape(-1).data  # the elements' bytes, not copied
    if "oasis" in formats:
        data, starts = rectangle_records(rects.level, rects.c0, tile_h - rects.r1, rects.c1 - rects.c0,
                                         rects.r1 - rects.r0, (py, px), layer, datatype)
        oas = cblocks(data, starts) if opt.oasis_compress else data.tobytes()
        records = starts.size - 1
    return _Encoded(counts, gds, oas, len(rects), records)


def _encoded_tiles(src: LayoutSource, tile: tuple[int, int], jobs: int, encode: Callable[..., _Encoded]
                   ) -> Iterator[tuple[slice, slice, tuple[int, ...], _Encoded]]:
    """``encode(block, ri, ci)`` of every tile, in the layout's tile order, computed by ``jobs`` threads
    (numpy's sorts and array passes and zlib release the GIL); at most ``2 jobs`` tiles wait at once."""
    with ThreadPoolExecutor(max_workers=jobs) as pool:
        waiting: collections.deque = collections.deque()
        for (ri, ci), block in src.tiles(tile):
            block = np.asarray(block)
            waiting.append((ri, ci, block.shape, pool.submit(encode, block, ri, ci)))
            if len(waiting) > 2 * jobs:
                ri, ci, shape, job = waiting.popleft()
                yield ri, ci, shape, job.result()
        while waiting:
            ri, ci, shape, job = waiting.popleft()
            yield ri, ci, shape, job.result()


class _Hashed(io.BufferedWriter):
    """A file opened for writing that keeps the sha256 of every byte written to it."""

    def __init__(self, path: Path) -> None:
        super().__init__(io.FileIO(path, "wb"), buffer_size=1 << 20)
        self.sha256 = hashlib.sha256()

    def write(self, data: Buffer, /) -> int:
        self.sha256.update(data)
        return super().write(data)


def _write_vector(paths: dict[str, Path], src: LayoutSource, opt: ExportOptions, name: str,
                  layer: np.ndarray, datatype: np.ndarray, now: dt.datetime | None = None,
                  progress: Progress = _silent) -> dict[str, Any]:
    """The GDS and/or OASIS files (``paths``: format -> path) in one pass over the layout's tiles.

    Both hold the same cells: one per tile placed once in the top cell, or one flat cell. Tiles
    are encoded by ``opt.jobs`` threads and written in order by this one, so the files are the
    same bytes for any number of jobs (the GDS's dates are ``now``, default the present). The
    GDS is hashed as it is written (``"sha256"``: file name -> hex digest), while the next tiles
    are encoded, rather than read again once written.
    ``progress(message, fraction of the layout's pixels written)`` is told after every tile.
    """
    from labflow.io.gds import GdsWriter, cell_name
    from labflow.io.oasis import OasisWriter

    grid = Grid.from_layout(src.shape, src.pitch_m)
    py, px = grid.pitch
    h = src.shape[0]
    tile = plan_tiles(src.shape, src.pitch_m, opt.tile_mm)
    flat = opt.tile_mm == 0
    top = cell_name(name)[:20]
    polygons = np.zeros(src.levels, np.int64)
    refs: list[tuple[str, int, int]] = []
    formats = frozenset(paths)

    def encode(block: np.ndarray, ri: slice, ci: slice) -> _Encoded:
        rows, cols, tile_h = (ri.start, ci.start, h) if flat else (0, 0, block.shape[0])
        return _encode_tile(block, rows, cols, tile_h, (py, px), src.levels, layer, datatype, opt, formats)

    with contextlib.ExitStack() as stack:
        gds = oas = None
        hashed = None
        if "gds" in paths:
            hashed = stack.enter_context(_Hashed(paths["gds"]))
            gds = GdsWriter(hashed, "LABFLOW", now)
        if "oasis" in paths:
            oas = OasisWriter(stack.enter_context(open(paths["oasis"], "wb")), compress=opt.oasis_compress)
        writers = [w for w in (gds, oas) if w is not None]
        if flat:
            for w in writers:
                w.begin_cell(top)
        jobs = opt.jobs or default_jobs()
        pixels, written = src.shape[0] * src.shape[1], 0
        for ri, ci, shape, done in _encoded_tiles(src, (BLOCK, BLOCK) if flat else tile, jobs, encode):
            written += shape[0] * shape[1]
            progress(f"writing {'/'.join(paths)}", written / pixels)
            if not done.rectangles:
                continue
            polygons += done.counts
            if not flat:
                cell = f"{top}_R{ri.start // tile[0]}_C{ci.start // tile[1]}"
                for w in writers:
                    w.begin_cell(cell)
                refs.append((cell, ci.start * px, (h - ri.stop) * py))  # the tile's lower-left corner
            if gds is not None and done.gds is not None:
                gds.packed(done.gds, done.rectangles)
            if oas is not None and done.oasis is not None:
                oas.encoded(done.oasis, done.records)
            if not flat:
                for w in writers:
                    w.end_cell()
        if not flat:
            for w in writers:
                w.begin_cell(top)
                for cell, x, y in refs:
                    w.reference(cell, x, y)
        for w in writers:
            w.close()
    first = writers[0]
    return {"top_cell": top, "tile_px": None if flat else list(tile), "cells": len(first.cells),
            "references": first.references, "polygons_per_level": polygons,
            "sha256": {} if hashed is None else {paths["gds"].name: hashed.sha256.hexdigest()}}


def _write_bitmap(path: Path, fmt: str, src: LayoutSource, jobs: int) -> None:
    """The TIFF, PNG or BMP file of ``src``, read in row bands of :data:`BAND_BYTES` at 8 bytes a pixel.

    The bands (TIFF strips, PNG deflate segments) are fixed by the layout's width; TIFF and PNG bands
    are encoded by ``jobs`` threads and written in order by this one, so the file is the same bytes
    for any number of jobs.
    """
    from labflow.io import bitmap

    band = max(1, BAND_BYTES // (8 * max(src.shape[1], 1)))
    bands = (np.asarray(b) for _, b in src.tiles((band, max(src.shape[1], 1))))
    pool = functools.partial(in_order, jobs=jobs)
    if fmt == "tiff":
        bitmap.write_tiff(path, src.shape, bands, band, in_order=pool)
    elif fmt == "png":
        bitmap.write_png(path, src.shape, bands, in_order=pool)
    else:
        bitmap.write_bmp(path, src.shape, bands)


def _level_table(src: LayoutSource, opt: ExportOptions, counts: np.ndarray, layer: np.ndarray | None,
                 datatype: np.ndarray | None, polygons: np.ndarray | None) -> list[dict[str, Any]]:
    used = np.flatnonzero(counts)
    columns = {k: np.asarray(fn(used), dtype=np.float64) for k, fn in opt.depth_columns.items()}
    table = []
    for i, g in enumerate(used):
        row: dict[str, Any] = {"gray": int(g), "pixels": int(counts[g])}
        if layer is not None and datatype is not None and (g != 0 or opt.write_zero):
            row.update(layer=int(layer[g]), datatype=int(datatype[g]))
            if polygons is not None:
                row["polygons"] = int(polygons[g])
        for k, v in columns.items():
            row[k] = float(v[i]) if np.isfinite(v[i]) else None
        table.append(row)
    return table


def _zip(folder: Path, target: Path) -> None:
    """Zip the package files of ``folder`` into ``target`` (plain names, deflated) and read it back."""
    names = sorted(p.name for p in folder.iterdir())
    with zipfile.ZipFile(target, "w", zipfile.ZIP_DEFLATED) as z:
        for name in names:
            z.write(folder / name, name)
    with zipfile.ZipFile(target) as z:
        bad = z.testzip()
        if bad is not None or z.namelist() != names:
            raise InputError(f"the zip {target} did not read back ({bad or 'member list differs'}); "
                             f"free disk space and export again")


def _cpu_s() -> float:
    """CPU seconds of this process and its finished children (verify reads GDS/OASIS in a child)."""
    return float(sum(os.times()[:4]))


def _check_targets(out: Path, zip_target: Path, opt: ExportOptions) -> None:
    """Refuse unless each existing target may be replaced (:func:`labflow.handoff.swap.check_replaceable`)."""
    for target in (out, zip_target):
        if target.exists() or target.is_symlink():
            if target == zip_target and not opt.zip:
                raise InputError(f"{zip_target} (an earlier export's zip) is beside {out} and would disagree "
                                 f"with the new folder; pass --zip to replace it too, or move it away")
            check_replaceable(target, [Path(p) for p in opt.protected], opt.force)


def export_package(src: LayoutSource, out: Path | str, opt: ExportOptions, name: str = "layout",
                   verify: Callable[[Path], Any] | None = None,
                   progress: Progress = _silent) -> dict[str, Any]:
    """Write, verify and put into place the handoff package of ``src`` at folder ``out`` (and ``out.zip``).

    An earlier export of ``out`` that was killed is first recovered (:func:`labflow.handoff.swap.recover`).
    An existing ``out`` (or ``out.zip``) is replaced only with ``force``, only if labflow wrote it
    (:func:`labflow.handoff.swap.check_replaceable`), and only once the new package is complete.

    Parameters
    ----------
    verify
        Called on the finished temporary folder; returns a report whose ``ok`` must be true and
        whose ``summary()`` goes into the manifest. Default: :func:`labflow.handoff.verify.verify_package`
        against ``src`` itself, with ``opt.jobs`` threads.
    progress
        ``progress(message, fraction done)``: told after each vector tile written (the fraction of
        the layout's pixels), at each bitmap file, when the read-back check starts and as it checks
        each band of a vector file but the last (the fraction of the file's rows).

    Returns
    -------
    dict
        The manifest as written.

    Raises
    ------
    InputError
        For bad options or layout values, an existing ``out`` without ``force`` or one labflow did
        not write, a failed write (disk full) or a failed verification; ``out`` is then unchanged.
    """
    from labflow.handoff.verify import Against, verify_package

    out = Path(out)
    _check_options(src, opt)
    zip_target = out.with_name(out.name + ".zip")
    recover(out)
    _check_targets(out, zip_target, opt)
    out.parent.mkdir(parents=True, exist_ok=True)
    t = out.with_name(transaction_name(out))
    new = t / "new"
    try:
        begin(t, out)
        new.mkdir()
        t0, c0 = time.perf_counter(), _cpu_s()
        manifest = _write_into(new, src, opt, name, zip_target.name if opt.zip else None, progress)
        t1, c1 = time.perf_counter(), _cpu_s()
        progress("verifying by read-back", 0.0)
        def told(message: str, fraction: float) -> None:
            progress(f"verifying by read-back, {message}", fraction)

        check = (verify or (lambda folder: verify_package(folder, lookup=lambda _: Against(reference=src),
                                                          jobs=opt.jobs, progress=told)))(new)
        manifest["timing_s"] = {"write": t1 - t0, "verify": time.perf_counter() - t1,
                                "write_cpu": c1 - c0, "verify_cpu": _cpu_s() - c1}
        if not check.ok:
            raise InputError(f"the exported package failed its read-back check: {check.verdict}")
        check.folder = str(out)
        manifest["verification"] = check.summary()
        (new / MANIFEST).write_text(json.dumps(manifest, indent=2) + "\n")
        if opt.zip:
            _zip(new, t / "new.zip")
        _check_targets(out, zip_target, opt)  # again: what is replaced may have changed meanwhile
        commit(t)
        swap(t, out)
    except OSError as e:
        if (t / READY).exists():
            raise InputError(f"putting the package {out} in place failed ({e}); the new package waits in "
                             f"{t}: fix the cause and run the export again to finish it") from e
        raise InputError(f"writing the package {out} failed ({e}); nothing was left at or changed in {out}; "
                         f"free disk space or choose another folder") from e
    finally:
        if t.exists() and not (t / READY).exists():
            shutil.rmtree(t, ignore_errors=True)
    return manifest


def _write_into(tmp: Path, src: LayoutSource, opt: ExportOptions, name: str,
                zip_name: str | None, progress: Progress = _silent) -> dict[str, Any]:
    from labflow.io.bitmap import write_png

    counts, preview, bbox = _survey(src)
    vector = bool({"gds", "oasis"} & set(opt.formats))
    used = np.flatnonzero(counts)
    layer = datatype = polygons = None
    gds_info: dict[str, Any] = {}
    stem = "".join(ch if ch.isalnum() or ch in "-_." else "_" for ch in name) or "layout"
    files: list[dict[str, Any]] = []
    digests: dict[str, str] = {}
    if vector:
        layer, datatype = layer_tables(src.levels, opt.layer_map,
                                       used if opt.write_zero else used[used != 0])
        paths: dict[str, Path] = {f: tmp / f"{stem}{SUFFIX[f]}" for f in ("gds", "oasis") if f in opt.formats}
        gds_info = _write_vector(paths, src, opt, name, layer, datatype, progress=progress)
        polygons = gds_info.pop("polygons_per_level")
        digests = gds_info.pop("sha256")
        files += [{"path": p.name, "format": f} for f, p in paths.items()]
    for fmt in (f for f in opt.formats if f not in ("gds", "oasis")):
        path = tmp / f"{stem}{SUFFIX[fmt]}"
        progress(f"writing {fmt}", 1.0 if vector else 0.0)
        _write_bitmap(path, fmt, src, opt.jobs or default_jobs())
        files.append({"path": path.name, "format": fmt})
    write_png(tmp / PREVIEW, preview.shape, [preview_bytes(preview, src.levels)], bits=8)
    files.append({"path": PREVIEW, "format": "preview"})
    for entry in files:
        p = tmp / entry["path"]
        entry.update(bytes=p.stat().st_size, sha256=digests.get(p.name) or sha256_file(p))
    h, w = src.shape
    dy, dx = src.pitch_m
    manifest = {
        "format": "labflow-handoff", "format_version": FORMAT_VERSION,
        "created": dt.datetime.now(dt.timezone.utc).isoformat(timespec="seconds"),
        "layout": {"id": src.info.get("id"), "ref": src.info.get("ref"), "dtype": src.dtype,
                   "sha256": src.sha256},
        "lineage": src.info.get("lineage", {}),
        "pitch_m": [dy, dx], "size_px": [h, w], "origin_m": [0.0, 0.0],
        "bbox_m": None if bbox is None else [[bbox[2] * dx, (h - bbox[1]) * dy],
                                             [bbox[3] * dx, (h - bbox[0]) * dy]],
        "polarity": src.info.get("polarity"), "levels": src.levels, "writer": src.info.get("writer"),
        "orientation": "bitmap pixel (0, 0) is the layout's top-left; in GDS/OASIS the layout's "
                       "lower-left corner is at origin_m, so image row r spans y = (H-1-r)..(H-r) pitch",
        "written_levels": "all" if opt.write_zero else "gray 0 (unexposed) is not written in GDS/OASIS",
        "level_table": _level_table(src, opt, counts, layer, datatype, polygons),
        "files": files,
        "zip": zip_name,
    }
    if vector:
        manifest["gds"] = {"dbu_m": DBU_M, "user_unit_m": USER_UNIT_M,
                           "layer_map": "layer = gray, datatype 0" if opt.layer_map is None else "table",
                           **gds_info}
    (tmp / MANIFEST).write_text(json.dumps(manifest, indent=2) + "\n")
    return manifest


def formats_of(values: Sequence[str]) -> tuple[str, ...]:
    """Format names checked against :data:`FORMATS`, in order, without repeats."""
    for v in values:
        if v not in FORMATS:
            raise InputError(f"unknown export format {v!r}; known: {', '.join(FORMATS)}")
    return tuple(dict.fromkeys(values))
