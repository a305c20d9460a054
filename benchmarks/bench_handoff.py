"""Handoff export of a 10 mm x 10 mm, 1 µm pitch, 1024-level Fresnel lens (10^8 px) against floors.

Run from the project root:  python benchmarks/bench_handoff.py [--side 10000 | --shape ROWSxCOLS]
Writes benchmarks/results/handoff.json (``--out`` another). ``--side N`` is the square N x N layout,
``--shape 32160x21440`` (rows x cols) any other. Each case runs in its own subprocess, so its wall
time and peak memory (ru_maxrss) are its own:

* ``export-gds``, ``export-tiff``: the ``handoff.export`` recipe from the store record (1 mm tile
  cells), each including the read-back verification every export ends with; ``quadrant-gds``,
  ``quadrant-oasis``, ``quadrant-tiff``: the same on one 5 mm quadrant;
* ``verify-gds``: ``labflow handoff verify`` of the GDS package against the store record;
* ``bare``: the floor, a bare numpy GDS writer of the same rectangles: the array read whole, the
  same run-length rectangles per 1000 x 1000 tile, packed with ``struct``/numpy into one flat cell
  and written in one call (no survey, checks, manifest, preview or verification);
* ``naive-gdstk`` vs ``labflow-gds-sub`` and ``labflow-sub``: one gdstk rectangle per pixel on the
  1000 x 1000 corner (the outer zones, the hard case) against labflow's GDS writer on that
  sub-area, and against the whole recipe (package: survey, GDS, sha256, manifest, preview, and
  its read-back verification) exporting it as its own layout;
* ``export-{png,tiff,gds}-jobs-{1,2}``: the export with 1 and 2 encoding threads;
  ``{png,tiff}-writer-jobs``: the bitmap writer alone (row bands read from the store record,
  encoded by 1 and by 2 threads, written in order), best of 3 each in alternation, the files'
  sha256 (the same for any jobs), and how much 2 threads gained on plain zlib in the same rounds.

The set ``--cases paper`` is the paper's largest element as a user hands it off (run it as
``python benchmarks/bench_handoff.py --shape 32160x21440 --cases paper --out ...``): ``paper-plan``,
``labflow handoff export --plan --json`` with GDS, OASIS and 16-bit TIFF (each format's predicted size
and time, and the free space of the package's disk its refusal compares them with); ``paper-export``,
one ``labflow handoff export --format gds --format oasis --format tiff`` process (GDS and OASIS from
one pass over the tiles, the TIFF from one pass over row bands, then the read-back of all three, as
every export ends), the CLI process timed whole (wall, CPU, peak RSS of the process), each file's
bytes and B/px beside its predicted size, and whether the TIFF is classic or BigTIFF;
``paper-verify``, ``labflow handoff verify`` of that package against the store. The summary's
``paper`` adds export and verify against 600 s and the larger peak against 4 GB, each met or not
at the paper's size (null below it), and, where the run was smaller, their times scaled linearly by
pixels to 32,160 x 21,440 (an estimate). When the
plan refuses (the files would not fit on the disk) the export and verify are not run.
``paper-export-{gds,oasis,tiff}`` export one format each, in the same way (not in the set).

The layout is written into the store in row bands of about 4 Mpx (``make``), so its memory stays
bounded at any size; the quadrant and the worst case are made only when a case reads them.

The lens: depth levels of a wrapped paraboloid centred on the layout, level =
floor(L frac(r^2 / (2 lambda f))) at lambda = 550 nm with f chosen so that the level changes by one
per pixel at the rim of the larger half-width, r = max(rows, cols) / 2 pixels (5 mm on the 10,000²
layout): the outer zones change level every pixel or two (runs of 1-2 px), the centre has long runs.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import struct
import subprocess
import sys
import tempfile
import time
import zlib
from pathlib import Path

import numpy as np

OUT = Path(__file__).parent / "results" / "handoff.json"
LEVELS, PITCH, LAMBDA = 1024, 1e-6, 550e-9
OASIS_NOTE = ("OASIS is written by labflow's streamed writer (labflow/io/oasis.py) and read back band by "
              "band by labflow/io/oasis_bulk.py, a separate parser of the record stream, with the export's "
              "jobs. The worst case's levels, (row + 2 col) "
              "mod 1023 + 1, repeat at regular spacings, which OASIS repetitions exploit: its OASIS size is "
              "not the worst an OASIS file can be")


PAPER_SHAPE = (32_160, 21_440)  # the paper's largest element at 1 µm, rows x cols
PAPER_FORMATS = ("gds", "oasis", "tiff")
BAND_PX = 1 << 22  # pixels per row band the layouts are made in


def lens_band(shape: tuple[int, int], rows: slice, cols: slice = slice(None)) -> np.ndarray:
    """Rows ``rows`` (columns ``cols``) of the lens layout of ``shape`` (uint16 gray levels)."""
    h, w = shape
    f = LEVELS * (max(h, w) / 2 * PITCH) * PITCH / LAMBDA  # one level per pixel at the larger half-width
    c = np.arange(w)[cols]
    y = (np.arange(rows.start, rows.stop) + 0.5 - h / 2) * PITCH
    x = (c + 0.5 - w / 2) * PITCH
    frac = ((y[:, None] ** 2 + x[None, :] ** 2) / (2 * LAMBDA * f)) % 1.0
    return np.minimum(np.floor(frac * LEVELS), LEVELS - 1).astype(np.uint16)


def worst_band(shape: tuple[int, int], rows: slice, cols: slice = slice(None)) -> np.ndarray:
    """Rows of the worst case: every pixel differs from its left and upper neighbours (levels 1..1023),
    so every pixel is its own rectangle."""
    r = np.arange(rows.start, rows.stop)[:, None]
    c = np.arange(shape[1])[cols][None, :]
    return ((r + 2 * c) % (LEVELS - 1) + 1).astype(np.uint16)


def _banded(store, name: str, shape: tuple[int, int], meta: dict, band) -> None:
    """Layout record ``name`` of ``shape``, written ``BAND_PX`` pixels of rows at a time by ``band(rows)``."""
    step = max(1, BAND_PX // shape[1])
    with store.writer("layout", name, meta) as w:
        sink = w.create_array("gray", shape, np.uint16, "1", pitch=(PITCH, PITCH))
        for r in range(0, shape[0], step):
            sink[r:r + step, :] = band(slice(r, min(r + step, shape[0])))


def make(root: Path, shape: tuple[int, int], cases: list[str]) -> dict:
    from labflow.store import Store

    t = time.perf_counter()
    store = Store.create(root / "labstore")
    h, w = shape
    meta = {"pitch_m": [PITCH, PITCH], "levels": LEVELS, "polarity": "depth", "writer": "DWL 66+",
            "description": f"{h} x {w} px Fresnel lens, 1 level/px at the edge"}
    _banded(store, "bench-lens", shape, meta, lambda rows: lens_band(shape, rows))
    with store.writer("layout", "bench-corner", meta) as wr:
        wr.add_array("gray", lens_band(shape, slice(0, min(h, 1000)), slice(0, min(w, 1000))), "1",
                     pitch=(PITCH, PITCH))
    if os.environ.get("BENCH_WORST") or any(c.startswith("worst") for c in cases):
        _banded(store, "bench-worst", shape, meta, lambda rows: worst_band(shape, rows))
    if any(c.startswith("quadrant") for c in cases):  # corner to centre: by symmetry the lens's B/px
        quarter = (h // 2, w // 2)
        _banded(store, "bench-quadrant", quarter, meta,
                lambda rows: lens_band(shape, rows, slice(0, quarter[1])))
    return {"store": str(store.root), "wall_s": time.perf_counter() - t}


def export(root: Path, fmt: str, layout: str = "layout:bench-lens", jobs: int = 0) -> dict:
    from labflow.recipes._runtime.runner import run_recipe
    from labflow.store import Store

    out = root / f"pkg-{fmt}-{layout.split(':')[1]}-j{jobs}"
    t = time.perf_counter()
    result = run_recipe(Store.open(root / "labstore"), "handoff.export",
                        {"layout": layout, "out": str(out), "formats": [fmt], "tile_mm": 1.0, "jobs": jobs})
    wall = time.perf_counter() - t
    manifest = json.loads((out / "manifest.json").read_text())
    f = manifest["files"][0]
    h, w = manifest["size_px"]
    ver = manifest["verification"]["files"][0]
    timing = manifest["timing_s"]
    return {"wall_s": wall, "write_s": timing["write"], "verify_s": timing["verify"],
            "write_cpu_s": timing["write_cpu"], "verify_cpu_s": timing["verify_cpu"],
            "bytes": f["bytes"], "bytes_per_px": f["bytes"] / (h * w), "polygons": ver["polygons"],
            "verified": manifest["verification"]["ok"], "package": str(out),
            "run": result.run.id[:12]}


def verify(root: Path) -> dict:
    from labflow.recipes.handoff_export import verify_against_store

    t = time.perf_counter()
    report = verify_against_store(root / "pkg-gds-bench-lens-j0", root / "labstore")
    return {"wall_s": time.perf_counter() - t, "ok": report.ok, "verdict": report.verdict}


def _cli(*args: str) -> tuple[subprocess.CompletedProcess, dict]:
    """``labflow ARGS`` as its own process, timed whole: wall, CPU and peak RSS of that process."""
    t = time.perf_counter()
    proc = subprocess.run([sys.executable, "-m", "labflow", *args], capture_output=True, text=True)
    wall = time.perf_counter() - t
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)  # the one child this case process ran
    return proc, {"wall_s": wall, "process_cpu_s": usage.ru_utime + usage.ru_stime,
                  "peak_rss_bytes": usage.ru_maxrss * 1024, "exit_code": proc.returncode}


def _format_args(formats: tuple[str, ...]) -> list[str]:
    return [a for f in formats for a in ("--format", f)]


def paper_plan(root: Path) -> dict:
    """``labflow handoff export --plan`` of the lens as GDS, OASIS and TIFF: predicted sizes and times,
    and the free space of the package's disk the plan's refusal compares them with."""
    from labflow.handoff.plan import MARGIN, free_bytes

    out = root / "pkg-paper"
    proc, run = _cli("handoff", "export", "layout:bench-lens", "-o", str(out), *_format_args(PAPER_FORMATS),
                     "--plan", "--json", "--store", str(root / "labstore"))
    free = free_bytes(out)
    if proc.returncode:
        return {**run, "refused": proc.stderr.strip().splitlines()[-1:], "free_bytes": free}
    predicted = {p["format"]: {"bytes": p["bytes"], "seconds": p["seconds"]} for p in json.loads(proc.stdout)}
    total = sum(p["bytes"] for p in predicted.values())
    return {**run, "predicted": predicted, "predicted_total_bytes": total, "free_bytes": free,
            "refused_above_bytes": free / MARGIN, "fits": total * MARGIN <= free}


def _tiff_kind(path: Path) -> dict:
    """Whether a TIFF is BigTIFF, and its strips, read from its header by tifffile."""
    import tifffile

    with tifffile.TiffFile(path) as tif:
        page = tif.pages[0]
        return {"bigtiff": tif.is_bigtiff, "strips": len(page.dataoffsets), "rowsperstrip": page.rowsperstrip,
                "dtype": str(page.dtype), "shape": list(page.shape)}


def paper_export(root: Path, formats: tuple[str, ...] = PAPER_FORMATS) -> dict:
    """One ``labflow handoff export`` process writing ``formats`` (each read back, as every export is)."""
    out = root / ("pkg-paper" if formats == PAPER_FORMATS else f"pkg-paper-{'-'.join(formats)}")
    proc, run = _cli("handoff", "export", "layout:bench-lens", "-o", str(out), *_format_args(formats),
                     "--json", "--store", str(root / "labstore"))
    if proc.returncode:
        raise SystemExit(proc.stderr.strip().splitlines()[-1] if proc.stderr.strip() else "export failed")
    manifest = json.loads(proc.stdout)["manifest"]
    h, w = manifest["size_px"]
    files = {f["format"]: {"bytes": f["bytes"], "bytes_per_px": f["bytes"] / (h * w), "path": f["path"]}
             for f in manifest["files"] if f["format"] != "preview"}
    if "tiff" in files:
        files["tiff"].update(_tiff_kind(out / files["tiff"]["path"]))
    timing = manifest["timing_s"]
    return {**run, "formats": list(formats), "write_s": timing["write"], "verify_s": timing["verify"],
            "write_cpu_s": timing["write_cpu"], "verify_cpu_s": timing["verify_cpu"], "files": files,
            "verified": manifest["verification"]["ok"], "package": str(out)}


def paper_verify(root: Path) -> dict:
    """``labflow handoff verify`` of the ``paper-export`` package against the store."""
    proc, run = _cli("handoff", "verify", str(root / "pkg-paper"), "--json",
                     "--store", str(root / "labstore"))
    report = json.loads(proc.stdout) if proc.stdout.strip() else {}
    return {**run, "ok": report.get("ok"), "verdict": report.get("verdict")}


HEAD = (struct.pack(">HBBh", 6, 0, 2, 600) + struct.pack(">HBB", 28, 1, 2) + bytes(24)
        + struct.pack(">HBB", 8, 2, 6) + b"BARE" + struct.pack(">HBB", 20, 3, 5)
        + bytes.fromhex("3E4189374BC6A7F0") + bytes.fromhex("3944B82FA09B5A54")  # 1e-3, 1e-9
        + struct.pack(">HBB", 28, 5, 2) + bytes(24) + struct.pack(">HBB", 8, 6, 6) + b"TOPC")


def bare(root: Path, layout: str = "layout:bench-lens") -> dict:
    """The floor: the same rectangles, packed by plain numpy into one flat cell and written."""
    from labflow.handoff.rects import rectangles
    from labflow.store import Store

    t, t_cpu = time.perf_counter(), time.process_time()
    gray = Store.open(root / "labstore").get(layout).read("gray")
    h, w = gray.shape
    n = 0
    with open(root / "bare.gds", "wb") as f:
        f.write(HEAD)
        for i in range(0, h, 1000):
            for j in range(0, w, 1000):
                r = rectangles(gray[i:i + 1000, j:j + 1000])
                x0, x1 = (r.c0 + j) * 1000, (r.c1 + j) * 1000
                y0, y1 = (h - (r.r1 + i)) * 1000, (h - (r.r0 + i)) * 1000
                rec = np.empty((len(r), 16), ">i4")
                rec[:, 0] = (4 << 16) | 0x0800  # BOUNDARY
                rec[:, 1] = (6 << 16) | 0x0D02  # LAYER header
                rec[:, 2] = (r.level.astype(np.int32) << 16) | 6  # layer, DATATYPE length
                rec[:, 3] = 0x0E02 << 16  # DATATYPE record type, datatype 0
                rec[:, 4] = (44 << 16) | 0x1003  # XY header
                rec[:, 5:15] = np.stack([x0, y0, x1, y0, x1, y1, x0, y1, x0, y0], 1)
                rec[:, 15] = (4 << 16) | 0x1100  # ENDEL
                f.write(rec.tobytes())
                n += len(r)
        f.write(struct.pack(">HBBHBB", 4, 7, 0, 4, 4, 0))
    wall, cpu = time.perf_counter() - t, time.process_time() - t_cpu
    import gdstk

    raw = gdstk.read_rawcells(str(root / "bare.gds"))  # a well-formed GDS: one cell of n elements
    return {"wall_s": wall, "cpu_s": cpu, "rectangles": n, "bytes": (root / "bare.gds").stat().st_size,
            "cell_bytes": raw["TOPC"].size, "cell_bytes_expected": 40 + 64 * n}


def _source(root: Path, layout: str):
    """The store record ``layout`` as the export reads it, tile by tile."""
    from labflow.handoff.package import LayoutSource
    from labflow.store import Store

    rec = Store.open(root / "labstore").get(layout)
    info = rec.arrays["gray"]
    return LayoutSource(info.shape, (PITCH, PITCH), LEVELS, info.dtype, info.sha256,
                        lambda tile: rec.tiles("gray", tile))


def gds_sub(root: Path) -> dict:
    """labflow's GDS writer alone (rectangles, layers, packing, cells) on the 1000 x 1000 corner."""
    from labflow.handoff.layers import layer_tables
    from labflow.handoff.package import ExportOptions, _write_vector

    src = _source(root, "layout:bench-corner")
    layer, datatype = layer_tables(LEVELS, None, np.arange(LEVELS))
    t, t_cpu = time.perf_counter(), time.process_time()
    out = _write_vector({"gds": root / "sub.gds"}, src, ExportOptions(), "corner", layer, datatype)
    return {"wall_s": time.perf_counter() - t, "cpu_s": time.process_time() - t_cpu,
            "polygons": int(out["polygons_per_level"].sum())}


