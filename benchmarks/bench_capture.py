"""Capture pipeline timings, each against a baseline run in the same process.

1. RAW -> linear RGB of ``../shared/data/raw/Blackmagic.dng`` (2176 x 4128): labflow's
   ``read_raw`` (file read, SHA-256, TIFF extent checks, LibRaw decode) + ``linear_rgb`` (B.4)
   against ``rawpy.imread(...).postprocess`` with linear 16-bit output and no auto-brightening,
   once with bilinear demosaicing (LibRaw's LINEAR, the same interpolation class as B.4) and once
   with LibRaw's default AHD. Runs are interleaved; ratios are given of the best (the machine's
   floor, robust to other load on a shared machine) and of the median of ``--repeat`` runs.
2. Slanted-edge SFR (``edge_sfr``, sfrmat5 steps, R, G, B and luminance) of a synthetic 4096 x 4096
   RGB edge at 5 degrees, against the least any slanted-edge method does: one float64 conversion and
   one row derivative of the four channels.
3. Report generation: ``report.psf`` on demo-sized captures against the four figures alone
   (:func:`report_generation`); ``--report-only`` runs this part alone into ``capture_report.json``.

Run from the project root::

    python benchmarks/bench_capture.py [--repeat 5] [--edge-size 4096]

Writes ``benchmarks/results/capture.json``.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import sys
import time
from pathlib import Path

import numpy as np

from labflow.capture.linear import linear_rgb
from labflow.capture.mtf import edge_sfr
from labflow.capture.raw import read_raw

ROOT = Path(__file__).resolve().parents[1]
DNG = ROOT.parent / "shared" / "data" / "raw" / "Blackmagic.dng"


def timed(fn) -> float:
    t0 = time.perf_counter()
    fn()
    return time.perf_counter() - t0


def labflow_linear() -> None:
    linear_rgb(read_raw(DNG))


def rawpy_linear(algorithm: str) -> None:
    import rawpy

    with rawpy.imread(str(DNG)) as raw:
        raw.postprocess(demosaic_algorithm=getattr(rawpy.DemosaicAlgorithm, algorithm), gamma=(1, 1),
                        no_auto_bright=True, output_bps=16, use_camera_wb=True, user_flip=0)


def edge_image(size: int) -> np.ndarray:
    from scipy.special import erf

    y, x = np.indices((size, size), dtype=np.float64)
    a = np.radians(5.0)
    d = (x - size / 2 - (y - size / 2) * np.tan(a)) * np.cos(a)
    step = 0.5 * (1 + erf(d / (np.sqrt(2) * 1.2)))
    return np.stack([0.1 + k * step for k in (0.5, 0.7, 0.6)], axis=-1)


def edge_baseline(image: np.ndarray) -> None:
    a = np.asarray(image, dtype=np.float64)
    stack = np.concatenate([np.moveaxis(a, 2, 0), (a @ np.array([0.213, 0.715, 0.072]))[None]])
    np.diff(stack, axis=2)


def report_generation(repeat: int) -> dict:
    """``report.psf`` on demo-sized captures against its drawing floor, in a temporary store.

    Inputs: a 3 x 1000 x 1000 simulation at 1 um (the demo's window; Gaussian PSFs of 5-9 um) and
    256 x 256 synthetic Bayer DNGs of a point source and a Siemens star at 4 um, ingested. The recipe
    (B.4 of both captures, PSF extraction on a 128-px crop, box integration, comparison, Wiener
    restorations, ISP, four figures, the record) is timed with its stages from its progress calls;
    the floor is ``psf_report.build`` alone (the same four figures drawn and PNG-encoded).
    """
    import tempfile

    from scipy.signal import fftconvolve

    from labflow.capture.compare import compare, pixel_integrate
    from labflow.capture.synthetic import SensorModel, psf_scene, render_mosaic, write_dng
    from labflow.recipes._runtime.runner import run_recipe
    from labflow.report.psf_report import Restorations, build
    from labflow.store import Array, Store

    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        store = Store.create(root / "labstore")
        x = (np.arange(1000) + 0.5) * 1e-6 - 500e-6
        r2 = x[:, None] ** 2 + x[None, :] ** 2
        sim = np.stack([np.exp(-r2 / (2 * s**2)) for s in (9e-6, 5e-6, 8e-6)])   # 450, 550, 650 nm
        sim = (sim / sim.sum(axis=(1, 2), keepdims=True)).astype(np.float32)
        sim_rec = store.put("simulation", "bench", {
            "method": "analytic Gaussians", "wavelengths_m": [450e-9, 550e-9, 650e-9], "distance_m": 1e-2,
            "pitch_m": [1e-6, 1e-6]}, {"intensity": Array(sim, "1", pitch=(1e-6, 1e-6))})
        offset = 500e-6 - 80.8 * 4e-6
        truth = pixel_integrate(sim[::-1], (1e-6, 1e-6), (160, 160), (4e-6, 4e-6), (offset, offset))
        sensor = SensorModel()
        write_dng(root / "spot.dng", render_mosaic(psf_scene(truth, (256, 256), (128, 128)), sensor), sensor)
        y, xx = np.indices((256, 256)) - 127.5
        chart = 0.1 + 0.5 * (np.cos(np.arctan2(y, xx) * 36) > 0)
        scene = np.stack([fftconvolve(chart, p / p.sum(), mode="same") for p in truth])
        write_dng(root / "star.dng", render_mosaic(np.clip(scene, 0, 1), sensor, seed=1), sensor)
        ids = [run_recipe(store, "capture.ingest", {"files": [str(root / f"{n}.dng")], "pitch_m": 4e-6,
                                                    "name": n}).outputs[0].id for n in ("spot", "star")]
        params = {"measured": ids[0], "simulated": sim_rec.id, "scene": ids[1], "crop_px": 128}
        run_recipe(store, "report.psf", params)                                  # warm-up: imports
        totals, stages, floors = [], [], []
        for _ in range(repeat):
            marks = [time.perf_counter()]
            note = lambda message, fraction, marks=marks: marks.append(time.perf_counter())  # noqa: E731
            result = run_recipe(store, "report.psf", params, progress=note)
            totals.append(time.perf_counter() - marks[0])
            stages.append({"b4_and_psf_extraction": marks[1] - marks[0], "comparison": marks[2] - marks[1],
                           "restorations_figures_html": marks[3] - marks[2]})
        rec = result.outputs[0]
        names = list(rec.metadata["metrics"]["channels"])
        meas, simu = rec.read("psf_measured"), rec.read("psf_simulated")
        cmp = compare(dict(zip(names, meas)), 4e-6, dict(zip(names, simu)), (4e-6, 4e-6))
        image = np.zeros((256, 256, 3), np.uint8)
        rest = Restorations(image, image, image, 30.0, 1e-3, (4e-6, 4e-6))
        for _ in range(repeat):
            floors.append(timed(lambda: build(cmp, rest, {}, [], "floor")))
    best = min(range(repeat), key=totals.__getitem__)
    return {"capture_shape": [256, 256], "crop_px": 128, "simulation_shape": list(sim.shape),
            "repeat": repeat, "best_s": {"report_psf": totals[best], "figures_only": min(floors)},
            "median_s": {"report_psf": statistics.median(totals), "figures_only": statistics.median(floors)},
            "stages_of_best_s": stages[best], "runs_s": {"report_psf": totals, "figures_only": floors},
            "ratio_to_figures_only": {"best": totals[best] / min(floors),
                                      "median": statistics.median(totals) / statistics.median(floors)}}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=5)
    parser.add_argument("--edge-size", type=int, default=4096)
    parser.add_argument("--report-only", action="store_true",
                        help="Time report generation only; write results/capture_report.json.")
    args = parser.parse_args()
    if args.report_only:
        out = ROOT / "benchmarks" / "results" / "capture_report.json"
        result = {"command": " ".join([Path(sys.executable).name, *sys.argv]),
                  "report_generation": report_generation(args.repeat),
                  "machine": {"python": platform.python_version(), "cpus": os.cpu_count(),
                              "load_average_1min": os.getloadavg()[0], "platform": platform.platform()}}
        out.write_text(json.dumps(result, indent=2) + "\n")
        print(json.dumps(result["report_generation"]["best_s"], indent=2))
        return

    labflow_linear(), rawpy_linear("LINEAR"), rawpy_linear("AHD")  # warm-up: page cache, imports
    runs: dict[str, list[float]] = {"labflow": [], "rawpy_linear": [], "rawpy_ahd": []}
    for _ in range(args.repeat):
        runs["labflow"].append(timed(labflow_linear))
        runs["rawpy_linear"].append(timed(lambda: rawpy_linear("LINEAR")))
        runs["rawpy_ahd"].append(timed(lambda: rawpy_linear("AHD")))
    med = {k: statistics.median(v) for k, v in runs.items()}
    best = {k: min(v) for k, v in runs.items()}

    image = edge_image(args.edge_size)
    edge_runs: dict[str, list[float]] = {"edge_sfr": [], "baseline": []}
    for _ in range(max(1, args.repeat // 2)):
        edge_runs["edge_sfr"].append(timed(lambda: edge_sfr(image)))
        edge_runs["baseline"].append(timed(lambda: edge_baseline(image)))
    sfr = edge_sfr(image).channels["L"].curve
    emed = {k: statistics.median(v) for k, v in edge_runs.items()}
    ebest = {k: min(v) for k, v in edge_runs.items()}

    result = {
        "command": " ".join([Path(sys.executable).name, *sys.argv]),
        "raw_to_linear_rgb": {
            "file": DNG.name, "shape": list(read_raw(DNG).size), "repeat": args.repeat,
            "best_s": best, "median_s": med, "runs_s": runs,
            "ratio_to_rawpy_linear_demosaic": {"best": best["labflow"] / best["rawpy_linear"],
                                               "median": med["labflow"] / med["rawpy_linear"]},
            "ratio_to_rawpy_default_ahd": {"best": best["labflow"] / best["rawpy_ahd"],
                                           "median": med["labflow"] / med["rawpy_ahd"]},
            "target_ratio": 0.6},
        "slanted_edge_sfr": {
            "shape": [args.edge_size, args.edge_size, 3], "channels": 4, "best_s": ebest,
            "median_s": emed, "runs_s": edge_runs,
            "ratio_to_baseline": {"best": ebest["edge_sfr"] / ebest["baseline"],
                                  "median": emed["edge_sfr"] / emed["baseline"]},
            "mtf50_cy_per_px_L": sfr.mtf50_cy_per_px,
            "mtf50_expected_cy_per_px": float(np.sqrt(np.log(2) / 2) / (np.pi * 1.2))},
        "report_generation": report_generation(args.repeat),
        "machine": {"python": platform.python_version(), "numpy": np.__version__,
                    "cpus": os.cpu_count(), "load_average_1min": os.getloadavg()[0],
                    "platform": platform.platform()},
    }
    out = ROOT / "benchmarks" / "results" / "capture.json"
    out.write_text(json.dumps(result, indent=2) + "\n")
    raw_result = result["raw_to_linear_rgb"]
    print(json.dumps({"raw_best_s": best, "ratio_linear": raw_result["ratio_to_rawpy_linear_demosaic"],
                      "ratio_ahd": raw_result["ratio_to_rawpy_default_ahd"], "edge_best_s": ebest},
                     indent=2))


if __name__ == "__main__":
    main()
