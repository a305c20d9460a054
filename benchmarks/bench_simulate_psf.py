"""simulate.psf streamed against the in-memory computation it replaced: wall time and peak memory by size.

Run ``python benchmarks/bench_simulate_psf.py [--quick]``; writes ``benchmarks/results/simulate_psf.json``.
Each (size, mode) runs in its own subprocess, one torch thread: ``ru_maxrss`` is per process, so the
peak over the process's idle size (after imports and a 64^2 warm-up run) is the run's own. Modes:
``in_memory`` is the former recipe body (whole layout -> depth -> transmission -> angular_spectrum ->
normalised intensity -> store.put), ``streamed_256MiB`` / ``streamed_16MiB`` the recipe with that
working memory. The layout is a Fresnel-zone pattern of 256 levels at 1 um, one wavelength (633 nm),
distance 2 mm, no aperture.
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
RESULTS = ROOT / "benchmarks" / "results" / "simulate_psf.json"
PITCH, LAM, Z = 1e-6, 633e-9, 2e-3
META = {"pitch_m": [PITCH, PITCH], "levels": 256, "polarity": "depth", "level_height_m": 4e-9,
        "description": "benchmark layout"}


def _rss() -> int:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024


def _layout(store, name: str, side: int):
    import numpy as np

    with store.writer("layout", name, META) as w:
        sink = w.create_array("gray", (side, side), np.uint16, "1", pitch=(PITCH, PITCH),
                              origin=(-(side // 2) * PITCH,) * 2)
        x = (np.arange(side) - side // 2) * PITCH
        for y0 in range(0, side, 256):
            y = x[y0:y0 + 256, None]
            sink[y0:y0 + 256] = ((y**2 + x[None, :] ** 2) / (LAM * 0.05) % 1 * 255).astype(np.uint16)
    return w.record


def in_memory(store, layout) -> None:
    import numpy as np
    import torch

    from labflow.optics import ORMOCOMP, Grid, angular_spectrum, transmission
    from labflow.store import Array

    info = layout.arrays["gray"]
    depth = layout.read("gray").astype(np.float64) * META["level_height_m"]
    grid = Grid(depth.shape, info.pitch, origin=info.origin)
    lam = torch.tensor([LAM], dtype=torch.float64)
    out = angular_spectrum(transmission(torch.as_tensor(depth), lam, ORMOCOMP), grid, lam, Z)
    intensity = out.abs().square().numpy().astype(np.float32)
    intensity /= intensity.sum(axis=(-2, -1), keepdims=True)
    store.put("simulation", "bench", {"method": "in-memory baseline", "wavelengths_m": [LAM], "distance_m": Z,
                                      "pitch_m": [PITCH, PITCH], "material": "OrmoComp"},
              {"intensity": Array(intensity, "1", pitch=info.pitch, origin=info.origin)}, parents=[layout.id])


def case(side: int, mode: str) -> dict:
    import torch

    from labflow.recipes._runtime.runner import run_recipe
    from labflow.store import Store

    torch.set_num_threads(1)
    with tempfile.TemporaryDirectory() as tmp:
        store = Store.create(Path(tmp) / "store")
        warm, big = _layout(store, "warm", 64), _layout(store, "big", side)
        budget = {"streamed_256MiB": 256 << 20, "streamed_16MiB": 16 << 20}.get(mode)

        def go(layout):
            if budget is None:
                in_memory(store, layout)
            else:
                run_recipe(store, "simulate.psf", {"layout": layout.ref, "distance_m": Z,
                                                   "wavelengths_m": [LAM], "working_memory_bytes": budget})

        go(warm)
        idle = _rss()
        start = time.perf_counter()
        go(big)
        seconds = time.perf_counter() - start
        return {"side_px": side, "mode": mode, "seconds": seconds, "peak_rss_mb": _rss() / 1e6,
                "peak_over_idle_mb": (_rss() - idle) / 1e6}


def run_case(side: int, mode: str) -> dict:
    code = (f"import json, sys; sys.path.insert(0, {str(ROOT / 'benchmarks')!r}); "
            f"import bench_simulate_psf as b; print(json.dumps(b.case({side}, {mode!r})))")
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, env=env)
    return json.loads(done.stdout.strip().splitlines()[-1])


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--quick", action="store_true", help="sizes 512 and 1024 only")
    args = parser.parse_args()
    sides = (512, 1024) if args.quick else (1024, 2048, 4096)
    rows = [run_case(s, m) for s in sides for m in ("in_memory", "streamed_256MiB", "streamed_16MiB")]
    for r in rows:
        print(json.dumps(r))
    by = {(r["side_px"], r["mode"]): r for r in rows}
    ratios = {f"{s}px": {m: {"time_ratio": by[s, m]["seconds"] / by[s, "in_memory"]["seconds"],
                             "peak_over_idle_ratio": by[s, m]["peak_over_idle_mb"]
                             / by[s, "in_memory"]["peak_over_idle_mb"]}
                         for m in ("streamed_256MiB", "streamed_16MiB")} for s in sides}
    RESULTS.write_text(json.dumps({
        "command": "python benchmarks/bench_simulate_psf.py" + (" --quick" if args.quick else ""),
        "machine": {"platform": platform.platform(), "cpus": os.cpu_count(),
                    "load_avg_at_start": os.getloadavg()},
        "note": "one torch thread; baseline = the former in-memory recipe body in the same script",
        "cases": rows, "ratios_to_in_memory": ratios}, indent=2) + "\n")


if __name__ == "__main__":
    main()