def _two_deflates(threads: int) -> float:
    """Seconds for two 8 MiB zlib compressions (they release the GIL) by ``threads`` threads."""
    from concurrent.futures import ThreadPoolExecutor

    data = np.random.default_rng(0).integers(0, 16, 8 << 20, np.uint8).tobytes()
    t = time.perf_counter()
    with ThreadPoolExecutor(threads) as pool:
        list(pool.map(lambda _: zlib.compress(data, 6), range(2)))
    return time.perf_counter() - t


def bitmap_writer(root: Path, fmt: str, rounds: int = 3) -> dict:
    """labflow's TIFF or PNG writer alone on the lens, its bands encoded by 1 and by 2 threads, in
    alternation, ``rounds`` times each (the machine is shared: the best of each is kept, and every
    time); beside them, in the same rounds, the 1- over 2-thread time of two plain zlib compressions:
    the most 2 threads could gain on the cores this process was given then."""
    from labflow.handoff.manifest import sha256_file
    from labflow.handoff.package import _write_bitmap

    src = _source(root, "layout:bench-lens")
    walls: dict[int, list[float]] = {1: [], 2: []}
    cpus: dict[int, list[float]] = {1: [], 2: []}
    probe = []
    for _ in range(rounds):
        for jobs in (1, 2):
            t, t_cpu = time.perf_counter(), time.process_time()
            _write_bitmap(root / f"writer-j{jobs}.{fmt}", fmt, src, jobs)
            walls[jobs].append(time.perf_counter() - t)
            cpus[jobs].append(time.process_time() - t_cpu)
        probe.append(_two_deflates(1) / _two_deflates(2))
    digests = {jobs: sha256_file(root / f"writer-j{jobs}.{fmt}") for jobs in (1, 2)}
    best = {jobs: min(times) for jobs, times in walls.items()}
    return {"jobs_1_s": best[1], "jobs_2_s": best[2], "jobs_1_over_jobs_2": best[1] / best[2],
            "walls_s": walls, "cpu_s": cpus, "two_thread_zlib_speedup": probe,
            "bytes": (root / f"writer-j1.{fmt}").stat().st_size, "same_bytes": digests[1] == digests[2],
            "sha256": digests[1]}


