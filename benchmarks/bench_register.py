"""Wall time of AFM-to-layout registration, coarse search and ECC refinement, against plain OpenCV.

Run ``python benchmarks/bench_register.py [--repeats N]``; writes ``benchmarks/results/register.json``.
For scans of 512² and 2048² pixels (at the layout pitch) inside a layout 1.25× larger, it times
:func:`coarse_placement` (8 orientations × 5 small angles × 9 scales on downsampled images) and
:func:`refine` (pyramid ECC, affine, with two re-levelling rounds). Baselines: one plain
``cv2.matchTemplate`` of the full-size scan on the full-size layout (TM_CCOEFF_NORMED, one
orientation, one scale) and one plain ``cv2.findTransformECC`` (affine, full resolution, same
criteria, started from the coarse placement). The layout is a seeded random height-level pattern
(blurred noise, 13 levels); the scan is it blurred, rotated by 2°, scaled by 1.03, with noise.
Each time is the best of ``--repeats``. ``LABFLOW_BENCH_THREADS`` sets OpenCV's thread count
(default: OpenCV's own choice).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path

import cv2
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "benchmarks" / "results" / "register.json"
PITCH = 1e-7


def make_case(n: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(scan, layout, true scan → layout matrix) for an ``n``² scan in a 1.25·``n``² layout."""
    rng = np.random.default_rng(seed)
    side = int(1.25 * n)
    noise = cv2.GaussianBlur(rng.standard_normal((side, side)).astype(np.float32), (0, 0), 6)
    layout = np.digitize(noise, np.quantile(noise, np.linspace(0, 1, 14)[1:-1])).astype(float)
    angle, mag = np.deg2rad(2.0), 1.03
    rot = mag * np.array([[np.cos(angle), -np.sin(angle)], [np.sin(angle), np.cos(angle)]])
    truth = np.eye(3)
    truth[:2, :2], truth[:2, 2] = rot, (side - 1) / 2 - rot @ np.full(2, (n - 1) / 2)
    surface = cv2.GaussianBlur(layout.astype(np.float32), (0, 0), 2.0)
    scan = cv2.warpAffine(surface, truth[:2], (n, n), flags=cv2.INTER_CUBIC | cv2.WARP_INVERSE_MAP)
    return scan + 0.05 * scan.std() * rng.standard_normal(scan.shape).astype(np.float32), layout, truth


def best_of(repeats: int, job) -> tuple[float, object]:
    """Shortest wall time (s) of ``repeats`` runs of ``job()`` and its last result."""
    times, out = [], None
    for _ in range(repeats):
        start = time.perf_counter()
        out = job()
        times.append(time.perf_counter() - start)
    return min(times), out


def run_size(n: int, repeats: int) -> dict:
    sys.path.insert(0, str(ROOT))
    from labflow.afm.register import ECC_CRITERIA, coarse_placement, corner_error, refine

    scan, layout, truth = make_case(n)
    coarse_s, placement = best_of(repeats, lambda: coarse_placement(scan, layout, PITCH, PITCH))
    fine_s, result = best_of(repeats, lambda: refine(scan, layout, PITCH, PITCH, placement))
    layout32, scan32 = layout.astype(np.float32), scan.astype(np.float32)
    match_s, _ = best_of(repeats, lambda: cv2.matchTemplate(layout32, scan32, cv2.TM_CCOEFF_NORMED))
    start = np.linalg.inv(placement.matrix)[:2].astype(np.float32)
    ecc_s, _ = best_of(repeats, lambda: cv2.findTransformECC(layout32, scan32, start.copy(),
                                                            cv2.MOTION_AFFINE, ECC_CRITERIA, None, 5))
    return {
        "scan_px": [n, n], "layout_px": list(layout.shape),
        "seconds": {"coarse": coarse_s, "fine": fine_s, "baseline_matchTemplate": match_s,
                    "baseline_findTransformECC": ecc_s},
        "ratio": {"coarse_over_matchTemplate": coarse_s / match_s,
                  "fine_over_findTransformECC": fine_s / ecc_s},
        "corner_error_px": {"coarse_max": float(corner_error(placement, truth, scan.shape).max()),
                            "fine_max": float(corner_error(result, truth, scan.shape).max())},
        "ncc": result.ncc, "success": bool(result),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--sizes", type=int, nargs="+", default=[512, 2048])
    args = parser.parse_args()
    cv2.setNumThreads(int(os.environ.get("LABFLOW_BENCH_THREADS", "-1")))
    report = {
        "command": "python benchmarks/bench_register.py " + " ".join(sys.argv[1:]),
        "machine": {"platform": platform.platform(), "python": platform.python_version(),
                    "cpus": os.cpu_count(), "opencv": cv2.__version__,
                    "opencv_threads": cv2.getNumThreads()},
        "best_of": args.repeats,
        "sizes": [run_size(n, args.repeats) for n in args.sizes],
    }
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    RESULTS.write_text(json.dumps(report, indent=2) + "\n")
    print(json.dumps(report, indent=2))


if __name__ == "__main__":
    main()
