"""Store write/read of a 1 GiB float32 record: the default codec and gzip, against the disk and h5py.

Run from the project root:  python benchmarks/bench_store.py [--gib 1.0] [--repeats 2]
Writes benchmarks/results/store_io.json.

Each repeat runs every case once, in its own subprocess (so its peak memory is its own), in an
order that alternates between repeats so that slow drifts of a shared machine cancel in the ratios:

- ``write:raw``: the array's bytes with one ``write()`` and ``fsync`` (the disk's speed);
- ``write:h5py:<codec>`` / ``write:store:<codec>``: plain h5py with the store's chunks and filters
  (plus the same ``fsync``), and ``Store.put`` (finite check, sha256, fsync, rename, catalog);
- ``write:h5py:none`` and ``write:h5py:lzf``: uncompressed and lzf files, for the read baseline and
  the compression-ratio target;
- ``read:h5py:<codec>`` / ``read:store:<codec>``: the whole array back into memory, through h5py's
  filter pipeline and through ``Record.read`` (which decodes the default codec in threads,
  :mod:`labflow.store.parallel_read`). Reads come from the page cache (the file was just written),
  so they measure decompression, not the disk. Before its timed read, each read case fills and frees
  an array of the read's size: on this virtual machine the first touch of memory that the host has
  not backed yet costs up to 2 s per GiB (against 0.2 s for memory touched before), and which
  subprocess gets such memory is chance; so each read then pays ordinary page faults.

``--interleaved-reads N`` reruns only the read rows of the default codec: the files are written
once and read once untimed (so all three are in the page cache alike), then read N times each in
rotating order; the ratios of each round go into the same JSON under ``interleaved_reads``. With
``--cold`` every file's pages are dropped from the page cache before each timed read (``fsync`` and
``posix_fadvise(DONTNEED)``, no root needed), so the reads come from the disk, as a record written
yesterday is read today; those rounds go under ``interleaved_reads_cold``.

``--breakdown`` times, in CPU seconds of one process (robust on a shared machine), where a read's
time goes: the same array read back uncompressed, uncompressed + fletcher32, Blosc2 without and
with fletcher32, each with one Blosc2 thread (HDF5 runs a dataset's filter pipeline chunk by chunk
in one thread); the result goes under ``read_breakdown``.

Targets (issue 15): default write >= 0.5x raw, default read >= 0.5x uncompressed h5py read,
default compression ratio >= lzf's, and store over plain h5py >= 0.85x for the same filters.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

OUT = Path(__file__).parent / "results" / "store_io.json"
CODECS = ("blosc2-lz4", "gzip")
SECTIONS = ("interleaved_reads", "interleaved_reads_cold", "read_breakdown")  # written by other modes
TARGETS = {"default_write_over_raw": 0.5, "default_read_over_uncompressed_h5py": 0.5,
           "default_ratio_over_lzf": 1.0, "store_over_h5py": 0.85}


def make_shape(gib: float) -> tuple[int, int]:
    side = int(np.sqrt(gib * 2**30 / 4))
    return side, side


def make_array(gib: float) -> np.ndarray:
    """A DOE-like float32 height map (wrapped lens zones plus roughness), built in place."""
    side = make_shape(gib)[0]
    a = np.empty((side, side), np.float32)
    x2 = ((np.arange(side, dtype=np.float32) - side / 2) / side) ** 2
    rng = np.random.default_rng(0)
    for y in range(0, side, 1024):
        rows = slice(y, min(y + 1024, side))
        yy = ((np.arange(rows.start, rows.stop, dtype=np.float32) - side / 2) / side) ** 2
        zones = np.mod((yy[:, None] + x2[None, :]) * 400.0, 1.0)
        a[rows] = (zones + rng.normal(0, 0.01, zones.shape).astype(np.float32)) * 1.2e-6
    return a


def _fsync(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def evict(path: Path) -> None:
    """Drop a file's clean pages from the page cache, so that its next read comes from the disk."""
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
        os.posix_fadvise(fd, 0, 0, os.POSIX_FADV_DONTNEED)
    finally:
        os.close(fd)


