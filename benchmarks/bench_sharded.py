"""Sharded design iterations over P ranks: per-rank peak memory and time per forward + backward.

Run ``python benchmarks/bench_sharded.py [--size 8192] [--ranks 1 2 4] [--kinds hologram imaging]``;
writes ``benchmarks/results/sharded_<device>.json`` (``--device cuda``: one rank per GPU over NCCL,
``benchmarks/bench_sharded_gpu.sh``). ``--plan-only`` adds the planner's figures to an existing file.

One iteration, on every rank over its row slab (:mod:`labflow.distributed`): design heights on a 2 µm
grid → neural litho model (Table S1 shape, F = 16, N = 2, r = 8, factor 2: 16 simulation pixels per
design pixel, 125 nm simulation pitch) with a halo of design rows from the neighbours, tiles
checkpointed → OrmoComp transmission at 633 nm → then, for ``hologram``, Fraunhofer to a far-field
plane and the mean squared error of the intensity against a target; for ``imaging``, BL-ASM (2×
padded) to the focal plane at 600, 650 and 700 nm, the power integrated over a 15 × 15 px sensor window;
the loss summed over ranks; the backward pass to the heights. Each configuration runs in its own
spawned ranks; each rank measures its peak resident memory during the iterations
(:class:`labflow.memory.PeakMemory`: the kernel's high-water mark, reset at the start) and the
wall time of each iteration between barriers; the first iteration warms up and is not timed.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DESIGN_PITCH, RATIO, LAM, Z = 2e-6, 16, 633e-9, 0.1
IMAGING_LAMS, FOCAL, SENSOR_PX, SENSOR_PITCH = (600e-9, 650e-9, 700e-9), 5e-3, 15, 5e-6
PAPER_GRID = (128_640, 85_760)


def iteration_rank(rank: int, world: int, kind: str, n: int, steps: int, device_name: str,
                   channels: int = 3) -> dict:
    """One rank: ``steps`` forward + backward iterations on an ``n`` x ``n`` simulation grid."""
    import torch
    import torch.distributed as dist

    from labflow.design.imaging import sensor_matrix
    from labflow.distributed.exchange import sum_replicated
    from labflow.distributed.layout import SlabLayout
    from labflow.distributed.litho import output_layout, predict_slab
    from labflow.distributed.propagation import angular_spectrum, fraunhofer, sensor_integrate
    from labflow.litho.neural import NeuralLitho
    from labflow.memory import PeakMemory
    from labflow.optics.grid import Grid
    from labflow.optics.materials import ORMOCOMP
    from labflow.optics.thin_element import transmission

    device = torch.device(device_name)
    sync = torch.cuda.synchronize if device.type == "cuda" else (lambda: None)
    torch.manual_seed(0)  # the same model on every rank
    model = NeuralLitho(f0=16, fi=16, n_blocks=2, r=8, factor=2).to(device)
    for p in model.parameters():
        p.requires_grad_(False)
    design = SlabLayout.balanced(Grid.centered((n // RATIO, n // RATIO), DESIGN_PITCH), world, rank)
    sim = output_layout(model, design, Grid.centered((n, n), DESIGN_PITCH / RATIO))
    g = torch.Generator(device="cpu").manual_seed(1 + rank)
    heights = (torch.rand(design.local_shape, generator=g) * 1.2e-6).to(device).requires_grad_(True)
    target = torch.rand(sim.local_shape, generator=g).to(device)
    s_y = sensor_matrix(sim.grid.y, sim.grid.pitch[0], SENSOR_PITCH, SENSOR_PX).to(device)
    s_x = sensor_matrix(sim.grid.x, sim.grid.pitch[1], SENSOR_PITCH, SENSOR_PX).to(device)

    def step() -> float:
        relief = predict_slab(model, heights, design, tile=128)
        if kind == "hologram":
            u, _ = fraunhofer(transmission(relief, LAM, ORMOCOMP), sim, LAM, Z)
            intensity = u.real ** 2 + u.imag ** 2
            part = ((intensity / intensity.detach().mean() - target) ** 2).sum() / (n * n)
        else:
            part = relief.new_zeros(())
            for lam in IMAGING_LAMS[:channels]:
                u = angular_spectrum(transmission(relief, lam, ORMOCOMP), sim, lam, FOCAL, check=False)
                psf = sensor_integrate(u.real ** 2 + u.imag ** 2, sim, s_y, s_x)
                part = part + (psf / (n * n)).square().sum() / world
        loss = sum_replicated(part, sim)
        loss.backward()
        heights.grad = None
        return float(loss.detach())

    times = []
    if device.type == "cuda":
        torch.cuda.reset_peak_memory_stats()
    with PeakMemory() as peak:
        for k in range(steps + 1):
            if world > 1:
                dist.barrier()
            sync()
            t0 = time.perf_counter()
            step()
            sync()
            if world > 1:
                dist.barrier()
            if k:
                times.append(time.perf_counter() - t0)
    samples = sim.local_shape[0] * sim.local_shape[1]
    out = {"rank": rank, "samples": samples, "rss_start_bytes": peak.start_bytes,
           "rss_peak_bytes": peak.peak_bytes, "peak_scope": peak.scope,
           "times_s": [round(t, 4) for t in times]}
    if peak.start_bytes is not None:
        out["growth_bytes"] = peak.peak_bytes - peak.start_bytes
        out["growth_bytes_per_sample"] = round(out["growth_bytes"] / samples, 2)
    if device.type == "cuda":
        out["cuda_peak_bytes"] = torch.cuda.max_memory_allocated()
        out["cuda_bytes_per_sample"] = round(out["cuda_peak_bytes"] / samples, 2)
    return out


def run_config(kind: str, n: int, world: int, steps: int, device: str, channels: int = 3) -> dict:
    """Spawn ``world`` ranks for one configuration; their results and the summary."""
    from labflow.distributed.launch import run_ranks

    threads = max(1, (os.cpu_count() or 1) // world) if device == "cpu" else 1
    t0 = time.perf_counter()
    ranks = run_ranks(iteration_rank, world, kind, n, steps, device, channels, timeout_s=1800,
                      threads=threads, backend="nccl" if device == "cuda" else "gloo")
    per_step = [max(r["times_s"][k] for r in ranks) for k in range(steps)]
    summary = {"kind": kind, "grid": [n, n], "samples": n * n, "ranks": world, "threads_per_rank": threads,
               "channels": channels if kind == "imaging" else None,
               "time_per_iteration_s": round(statistics.median(per_step), 3),
               "peak_rss_per_rank_bytes_max": max(r["rss_peak_bytes"] for r in ranks),
               "wall_s_including_start": round(time.perf_counter() - t0, 1), "per_rank": ranks}
    if all("growth_bytes" in r for r in ranks):
        summary["growth_per_rank_bytes_max"] = max(r["growth_bytes"] for r in ranks)
        summary["growth_bytes_per_sample_of_slab"] = round(
            max(r["growth_bytes"] / r["samples"] for r in ranks), 2)
    if device == "cuda":
        summary["cuda_peak_per_rank_bytes_max"] = max(r["cuda_peak_bytes"] for r in ranks)
    return summary


def load() -> list[float]:
    """``uptime``'s 1, 5 and 15 minute load averages."""
    return [round(v, 2) for v in os.getloadavg()]


