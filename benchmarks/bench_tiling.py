"""Peak memory of ``tile_map`` as a float32 height map in a chunked HDF5 file grows from 8k^2 to 32k^2.

Run ``python benchmarks/bench_tiling.py [--quick]``; writes ``benchmarks/results/tiling_cpu.json``.
Each size runs in its own subprocess (peak ``ru_maxrss`` is per process). The per-tile operation is
height -> complex transmission of OrmoComp at 550 nm -> a 9x9 box blur of the real part, with a 4 px
halo, so it reads neighbours, computes in float64 and writes float32. The input is written chunk row by
chunk row so that making it never holds the whole map either.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "benchmarks" / "results" / "tiling_cpu.json"
TILE, HALO, CHUNK = 2048, 4, 512


def per_tile(block, tile):
    import torch
    from scipy.ndimage import uniform_filter

    from labflow.optics import ORMOCOMP, transmission

    t = transmission(torch.from_numpy(block), 550e-9, ORMOCOMP)
    return uniform_filter(t.real.numpy(), size=2 * HALO + 1, mode="constant")


def run_size(n: int, workers: int) -> dict:
    import h5py
    import numpy as np

    sys.path.insert(0, str(ROOT))
    from labflow.optics import tile_map

    rss_start = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
    with tempfile.TemporaryDirectory(dir=os.environ.get("LABFLOW_BENCH_TMP")) as folder:
        path = Path(folder) / "height.h5"
        rng = np.random.default_rng(0)
        start = time.perf_counter()
        with h5py.File(path, "w") as f:
            height = f.create_dataset("height", shape=(n, n), dtype=np.float32, chunks=(CHUNK, CHUNK))
            for y in range(0, n, CHUNK):
                height[y:y + CHUNK] = rng.random((min(CHUNK, n - y), n), dtype=np.float32) * 1e-6
        write_s = time.perf_counter() - start
        rss_after_write = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
        with h5py.File(path, "r+") as f:
            out = f.create_dataset("blurred", shape=(n, n), dtype=np.float32, chunks=(CHUNK, CHUNK))
            start = time.perf_counter()
            if workers > 1:
                from concurrent.futures import ThreadPoolExecutor

                with ThreadPoolExecutor(workers) as pool:
                    tile_map(per_tile, f["height"], out, tile=TILE, halo=HALO, executor=pool,
                             max_in_flight=workers)
            else:
                tile_map(per_tile, f["height"], out, tile=TILE, halo=HALO)
            map_s = time.perf_counter() - start
    return {
        "n": n, "pixels": n * n, "input_bytes": n * n * 4, "tile": TILE, "halo": HALO, "chunk": CHUNK,
        "workers": workers, "write_input_s": write_s, "tile_map_s": map_s,
        "rss_at_start_bytes": rss_start, "rss_after_input_bytes": rss_after_write,
        "peak_rss_bytes": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="8k and 16k only")
    parser.add_argument("--workers", type=int, default=2, help="threads running the per-tile function")
    parser.add_argument("--size", type=int, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.size:
        print(json.dumps(run_size(args.size, args.workers)))
        return
    import torch

    sizes = (8192, 16384) if args.quick else (8192, 16384, 32768)
    results = []
    for n in sizes:
        done = subprocess.run([sys.executable, __file__, "--size", str(n), "--workers", str(args.workers)],
                              capture_output=True, text=True, check=False)
        entry = json.loads(done.stdout.strip().splitlines()[-1]) if done.returncode == 0 else {
            "n": n, "skipped": f"failed: {done.stderr.strip()[-300:]}"}
        results.append(entry)
        print(json.dumps(entry), flush=True)
    block = (TILE + 2 * HALO) ** 2
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    RESULTS.write_text(json.dumps({
        "command": " ".join(["python", "benchmarks/bench_tiling.py"] + (["--quick"] if args.quick else [])
                            + ([f"--workers {args.workers}"] if args.workers != 2 else [])),
        "machine": {"platform": platform.platform(), "cpu_count": os.cpu_count(),
                    "python": platform.python_version(), "torch": torch.__version__},
        "per_tile_op": "OrmoComp transmission at 550 nm (float64 phase) -> 9x9 box blur of Re(t)",
        "expected_peak_growth":
            f"flat: ~workers x (float32 block + complex64 and float64 temporaries) of {block} px",
        "results": results,
    }, indent=2))


if __name__ == "__main__":
    main()