def case(name: str, folder: Path, gib: float, cold: bool = False) -> dict:
    """Run one case; returns its timing and sizes (``cold``: a read from the disk, not the cache)."""
    import h5py

    from labflow.store import Array, Store
    from labflow.store.h5layout import default_chunks, filters

    op, who, codec = (name.split(":") + [""])[:3]
    data = make_array(gib) if op == "write" else None
    base_rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
    path = folder / f"{who}-{codec}.h5"
    plain_filters = {"none": {}, "lzf": {"compression": "lzf", "shuffle": True, "fletcher32": True}}
    if op == "read":  # memory the host has not backed costs up to 2 s/GiB to touch first (see above)
        np.ones(make_shape(gib), np.float32)
    if cold and op == "read":
        evict(Store.open(folder / f"store-{codec}").get("design:bench@latest").path if who == "store"
               else path)
    t0 = time.perf_counter()
    if name == "write:raw":
        path = folder / "raw.bin"
        with open(path, "wb") as f:
            f.write(memoryview(data).cast("B"))
            f.flush()
            os.fsync(f.fileno())
    elif op == "write" and who == "h5py":
        kw = plain_filters.get(codec) if codec in plain_filters else filters(codec)
        with h5py.File(path, "w") as f:
            f.create_dataset("data", data=data, chunks=default_chunks(data.shape, 4), **kw)
        _fsync(path)
    elif op == "write" and who == "store":
        store = Store.open(folder / f"store-{codec}")
        store.put("design", "bench", {"pitch_m": [1e-6, 1e-6], "wavelengths_m": [5.5e-7],
                                      "polarity": "height"}, {"height": Array(data, "m")})
        path = store.get("design:bench@latest").path
    elif op == "read" and who == "h5py":
        with h5py.File(path, "r") as f:
            ds = f["data"]
            out = np.empty(ds.shape, ds.dtype)
            ds.read_direct(out)
    elif op == "read" and who == "store":
        store = Store.open(folder / f"store-{codec}")
        rec = store.get("design:bench@latest")
        out = rec.read("height")
        path = rec.path
    seconds = time.perf_counter() - t0
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
    size = int(np.prod(make_shape(gib))) * 4
    return {"case": name, "seconds": seconds, "file_bytes": path.stat().st_size,
            "array_bytes": size, "peak_rss_bytes": peak, "peak_rss_before_bytes": base_rss}


def cases() -> list[str]:
    writes = ["write:raw", "write:h5py:none", "write:h5py:lzf"]
    for codec in CODECS:
        writes += [f"write:h5py:{codec}", f"write:store:{codec}"]
    reads = ["read:h5py:none"]
    for codec in CODECS:
        reads += [f"read:h5py:{codec}", f"read:store:{codec}"]
    return writes + reads


def run_repeat(r: int, folder: Path, gib: float, rows: dict[str, list[dict]]) -> dict[str, dict]:
    from labflow.store import Store

    for codec in CODECS:
        Store.create(folder / f"store-{codec}", codec=codec)
    names = cases()
    writes = [n for n in names if n.startswith("write")]
    reads = [n for n in names if n.startswith("read")]
    if r % 2:  # alternate the order, so that drifts of a shared machine cancel out
        writes, reads = writes[::-1], reads[::-1]
    got = {}
    for name in writes + reads:
        out = subprocess.run([sys.executable, __file__, "--case", name, "--folder", str(folder),
                              "--gib", str(gib)], capture_output=True, text=True, check=True)
        row = json.loads(out.stdout)
        row["repeat"] = r
        rows.setdefault(name, []).append(row)
        got[name] = row
        print(f"r{r} {name:24s} {row['seconds']:7.2f} s  file {row['file_bytes'] / 2**20:7.1f} MiB",
              flush=True)
    return got


def ratios(got: dict[str, dict]) -> dict[str, float]:
    """The target ratios of one repeat (speeds as inverse times, >1 is faster)."""
    t = {k: v["seconds"] for k, v in got.items()}
    size = {k: v["array_bytes"] / v["file_bytes"] for k, v in got.items()}
    out = {"default_write_over_raw": t["write:raw"] / t["write:store:blosc2-lz4"],
           "default_read_over_uncompressed_h5py": t["read:h5py:none"] / t["read:store:blosc2-lz4"],
           "default_ratio_over_lzf": size["write:store:blosc2-lz4"] / size["write:h5py:lzf"],
           "gzip_write_over_raw": t["write:raw"] / t["write:store:gzip"],
           "gzip_read_over_uncompressed_h5py": t["read:h5py:none"] / t["read:store:gzip"]}
    for codec in CODECS:
        for op in ("write", "read"):
            out[f"store_over_h5py_{op}_{codec}"] = t[f"{op}:h5py:{codec}"] / t[f"{op}:store:{codec}"]
    return out