def naive(root: Path) -> dict:
    """One gdstk rectangle per non-zero pixel of the 1000 x 1000 corner."""
    import gdstk

    from labflow.store import Store

    t, t_cpu = time.perf_counter(), time.process_time()
    gray = Store.open(root / "labstore").get("layout:bench-corner").read("gray")
    h = gray.shape[0]
    lib = gdstk.Library(unit=1e-6, precision=1e-9)
    cell = lib.new_cell("TOP")
    for r in range(h):
        for c in range(gray.shape[1]):
            g = int(gray[r, c])
            if g:
                cell.add(gdstk.rectangle((c, h - r - 1), (c + 1, h - r), layer=g))
    lib.write_gds(str(root / "naive.gds"))
    return {"wall_s": time.perf_counter() - t, "cpu_s": time.process_time() - t_cpu,
            "polygons": len(cell.polygons)}


CASES = {"export-gds": lambda root: export(root, "gds"), "verify-gds": verify,
         "export-tiff": lambda root: export(root, "tiff"),
         "quadrant-gds": lambda root: export(root, "gds", "layout:bench-quadrant"),
         "quadrant-oasis": lambda root: export(root, "oasis", "layout:bench-quadrant"),
         "quadrant-tiff": lambda root: export(root, "tiff", "layout:bench-quadrant"),
         "bare": bare, "naive-gdstk": naive,
         "export-oasis": lambda root: export(root, "oasis"),
         "export-gds-jobs-1": lambda root: export(root, "gds", jobs=1),
         "export-gds-jobs-2": lambda root: export(root, "gds", jobs=2),
         **{f"export-{fmt}-jobs-{jobs}": (lambda root, fmt=fmt, jobs=jobs: export(root, fmt, jobs=jobs))
            for fmt in ("png", "tiff") for jobs in (1, 2)},
         **{f"{fmt}-writer-jobs": (lambda root, fmt=fmt: bitmap_writer(root, fmt))
            for fmt in ("png", "tiff")},
         "worst-gds": lambda root: export(root, "gds", "layout:bench-worst"),
         "worst-oasis": lambda root: export(root, "oasis", "layout:bench-worst"),
         "worst-bare": lambda root: bare(root, "layout:bench-worst"),
         "labflow-sub": lambda root: export(root, "gds", "layout:bench-corner"), "labflow-gds-sub": gds_sub,
         "paper-plan": paper_plan, "paper-export": paper_export, "paper-verify": paper_verify,
         **{f"paper-export-{fmt}": (lambda root, fmt=fmt: paper_export(root, (fmt,)))
            for fmt in PAPER_FORMATS}}