def fit_models(files: list[Path]) -> dict:
    """Least-squares fits of the ranks' peak memory: the constants of :mod:`labflow.distributed.plan`.

    Hologram: ``growth = a + b * samples_of_slab`` over ranks and sizes; imaging: ``growth = a + (b + c C) *
    samples`` over sizes and channel counts. The fixed part adds the largest resident size at the start.
    """
    import numpy as np

    rows = [r for f in files if f.exists() for r in json.loads(f.read_text())["results"] if "failed" not in r]
    out = {}
    for kind in ("hologram", "imaging"):
        ranks = [(q, r.get("channels") or 0) for r in rows if r["kind"] == kind for q in r["per_rank"]]
        if len({(q["samples"], c) for q, c in ranks}) < (2 if kind == "hologram" else 3):
            continue
        a = np.array([[1.0, q["samples"]] + ([c * q["samples"]] if kind == "imaging" else [])
                      for q, c in ranks])
        y = np.array([q["growth_bytes"] for q, _ in ranks], dtype=float)
        coef, *_ = np.linalg.lstsq(a, y, rcond=None)
        start = max(q["rss_start_bytes"] for q, _ in ranks)
        out[kind] = {"fixed_bytes": round(start + coef[0]), "per_sample": round(float(coef[1]), 1),
                     "per_channel": round(float(coef[2]), 1) if kind == "imaging" else 0.0,
                     "points": len(ranks), "largest_residual_bytes": round(float(np.abs(a @ coef - y).max()))}
    return out