def _run_case(name: str, folder: Path, gib: float, cold: bool = False) -> dict:
    out = subprocess.run([sys.executable, __file__, "--case", name, "--folder", str(folder),
                          "--gib", str(gib)] + ["--cold"] * cold, capture_output=True, text=True, check=True)
    return json.loads(out.stdout)


def interleaved_reads(args: argparse.Namespace) -> None:
    """The read rows again, interleaved: N rounds of the three reads in rotating order."""
    from labflow.store import Store

    names = ["read:h5py:none", "read:h5py:blosc2-lz4", "read:store:blosc2-lz4"]
    rounds, load = [], [os.getloadavg()[0]]
    with tempfile.TemporaryDirectory(dir=Path(__file__).parent) as tmp:
        folder = Path(tmp)
        Store.create(folder / "store-blosc2-lz4")
        for name in ("write:h5py:none", "write:h5py:blosc2-lz4", "write:store:blosc2-lz4"):
            _run_case(name, folder, args.gib)
        for name in names:  # once untimed: every file in the page cache alike
            _run_case(name, folder, args.gib)
        for r in range(args.interleaved_reads):
            k = r % len(names)
            t = {n: _run_case(n, folder, args.gib, args.cold)["seconds"] for n in names[k:] + names[:k]}
            rounds.append({"seconds": t,
                           "default_read_over_uncompressed_h5py": t[names[0]] / t[names[2]],
                           "store_over_h5py_read_blosc2-lz4": t[names[1]] / t[names[2]]})
            print(json.dumps(rounds[-1]), flush=True)
        load.append(os.getloadavg()[0])
    summary = json.loads(OUT.read_text())
    summary["interleaved_reads_cold" if args.cold else "interleaved_reads"] = {
        "command": "python benchmarks/bench_store.py " + " ".join(sys.argv[1:]),
        "what": "files written once, read once untimed, then each read once per round in rotating "
                + ("order, each file dropped from the page cache before its read (from the disk)"
                   if args.cold else "order (warm page cache for all three)"),
        "load_average_1min_before_after": load, "note": args.note,
        "median": {k: statistics.median(r[k] for r in rounds) for k in
                   ("default_read_over_uncompressed_h5py", "store_over_h5py_read_blosc2-lz4")},
        "rounds": rounds}
    OUT.write_text(json.dumps(summary, indent=2) + "\n")
    print(json.dumps(summary["interleaved_reads_cold" if args.cold else "interleaved_reads"]["median"],
                     indent=2))


