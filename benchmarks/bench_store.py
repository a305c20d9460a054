"""Store write/read of a 1 GiB float32 record against plain h5py with the same chunks and filters.

Run from the project root:  python benchmarks/bench_store.py [--gib 1.0] [--repeats 4]
Writes benchmarks/results/store_io.json. Each case runs in its own subprocess so its peak memory
(ru_maxrss) is its own; the array is built band by band so the baseline is one copy of it.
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


def make_array(gib: float) -> np.ndarray:
    """A DOE-like float32 height map (wrapped lens zones plus roughness), built in place."""
    side = int(np.sqrt(gib * 2**30 / 4))
    a = np.empty((side, side), np.float32)
    x2 = ((np.arange(side, dtype=np.float32) - side / 2) / side) ** 2
    rng = np.random.default_rng(0)
    for y in range(0, side, 1024):
        rows = slice(y, min(y + 1024, side))
        yy = ((np.arange(rows.start, rows.stop, dtype=np.float32) - side / 2) / side) ** 2
        zones = np.mod((yy[:, None] + x2[None, :]) * 400.0, 1.0)
        a[rows] = (zones + rng.normal(0, 0.01, zones.shape).astype(np.float32)) * 1.2e-6
    return a


def case(name: str, folder: Path, gib: float) -> dict:
    import h5py

    from labflow.store import Array, Store
    from labflow.store.h5layout import COMPRESSION, default_chunks

    data = make_array(gib) if name.endswith("write") else None
    base_rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
    t0 = time.perf_counter()
    if name == "h5py-write":
        with h5py.File(folder / "plain.h5", "w") as f:
            f.create_dataset("data", data=data, chunks=default_chunks(data.shape, 4), **COMPRESSION)
    elif name == "store-write":
        store = Store.open(folder / "labstore")
        store.put("design", "bench", {"pitch_m": [1e-6, 1e-6], "wavelengths_m": [5.5e-7],
                                      "polarity": "height"}, {"height": Array(data, "m")})
    elif name == "h5py-read":
        with h5py.File(folder / "plain.h5", "r") as f:
            ds = f["data"]
            out = np.empty(ds.shape, ds.dtype)
            ds.read_direct(out)
    elif name == "store-read":
        out = Store.open(folder / "labstore").get("design:bench@latest").read("height")
    seconds = time.perf_counter() - t0
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
    return {"case": name, "seconds": seconds, "peak_rss_bytes": peak,
            "peak_rss_before_bytes": base_rss, "array_bytes": int(np.prod(make_shape(gib))) * 4}


def make_shape(gib: float) -> tuple[int, int]:
    side = int(np.sqrt(gib * 2**30 / 4))
    return side, side


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--gib", type=float, default=1.0)
    parser.add_argument("--repeats", type=int, default=4)
    parser.add_argument("--case")
    parser.add_argument("--folder")
    args = parser.parse_args()
    if args.case:
        print(json.dumps(case(args.case, Path(args.folder), args.gib)))
        return
    from labflow.store import Store

    results: dict[str, list[dict]] = {}
    pair_ratios: dict[str, list[float]] = {"write": [], "read": []}
    with tempfile.TemporaryDirectory(dir=Path(__file__).parent) as tmp:
        for r in range(args.repeats):
            folder = Path(tmp) / f"r{r}"
            folder.mkdir()
            Store.create(folder / "labstore")
            for op in ("write", "read"):
                # alternate which goes first, so slow drifts of a shared machine cancel out
                order = ["h5py", "store"] if r % 2 == 0 else ["store", "h5py"]
                seconds = {}
                for who in order:
                    name = f"{who}-{op}"
                    out = subprocess.run([sys.executable, __file__, "--case", name, "--folder",
                                          str(folder), "--gib", str(args.gib)],
                                         capture_output=True, text=True, check=True)
                    row = json.loads(out.stdout)
                    results.setdefault(name, []).append(row)
                    seconds[who] = row["seconds"]
                    print(f"{name:12s} {row['seconds']:7.2f} s  peak "
                          f"{row['peak_rss_bytes'] / 2**30:.2f} GiB", flush=True)
                pair_ratios[op].append(seconds["h5py"] / seconds["store"])
    best = {k: min(v, key=lambda row: row["seconds"]) for k, v in results.items()}
    size = best["store-write"]["array_bytes"]
    summary = {
        "command": "python benchmarks/bench_store.py " + " ".join(sys.argv[1:]),
        "machine": {"platform": platform.platform(), "python": platform.python_version(),
                    "cpus": os.cpu_count()},
        "array": {"shape": list(make_shape(args.gib)), "dtype": "float32", "bytes": size},
        "filters": "gzip level 4 + shuffle + fletcher32, chunks of about 1 MiB (512x512)",
        "store_work": "finite check, sha256 in a thread beside the write, fsync, rename, catalog",
        "repeats": args.repeats,
        "throughput_ratio_store_over_h5py": {
            op: {"median_of_pairs": statistics.median(v), "pairs": v,
                 "best_over_best": best[f"h5py-{op}"]["seconds"] / best[f"store-{op}"]["seconds"]}
            for op, v in pair_ratios.items()},
        "target_ratio": 0.85,
        "seconds_best": {k: v["seconds"] for k, v in best.items()},
        "peak_rss_over_array_size": {k: v["peak_rss_bytes"] / size for k, v in best.items()},
        "peak_rise_during_operation_over_array_size": {
            k: (v["peak_rss_bytes"] - v["peak_rss_before_bytes"]) / size for k, v in best.items()},
        "all_runs": results,
    }
    OUT.parent.mkdir(exist_ok=True)
    OUT.write_text(json.dumps(summary, indent=2) + "\n")
    print(json.dumps({k: summary[k] for k in ("throughput_ratio_store_over_h5py",
                                              "peak_rss_over_array_size",
                                              "peak_rise_during_operation_over_array_size")}, indent=2))


if __name__ == "__main__":
    main()
