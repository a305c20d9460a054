"""Broadband imaging design: time and peak memory of one Adam step at growing simulation grids.

Run ``python benchmarks/bench_imaging.py [--sizes 512 1024 2048] [--steps 3]``; writes
``benchmarks/results/imaging_<device>.json``; timings are medians of alternated runs.

One design step is the forward and backward pass of :class:`labflow.design.imaging.ImagingForward`'s
B.3 loss (2 µm design grid, 1024 writer levels, a neural litho model of the Table S1 shape with
F = 16, N = 2, r = 4 from 1 µm to the 250 nm simulation pitch, fused silica, three channels 450, 550,
650 nm, BL-ASM to f = 10 mm, an 11 px sensor window of 5.36 µm) and one Adam step. The baseline, in
the same process on the same grid, is the forward and backward pass of the optics alone (the
transmission of a height map at the simulation pitch inside the aperture, BL-ASM at the three
wavelengths, |U|² on the sensor window's rows and columns): the ratio says what the levels, the
litho model, the sensor integration and the loss add. Each size runs in its own subprocess, so its
peak memory (``ru_maxrss`` on CPU, ``torch.cuda.max_memory_allocated`` on CUDA) is its own.
"""

from __future__ import annotations

import argparse
import json
import platform
import resource
import statistics
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
LAMBDAS, F, SIM, DESIGN = (450e-9, 550e-9, 650e-9), 10e-3, 250e-9, 2e-6


def run_size(n: int, steps: int, threads: int) -> dict:
    import torch

    if threads:
        torch.set_num_threads(threads)

    sys.path.insert(0, str(ROOT))
    from labflow.design.forward import LithoStage, linear_levels
    from labflow.design.imaging import ImagingForward, Lens, Spectrum, target_psf
    from labflow.litho.neural import NeuralLitho
    from labflow.optics import get_material
    from labflow.optics.propagation import angular_spectrum
    from labflow.optics.thin_element import transmission

    device = torch.device("cuda" if torch.cuda.is_available() else "cpu")
    torch.manual_seed(0)
    silica = get_material("fused silica")
    stage = LithoStage(NeuralLitho(f0=16, fi=16, n_blocks=2, r=4).to(device), 1e-6, SIM, "neural")
    for p in stage.model.parameters():
        p.requires_grad_(False)
    h2pi = 650e-9 / (float(silica.n(650e-9)) - 1)
    fw = ImagingForward(stage, DESIGN, silica, Spectrum.band(LAMBDAS), Lens(F, n * SIM), 5.36e-6, 11,
                        levels=linear_levels(1024, h2pi / 1023), tile=256)
    target = target_psf(3, 11).to(device)
    u = (fw.fresnel_heights(550e-9).to(device) / h2pi).requires_grad_()
    adam = torch.optim.Adam([u], lr=0.03)
    relief = (torch.rand(fw.grid.shape, device=device) * h2pi).requires_grad_()
    mask = fw.mask.to(device)

    def sync() -> None:
        if device.type == "cuda":
            torch.cuda.synchronize()

    def design_step() -> None:
        adam.zero_grad()
        fw.loss(u * h2pi, target).total.backward()
        adam.step()

    a, b = fw._rows  # the simulation rows and columns the sensor window covers, as the design crops

    def optics_only() -> None:
        relief.grad = None
        fields = (angular_spectrum(transmission(relief, lam, silica).masked_fill(~mask, 0), fw.grid, lam, F,
                                   check=False) for lam in LAMBDAS)
        total = sum((u[a:b, a:b].abs() ** 2).sum() for u in fields)
        total.backward()

    design_step(), optics_only()  # warm-up: transfer functions cached, kernels loaded
    times: dict[str, list[float]] = {"design": [], "optics": []}
    for _ in range(steps):
        for name, fn in (("design", design_step), ("optics", optics_only)):
            sync()
            t0 = time.perf_counter()
            fn()
            sync()
            times[name].append(time.perf_counter() - t0)
    design, optics = statistics.median(times["design"]), statistics.median(times["optics"])
    peak = (torch.cuda.max_memory_allocated() if device.type == "cuda"
            else resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024)
    return {"simulation_px": n, "design_px": fw.design_shape[0], "aperture_m": n * SIM,
            "step_s": design, "optics_only_s": optics, "ratio_to_optics": design / optics,
            "steps_per_s": 1 / design, "peak_memory_bytes": int(peak),
            "bytes_per_simulation_px": peak / n**2, "device": str(device),
            "torch_threads": torch.get_num_threads(),
            "device_name": torch.cuda.get_device_name() if device.type == "cuda" else platform.processor()}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[512, 1024, 2048])
    parser.add_argument("--steps", type=int, default=3)
    parser.add_argument("--threads", type=int, default=1,
                        help="torch CPU threads (0: torch's default); on a shared, loaded 2-core machine one "
                             "thread ran a 256² step in 0.2 s against 4.3 s with two")
    parser.add_argument("--one", type=int, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.one:
        print(json.dumps(run_size(args.one, args.steps, args.threads)))
        return
    rows = []
    for n in args.sizes:
        out = subprocess.run([sys.executable, __file__, "--one", str(n), "--steps", str(args.steps),
                              "--threads", str(args.threads)],
                             capture_output=True, text=True, check=True)
        rows.append(json.loads(out.stdout.strip().splitlines()[-1]))
        print(json.dumps(rows[-1]))
    device = "cuda" if rows and rows[0]["device"].startswith("cuda") else "cpu"
    result = {"benchmark": "imaging design step", "command": "python benchmarks/bench_imaging.py "
              + " ".join(sys.argv[1:]), "python": platform.python_version(), "results": rows}
    path = ROOT / "benchmarks" / "results" / f"imaging_{device}.json"
    path.write_text(json.dumps(result, indent=2) + "\n")
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