CASE_SETS = {"paper": ["paper-plan", "paper-export", "paper-verify"]}
DEFAULT_CASES = [c for c in CASES if not c.startswith("paper")]


def _targets(results: dict, px: int) -> dict:
    """Each target of issue 24 this run measured: its value and whether it is met (None: not measured)."""
    def get(case, key):
        return results.get(case, {}).get(key)

    def peak(case):
        r = results.get(case)
        return None if not r or "failed" in r else r.get("peak_rss_bytes", 0) / 1e9

    def item(value, limit, unit):
        return {"value": value, "limit": limit, "unit": unit,
                "met": None if value is None else bool(value <= limit)}

    worst, wbare, oas = (results.get(k, {}) for k in ("worst-gds", "worst-bare", "export-oasis"))
    ratio = lambda a, b: a / b if a is not None and b else None  # noqa: E731
    j1, j2 = get("export-gds-jobs-1", "write_s"), get("export-gds-jobs-2", "write_s")
    return {
        "pixels": px, "at_issue_size": px >= 10**8,
        "worst_gds_export_with_verify_s": item(worst.get("wall_s"), 60, "s"),
        "worst_gds_export_over_bare_writer": item(ratio(worst.get("wall_s"), wbare.get("wall_s")), 2.5, "x"),
        "worst_gds_verify_over_write": item(ratio(worst.get("verify_s"), worst.get("write_s")), 1.5, "x"),
        "worst_gds_peak_rss_gb": item(peak("worst-gds"), 2, "GB"),
        "lens_gds_verify_over_write": item(ratio(get("export-gds", "verify_s"), get("export-gds", "write_s")),
                                           1.5, "x"),
        "oasis_export_with_verify_s": {**item(oas.get("wall_s"), 60, "s"), **(
            {"met": False, "failed": oas["failed"]} if "failed" in oas else {})},
        "oasis_peak_rss_gb": item(peak("export-oasis"), 2, "GB"),
        "worst_oasis_export_with_verify_s": item(get("worst-oasis", "wall_s"), 60, "s"),
        "worst_oasis_verify_over_write": item(
            ratio(get("worst-oasis", "verify_s"), get("worst-oasis", "write_s")), 1.5, "x"),
        "worst_oasis_peak_rss_gb": item(peak("worst-oasis"), 2, "GB"),
        "gds_write_jobs_1_over_jobs_2": {"value": ratio(j1, j2), "jobs_1_write_s": j1, "jobs_2_write_s": j2},
        **{f"{fmt}_jobs_1_over_jobs_2": _jobs_ratio(results, fmt) for fmt in ("png", "tiff")},
    }