def read_breakdown(args: argparse.Namespace) -> None:
    """CPU seconds of whole-array reads through each stage of the default codec's filter pipeline."""
    import h5py
    import hdf5plugin

    from labflow.store.h5layout import default_chunks

    data = make_array(args.gib)
    blosc = hdf5plugin.Blosc2("lz4", 5, hdf5plugin.Blosc2.SHUFFLE)
    pipelines = {"none": {}, "fletcher32": {"fletcher32": True}, "blosc2-lz4": dict(blosc),
                 "blosc2-lz4+fletcher32": {**blosc, "fletcher32": True}}
    cpu: dict[str, list[float]] = {k: [] for k in pipelines}
    out = np.empty_like(data)
    with tempfile.TemporaryDirectory(dir=Path(__file__).parent) as tmp:
        for k, kw in pipelines.items():
            with h5py.File(Path(tmp) / f"{k}.h5", "w") as f:
                f.create_dataset("data", data=data, chunks=default_chunks(data.shape, 4), **kw)
        for r in range(args.repeats):
            for k in list(pipelines)[:: 1 if r % 2 == 0 else -1]:
                t0 = time.process_time()
                with h5py.File(Path(tmp) / f"{k}.h5", "r") as f:
                    f["data"].read_direct(out)
                cpu[k].append(time.process_time() - t0)
    best = {k: min(v) for k, v in cpu.items()}
    summary = json.loads(OUT.read_text())
    summary["read_breakdown"] = {
        "command": "BLOSC_NTHREADS=1 python benchmarks/bench_store.py " + " ".join(sys.argv[1:]),
        "what": "CPU seconds (best of the repeats) of reading the whole array from the page cache",
        "array_bytes": data.nbytes, "cpu_seconds_best": best, "cpu_seconds_all": cpu,
        "speed_over_uncompressed": {k: best["none"] / v for k, v in best.items()}}
    OUT.write_text(json.dumps(summary, indent=2) + "\n")
    print(json.dumps(summary["read_breakdown"]["speed_over_uncompressed"], indent=2))


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--gib", type=float, default=1.0)
    parser.add_argument("--repeats", type=int, default=2)
    parser.add_argument("--case")
    parser.add_argument("--folder")
    parser.add_argument("--note", default="", help="What else ran on the machine meanwhile.")
    parser.add_argument("--interleaved-reads", type=int, default=0, metavar="N")
    parser.add_argument("--cold", action="store_true", help="read from the disk, not the page cache")
    parser.add_argument("--breakdown", action="store_true", help="CPU time of each read pipeline stage")
    args = parser.parse_args()
    if args.case:
        print(json.dumps(case(args.case, Path(args.folder), args.gib, args.cold)))
        return
    if args.interleaved_reads:
        interleaved_reads(args)
        return
    if args.breakdown:
        read_breakdown(args)
        return
    rows: dict[str, list[dict]] = {}
    per_repeat = []
    load = [os.getloadavg()[0]]
    for r in range(args.repeats):
        with tempfile.TemporaryDirectory(dir=Path(__file__).parent) as tmp:
            per_repeat.append(ratios(run_repeat(r, Path(tmp), args.gib, rows)))
        load.append(os.getloadavg()[0])
    median = {k: statistics.median(p[k] for p in per_repeat) for k in per_repeat[0]}
    any_row = rows["write:raw"][0]
    ratio = {k.split(":", 1)[1]: v[0]["array_bytes"] / v[0]["file_bytes"]
             for k, v in rows.items() if k.startswith("write:") and k != "write:raw"}
    checks = {
        "default_write_over_raw": median["default_write_over_raw"],
        "default_read_over_uncompressed_h5py": median["default_read_over_uncompressed_h5py"],
        "default_ratio_over_lzf": median["default_ratio_over_lzf"],
        "store_over_h5py": min(v for k, v in median.items() if k.startswith("store_over_h5py")),
    }
    summary = {
        "command": "python benchmarks/bench_store.py " + " ".join(sys.argv[1:]),
        "machine": {"platform": platform.platform(), "python": platform.python_version(),
                    "cpus": os.cpu_count(), "blosc_threads": os.environ.get("BLOSC_NTHREADS", "1 (default)"),
                    "load_average_1min_before_and_after_each_repeat": load,
                    "shared": "the machine may be shared (see note); each repeat runs every case once, "
                              "in alternating order, and the ratios are taken within a repeat (then "
                              "the median over repeats)",
                    "note": args.note},
        "array": {"shape": list(make_shape(args.gib)), "dtype": "float32",
                  "bytes": any_row["array_bytes"]},
        "codecs": {"blosc2-lz4": "Blosc2 LZ4 level 5 + byte shuffle (hdf5plugin), fletcher32, chunks "
                                 "of about 1 MiB (512x512); the store default",
                   "gzip": "gzip level 4 + shuffle + fletcher32, same chunks; per-store option and "
                           "export-bundle --portable"},
        "store_work": "finite check, sha256 in a thread beside the write, fsync, rename, catalog; "
                      "plain h5py writes are fsync'd too",
        "reads": "from the page cache (files just written): decompression speed, not the disk's",
        "repeats": args.repeats,
        "targets": TARGETS,
        "results_vs_targets": {k: {"value": v, "target": TARGETS[k], "met": v >= TARGETS[k]}
                               for k, v in checks.items()},
        "ratios_median_of_repeats": median,
        "ratios_per_repeat": per_repeat,
        "compression_ratio": ratio,
        "seconds_median": {k: statistics.median(r["seconds"] for r in v) for k, v in rows.items()},
        "peak_rss_over_array_size": {k: max(r["peak_rss_bytes"] for r in v) / any_row["array_bytes"]
                                     for k, v in rows.items()},
        "all_runs": rows,
    }
    OUT.parent.mkdir(exist_ok=True)
    kept = json.loads(OUT.read_text()) if OUT.exists() else {}  # the other modes' runs, each with its command
    summary.update({k: kept[k] for k in SECTIONS if k in kept})
    OUT.write_text(json.dumps(summary, indent=2) + "\n")
    print(json.dumps({k: summary[k] for k in ("results_vs_targets", "ratios_median_of_repeats",
                                              "compression_ratio")}, indent=2))


if __name__ == "__main__":
    main()