def plan_section() -> dict:
    """The planner's figures for the paper's grid (128,640 x 85,760) on 80 GB devices, with the formula."""
    from labflow.distributed.plan import plan

    out = {}
    for kind in ("hologram", "imaging"):
        p = plan(kind, PAPER_GRID, 80e9, channels=3)
        out[kind] = {"grid": list(PAPER_GRID), "device_memory_bytes": 80e9, "formula": p.formula,
                     "bytes_per_rank": {str(k): v for k, v in p.bytes_per_rank.items()},
                     "smallest_ranks": p.smallest_ranks}
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--size", type=int, default=8192)
    parser.add_argument("--ranks", type=int, nargs="+", default=[1, 2, 4])
    parser.add_argument("--kinds", nargs="+", default=["hologram"], choices=["hologram", "imaging"])
    parser.add_argument("--steps", type=int, default=2)
    parser.add_argument("--channels", type=int, default=3, choices=[1, 2, 3], help="Wavelengths of imaging.")
    parser.add_argument("--device", default="cpu", choices=["cpu", "cuda"])
    parser.add_argument("--output", type=Path, default=None)
    parser.add_argument("--plan-only", action="store_true",
                        help="Add the memory model's fit and the planner's figures to the file.")
    args = parser.parse_args()
    out = args.output or ROOT / "benchmarks" / "results" / f"sharded_{args.device}.json"
    if args.plan_only:
        data = json.loads(out.read_text())
        data["memory_model_fit"] = fit_models([out, out.with_name("sharded_imaging_cpu.json")])
        data["planner"] = plan_section()
        out.write_text(json.dumps(data, indent=1) + "\n")
        print(json.dumps({k: data[k] for k in ("memory_model_fit", "planner")}, indent=1))
        return
    data = json.loads(out.read_text()) if out.exists() else {"results": []}
    uptime = subprocess.run(["uptime"], capture_output=True, text=True).stdout.strip()
    command = "python " + " ".join(["benchmarks/bench_sharded.py", *sys.argv[1:]])
    data["commands"] = sorted(set(data.get("commands", [])) | {command})  # every run merged into the file
    data.update({"benchmark": "sharded design iteration (forward + backward), labflow.distributed",
                 "command": command,
                 "machine": {"platform": platform.platform(), "cpus": os.cpu_count(),
                             "uptime_at_start": uptime}})
    for kind in args.kinds:
        for world in args.ranks:
            before = load()
            try:
                entry = run_config(kind, args.size, world, args.steps, args.device, args.channels)
            except Exception as exc:  # a configuration that does not fit is a result too
                entry = {"kind": kind, "grid": [args.size] * 2, "ranks": world, "failed": str(exc),
                         "channels": args.channels if kind == "imaging" else None}
            entry["load_average_before_after"] = [before, load()]
            key = (kind, entry["grid"], world, entry["channels"])
            data["results"] = [r for r in data["results"]
                               if (r["kind"], r["grid"], r["ranks"], r.get("channels")) != key] + [entry]
            print(json.dumps({k: v for k, v in entry.items() if k != "per_rank"}), flush=True)
    for r in data["results"]:  # each configuration against one process on the same problem
        problem = (r["kind"], r["grid"], r.get("channels"))
        one = next((o for o in data["results"] if "failed" not in o and o["ranks"] == 1 and
                    (o["kind"], o["grid"], o.get("channels")) == problem), None)
        if one and "failed" not in r:
            r["ratio_to_one_process"] = {
                "time": round(r["time_per_iteration_s"] / one["time_per_iteration_s"], 3),
                "peak_rss_per_rank": round(r["peak_rss_per_rank_bytes_max"]
                                           / one["peak_rss_per_rank_bytes_max"], 3)}
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(data, indent=1) + "\n")


if __name__ == "__main__":
    main()