def _jobs_ratio(results: dict, fmt: str) -> dict:
    """1-job over 2-job times of a bitmap format: its writer alone and its whole export's write phase."""
    w = results.get(f"{fmt}-writer-jobs", {})
    e1, e2 = (results.get(f"export-{fmt}-jobs-{j}", {}).get("write_s") for j in (1, 2))
    return {"writer": w.get("jobs_1_over_jobs_2"), "writer_jobs_1_s": w.get("jobs_1_s"),
            "writer_jobs_2_s": w.get("jobs_2_s"), "same_bytes": w.get("same_bytes"),
            "two_thread_zlib_speedup_meanwhile": w.get("two_thread_zlib_speedup"),
            "export_write": e1 / e2 if e1 is not None and e2 else None, "export_write_jobs_1_s": e1,
            "export_write_jobs_2_s": e2}


def _paper(results: dict, shape: tuple[int, int]) -> dict | None:
    """The paper-size targets of issue 24 this run measured, each met or not, and (below that size) the
    times scaled linearly by pixels to 32,160 x 21,440."""
    exp, ver, plan = (results.get(k, {}) for k in ("paper-export", "paper-verify", "paper-plan"))
    if not (exp or ver or plan):
        return None
    px, paper_px = shape[0] * shape[1], PAPER_SHAPE[0] * PAPER_SHAPE[1]
    ok = [r for r in (exp, ver) if r and "failed" not in r and "skipped" not in r]
    total = sum(r["wall_s"] for r in ok) if len(ok) == 2 else None
    peak = max(r["peak_rss_bytes"] for r in ok) / 1e9 if len(ok) == 2 else None
    predicted = plan.get("predicted", {})
    files = {f: {**v, "predicted_bytes": predicted.get(f, {}).get("bytes"),
                 "predicted_encode_s": predicted.get(f, {}).get("seconds")}
             for f, v in exp.get("files", {}).items()}

    def item(value, limit, unit):  # judged only at the paper's size: a smaller layout is not the target
        return {"value": value, "limit": limit, "unit": unit,
                "met": None if value is None or px < paper_px else bool(value <= limit)}

    out = {"measured": "one `labflow handoff export --format gds --format oasis --format tiff` process "
                       "(GDS and OASIS from one pass over the tiles, then the TIFF, then the read-back of "
                       "all three) and one `labflow handoff verify` process of that package",
           "shape_px": list(shape), "pixels": px, "at_paper_size": px >= paper_px,
           "export_wall_s": exp.get("wall_s"), "export_write_s": exp.get("write_s"),
           "export_verify_s": exp.get("verify_s"), "verify_wall_s": ver.get("wall_s"),
           "export_peak_rss_gb": exp.get("peak_rss_bytes", 0) / 1e9 or None,
           "verify_peak_rss_gb": ver.get("peak_rss_bytes", 0) / 1e9 or None,
           "make_peak_rss_gb": results.get("make", {}).get("peak_rss_bytes", 0) / 1e9 or None,
           "plan_wall_s": plan.get("wall_s"), "plan_fits_on_disk": plan.get("fits"), "files": files,
           "targets": {"export_and_verify_le_600_s": item(total, 600, "s"),
                       "peak_rss_le_4_gb": item(peak, 4, "GB")}}
    if px < paper_px and total is not None:
        k = paper_px / px
        out["scaled_to_paper_size"] = {
            "note": f"linear in pixels (x{k:.1f}), an estimate, not a measurement", "pixels": paper_px,
            "export_wall_s": exp["wall_s"] * k, "verify_wall_s": ver["wall_s"] * k, "total_wall_s": total * k,
            "total_wall_le_600_s": bool(total * k <= 600),
            "bytes": {f: v["bytes"] * k for f, v in files.items()},
            "peak_rss": "not scaled: the GDS/OASIS read-back holds bands of a fixed pixel count whatever the "
                        "layout; the TIFF read-back holds the image, 2 B/px (1.38 GB at the paper's size)"}
    return out


def child(case: str, root: Path, shape: tuple[int, int], cases: list[str]) -> None:
    resource.setrlimit(resource.RLIMIT_AS, (10 << 30, 10 << 30))  # a shared machine: stop at 10 GiB
    out = make(root, shape, cases) if case == "make" else CASES[case](root)
    usage = resource.getrusage(resource.RUSAGE_SELF)
    out.setdefault("peak_rss_bytes", usage.ru_maxrss * 1024)  # a case that ran labflow's CLI gave its own
    out.setdefault("process_cpu_s", usage.ru_utime + usage.ru_stime)
    print(json.dumps(out))


def _shape(args: argparse.Namespace) -> tuple[int, int]:
    """(rows, cols) from ``--shape RxC``, else the square ``--side``."""
    if not args.shape:
        return args.side, args.side
    try:
        h, w = (int(v) for v in args.shape.lower().split("x"))
    except ValueError:
        raise SystemExit(f"--shape {args.shape!r}: give rows x cols, e.g. --shape 32160x21440") from None
    if h < 1 or w < 1:
        raise SystemExit(f"--shape {args.shape!r}: rows and cols must be positive")
    return h, w


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--side", type=int, default=10_000, help="A square side x side layout.")
    ap.add_argument("--shape", help="ROWSxCOLS, e.g. 32160x21440 (the paper's size); overrides --side.")
    ap.add_argument("--case")
    ap.add_argument("--root")
    ap.add_argument("--cases", help="Comma-separated cases (or 'paper') to re-run; the others are kept from "
                                    "the JSON.")
    ap.add_argument("--out", default=str(OUT), help="The JSON to write (and to keep other cases from).")
    args = ap.parse_args()
    shape = _shape(args)
    out_path = Path(args.out)
    todo = ([c for name in args.cases.split(",") for c in CASE_SETS.get(name, [name])] if args.cases
            else DEFAULT_CASES)
    if args.case:
        child(args.case, Path(args.root), shape, todo)
        return
    unknown = [c for c in todo if c not in CASES]
    if unknown:
        raise SystemExit(f"unknown case {unknown[0]!r}; known: {', '.join([*CASE_SETS, *CASES])}")
    old = json.loads(out_path.read_text()) if args.cases and out_path.exists() else {}
    results = dict(old.get("cases", {}))
    started = time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())
    command = " ".join(["python benchmarks/bench_handoff.py", *sys.argv[1:]])
    uptime = subprocess.run(["uptime"], capture_output=True, text=True).stdout.strip()
    runs = old.get("runs", []) + [{"command": command, "cases": todo, "started": started,
                                   "load_at_start": os.getloadavg(), "uptime_at_start": uptime}]
    with tempfile.TemporaryDirectory(dir=os.environ.get("BENCH_TMP")) as tmp:
        for case in ["make", *todo]:
            refused = "refused" in results.get("paper-plan", {}) and "paper-plan" in todo
            if case.startswith("paper-") and case != "paper-plan" and refused:
                results[case] = {"skipped": "the plan refused: the files would not fit on the disk"}
                continue
            t = time.perf_counter()
            proc = subprocess.run([sys.executable, __file__, "--case", case, "--root", tmp, "--shape",
                                   f"{shape[0]}x{shape[1]}", "--cases", ",".join(todo)],
                                  capture_output=True, text=True)
            if proc.returncode:
                results[case] = {"failed": proc.stderr.strip().splitlines()[-1:], "wall_s":
                                 time.perf_counter() - t}
            else:
                results[case] = json.loads(proc.stdout.strip().splitlines()[-1])
            print(case, json.dumps(results[case])[:300], file=sys.stderr, flush=True)
    runs[-1]["uptime_at_end"] = subprocess.run(["uptime"], capture_output=True, text=True).stdout.strip()
    g, b, n, sub = (results.get(k, {}) for k in ("export-gds", "bare", "naive-gdstk", "labflow-sub"))
    gsub = results.get("labflow-gds-sub", {})
    px = shape[0] * shape[1]

    def ratio(x, y):
        return x / y if x is not None and y else None

    summary = {
        "gds_export_s": g.get("wall_s"), "gds_export_peak_rss_gb": g.get("peak_rss_bytes", 0) / 1e9,
        "gds_write_s": g.get("write_s"), "gds_write_cpu_s": g.get("write_cpu_s"),
        "gds_verify_in_export_s": g.get("verify_s"), "gds_verify_in_export_cpu_s": g.get("verify_cpu_s"),
        "verify_cli_s": results.get("verify-gds", {}).get("wall_s"),
        "verify_cli_cpu_s": results.get("verify-gds", {}).get("process_cpu_s"),
        "verify_cli_peak_rss_gb": results.get("verify-gds", {}).get("peak_rss_bytes", 0) / 1e9,
        "targets": {"write_le_60_s": (g.get("write_s") or 1e9) <= 60,
                    "export_with_verify_le_60_s": (g.get("wall_s") or 1e9) <= 60,
                    "peak_rss_le_4_gb": g.get("peak_rss_bytes", 1e18) <= 4e9},
        "ratio_write_over_bare_numpy_floor": {"wall": ratio(g.get("write_s"), b.get("wall_s")),
                                              "cpu": ratio(g.get("write_cpu_s"), b.get("cpu_s"))},
        "naive_gdstk_over_labflow_1000sq": {"cpu_gds_writer": ratio(n.get("cpu_s"), gsub.get("cpu_s")),
                                            "wall_gds_writer": ratio(n.get("wall_s"), gsub.get("wall_s")),
                                            "wall_write": ratio(n.get("wall_s"), sub.get("write_s")),
                                            "cpu_write": ratio(n.get("cpu_s"), sub.get("write_cpu_s")),
                                            "wall_with_verify": ratio(n.get("wall_s"), sub.get("wall_s"))},
        "formats": {k: {"s": results[k].get("wall_s"), "write_s": results[k].get("write_s"),
                        "verify_s": results[k].get("verify_s"),
                        "write_cpu_s": results[k].get("write_cpu_s"),
                        "verify_cpu_s": results[k].get("verify_cpu_s"),
                        "bytes_per_px": results[k].get("bytes_per_px"),
                        "peak_rss_gb": results[k].get("peak_rss_bytes", 0) / 1e9}
                    for k in ("export-gds", "export-oasis", "export-tiff", "quadrant-gds", "quadrant-oasis",
                              "quadrant-tiff", "worst-gds", "worst-oasis") if k in results},
        "issue_24_targets": _targets(results, px),
        "oasis_note": OASIS_NOTE,
    }
    paper = _paper(results, shape)
    if paper is not None:
        summary["paper"] = paper
    doc = {"command": " ; ".join(r.get("command", "python benchmarks/bench_handoff.py") for r in runs),
           "runs": runs,
           "machine": {"platform": platform.platform(), "python": platform.python_version(),
                       "cpus": os.cpu_count(), "load_average_at_end": os.getloadavg(),
                       "note": "shared machine: 2 cores used by several other jobs at the same time, "
                               "so absolute times are pessimistic; the ratios are from the same run"},
           "layout": {"shape_px": list(shape), "side_px": shape[0] if shape[0] == shape[1] else None,
                      "pitch_m": PITCH, "levels": LEVELS, "pixels": px,
                      "rectangles": b.get("rectangles")},
           "summary": summary, "cases": results}
    out_path.write_text(json.dumps(doc, indent=2) + "\n")
    print(json.dumps(summary, indent=2))


if __name__ == "__main__":
    main()
