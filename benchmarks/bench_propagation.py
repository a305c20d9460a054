"""Time labflow's band-limited ASM against a bare padded FFT round trip and against torchoptics.

Run ``python benchmarks/bench_propagation.py [--quick]``; writes ``benchmarks/results/propagation_cpu.json``.
Each case runs in its own subprocess so that its peak resident memory (``ru_maxrss``) is its own.

Cases (complex64 fields, 2x zero padding per axis unless said otherwise):

* ``bare``: ``ifft2(fft2(u, s=2N))[..., :N, :N]`` on a ``(W, N, N)`` field, the floor any padded
  transfer-function propagator pays;
* ``labflow_fwd`` / ``labflow_fwd_bwd``: ``angular_spectrum`` on the same ``(W, N, N)`` field (one
  field per wavelength, as behind a dispersive DOE), transfer functions cached (warm) and built (cold);
* ``labflow_fwd_shared``: one ``(N, N)`` field at W wavelengths (a single forward FFT);
* ``torchoptics_*``: ``Field.propagate_to_z(..., propagation_method="ASM")`` per wavelength, with its
  default padding (2N per side: 5x per axis) and with padding matched to 2x (N/2 per side).

The per-case subprocesses give peak memory, but their times are minutes apart on a shared machine.
The time ratio to the bare round trip is therefore also measured *interleaved*: one process alternates
bare and labflow calls chunk by chunk (the order flipping each time) and reports the median of the
per-chunk ratios. ``--interleaved-only`` reruns just that part and keeps the stored case results;
``--headroom ROUNDS`` reruns only the 2048^2 one-wavelength ratio with 1 and 2 torch threads.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "benchmarks" / "results" / "propagation_cpu.json"
PITCH, Z = 1e-6, 1e-3


def wavelengths(count: int):
    import torch

    if count == 1:
        return torch.tensor([550e-9], dtype=torch.float64)
    return torch.linspace(450e-9, 650e-9, count, dtype=torch.float64)


def timed(fn, repeats: int) -> float:
    best = float("inf")
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - start)
    return best


def run_case(kind: str, n: int, count: int, repeats: int, chunk: int) -> dict:
    """Run one case in this process and return its timings (seconds) and peak RSS (bytes)."""
    import torch

    sys.path.insert(0, str(ROOT))
    from labflow.optics import TRANSFER_CACHE, Grid, angular_spectrum

    rss_start = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
    grid = Grid.centered((n, n), PITCH)
    lam = wavelengths(count)
    generator = torch.Generator().manual_seed(0)
    shape = (n, n) if kind == "labflow_fwd_shared" else (count, n, n)
    TRANSFER_CACHE.max_bytes = 12 << 30  # hold every quadrant (4096^2 x 31: 4.2 GB per distance)
    result: dict = {"kind": kind, "n": n, "wavelengths": count, "padded": 2 * n, "repeats": repeats}
    chunks = [slice(i, min(i + chunk, count)) for i in range(0, count, chunk)]
    result["wavelength_chunks"] = len(chunks)
    with torch.no_grad():
        field = torch.randn(*shape, dtype=torch.complex64, generator=generator)
        if kind == "bare":
            def step():
                for s in chunks:
                    torch.fft.ifft2(torch.fft.fft2(field[s], s=(2 * n, 2 * n)))[..., :n, :n].contiguous()
        elif kind.startswith("labflow"):
            backward = kind == "labflow_fwd_bwd"

            def step():
                for s in chunks:
                    part = field if kind == "labflow_fwd_shared" else field[s]
                    out = angular_spectrum(part, grid, lam[s], Z, check=False)
                    if backward:
                        angular_spectrum(out, grid, lam[s], -Z, check=False)
            TRANSFER_CACHE.clear()
            result["cold_s"] = timed(step, 1)
        elif kind.startswith("torchoptics"):
            import torchoptics
            from torchoptics import Field

            # its default is float64/complex128; compare complex64
            torchoptics.set_default_dtype(torch.float32)
            pad = None if kind == "torchoptics_default_pad" else (n // 2, n // 2)
            result["padded"] = 5 * n if pad is None else 2 * n

            def step():
                for k in range(count):
                    data = field[k]
                    Field(data, wavelength=float(lam[k]), spacing=(PITCH, PITCH)).propagate_to_z(
                        Z, propagation_method="ASM", asm_pad=pad
                    )
        else:
            raise ValueError(kind)
        if "cold_s" not in result:
            result["cold_s"] = timed(step, 1)  # FFT plans and first touch of memory, as labflow's cold call
        result["time_s"] = timed(step, repeats)
    result["peak_rss_bytes"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
    result["rss_at_start_bytes"] = rss_start
    result["torch_threads"] = torch.get_num_threads()
    return result


def run_interleaved(n: int, count: int, chunk: int, rounds: int, backward: bool, threads: int = 0) -> dict:
    """Alternate bare, bare-plus-one-multiply and labflow calls per wavelength chunk; median time ratios.

    ``threads`` > 0 sets torch's thread count first. ``multiply`` is the round trip with the spectrum
    multiplied in place by a full precomputed transfer function: the floor of any transfer-function
    propagator, so ``labflow / multiply`` is what the quadrant flips and the bookkeeping cost.
    """
    import statistics

    import torch

    sys.path.insert(0, str(ROOT))
    from labflow.optics import TRANSFER_CACHE, Grid, angular_spectrum

    if threads:
        torch.set_num_threads(threads)
    load_start = os.getloadavg()
    TRANSFER_CACHE.max_bytes = 12 << 30
    grid, lam = Grid.centered((n, n), PITCH), wavelengths(count)
    field = torch.randn(count, n, n, dtype=torch.complex64, generator=torch.Generator().manual_seed(0))
    chunks = [slice(i, min(i + chunk, count)) for i in range(0, count, chunk)]
    passes = 2 if backward else 1

    def bare(s: slice) -> None:
        for _ in range(passes):
            torch.fft.ifft2(torch.fft.fft2(field[s], s=(2 * n, 2 * n)))[..., :n, :n].contiguous()

    transfer = torch.randn(2 * n, 2 * n, dtype=torch.complex64, generator=torch.Generator().manual_seed(1))

    def multiply(s: slice) -> None:
        for _ in range(passes):
            spectrum = torch.fft.fft2(field[s], s=(2 * n, 2 * n))
            spectrum.mul_(transfer)
            torch.fft.ifft2(spectrum)[..., :n, :n].contiguous()

    def labflow(s: slice) -> None:
        out = angular_spectrum(field[s], grid, lam[s], Z, check=False)
        if backward:
            angular_spectrum(out, grid, lam[s], -Z, check=False)

    calls = {"bare": bare, "multiply": multiply, "labflow": labflow}
    ratios, over_multiply = [], []
    with torch.no_grad():
        for s in chunks:  # warm-up: FFT plans, first touch, transfer functions
            for call in calls.values():
                call(s)
        for r in range(rounds):
            for k, s in enumerate(chunks):
                times = {}
                order = list(calls)[(r + k) % 3:] + list(calls)[:(r + k) % 3]  # each goes first in turn
                for name in order:
                    start = time.perf_counter()
                    calls[name](s)
                    times[name] = time.perf_counter() - start
                ratios.append(times["labflow"] / times["bare"])
                over_multiply.append(times["labflow"] / times["multiply"])
    return {"kind": "labflow_fwd_bwd" if backward else "labflow_fwd", "n": n, "wavelengths": count,
            "wavelength_chunks": len(chunks), "rounds": rounds, "pairs": len(ratios),
            "torch_threads": torch.get_num_threads(),
            "median_ratio_to_bare_per_pass": round(statistics.median(ratios), 3),
            "ratio_range": [round(min(ratios), 3), round(max(ratios), 3)],
            "median_ratio_to_bare_plus_multiply": round(statistics.median(over_multiply), 3),
            "load_average_1min": [round(load_start[0], 2), round(os.getloadavg()[0], 2)]}


def headroom(rounds: int, timeout: float) -> list[dict]:
    """BL-ASM at 2048^2, one wavelength, against the bare round trip, with 1 and 2 torch threads."""
    rows = []
    for threads in (1, 2):
        command = [sys.executable, __file__, "--interleave", "2048", "1", "1", str(rounds), "0", str(threads)]
        done = subprocess.run(command, capture_output=True, text=True, timeout=timeout, check=False)
        row = (json.loads(done.stdout.strip().splitlines()[-1]) if done.returncode == 0 else
               {"torch_threads": threads, "skipped": done.stderr.strip()[-300:]})
        rows.append(row)
        print(json.dumps(row), flush=True)
    return rows


def interleaved(quick: bool, timeout: float) -> list[dict]:
    """The interleaved time ratios for every size, each in its own subprocess."""
    rows = []
    for n in (2048, 4096):
        for count in (1, 31):
            if quick and n == 4096 and count == 31:
                continue
            chunk, rounds = (4, 2) if n == 4096 and count == 31 else (count, 9 if count == 1 else 3)
            for backward in (False, True):
                command = [sys.executable, __file__, "--interleave", str(n), str(count), str(chunk),
                           str(rounds), str(int(backward))]
                done = subprocess.run(command, capture_output=True, text=True, timeout=timeout, check=False)
                row = (json.loads(done.stdout.strip().splitlines()[-1]) if done.returncode == 0 else
                       {"n": n, "wavelengths": count, "backward": backward,
                        "skipped": done.stderr.strip()[-300:]})
                rows.append(row)
                print(json.dumps(row), flush=True)
    return rows


def spawn(kind: str, n: int, count: int, repeats: int, chunk: int, timeout: float) -> dict:
    command = [sys.executable, __file__, "--case", kind, str(n), str(count), str(repeats), str(chunk)]
    try:
        done = subprocess.run(command, capture_output=True, text=True, timeout=timeout, check=False)
    except subprocess.TimeoutExpired:
        return {"kind": kind, "n": n, "wavelengths": count, "skipped": f"exceeded {timeout:.0f} s"}
    if done.returncode != 0:
        return {"kind": kind, "n": n, "wavelengths": count,
                "skipped": f"failed: {done.stderr.strip()[-300:]}"}
    return json.loads(done.stdout.strip().splitlines()[-1])


def plan(quick: bool) -> list[tuple[str, int, int, int, int, str | None]]:
    """(kind, n, wavelengths, chunk, repeats, reason to skip or None).

    torchoptics propagates one wavelength per call, so its 31-wavelength time is 31 times its
    1-wavelength time; it is timed at 31 wavelengths only where that takes minutes, not hours.
    """
    repeats = 1 if quick else 3
    cases = []
    for n in (2048, 4096):
        for count in (1, 31):
            big = n == 4096 and count == 31
            chunk = 4 if big else count
            skip = "quick mode: ~16.6 GB padded, runs only chunked in full mode" if big and quick else None
            for kind in ("bare", "labflow_fwd", "labflow_fwd_bwd", "labflow_fwd_shared"):
                cases.append((kind, n, count, chunk, 2 if big else repeats, skip))
            linear = "one wavelength per call: 31x its 1-wavelength time" if count > 1 else None
            cases.append(("torchoptics_matched_pad", n, count, 1, 1, skip or (linear if n == 4096 else None)))
            cases.append(("torchoptics_default_pad", n, count, 1, 1, skip or linear))
    return cases


def machine() -> dict:
    import torch

    try:
        mem = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (ValueError, OSError):
        mem = None
    try:
        import torchoptics

        torchoptics_version = torchoptics.__version__
    except ImportError:
        torchoptics_version = None
    return {
        "platform": platform.platform(),
        "processor": platform.processor() or platform.machine(),
        "cpu_count": os.cpu_count(),
        "memory_bytes": mem,
        "python": platform.python_version(),
        "torch": torch.__version__,
        "torch_threads": torch.get_num_threads(),
        "torchoptics": torchoptics_version,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="one repeat; skip the 4096^2 x 31 case")
    parser.add_argument("--interleaved-only", action="store_true",
                        help="rerun only the interleaved time ratios; keep the stored per-case results")
    parser.add_argument("--case", nargs=5, help=argparse.SUPPRESS)
    parser.add_argument("--headroom", type=int, metavar="ROUNDS",
                        help="rerun only the 2048^2 one-wavelength ratio with 1 and 2 threads; keep the rest")
    parser.add_argument("--interleave", nargs="+", type=int, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.case:
        kind, n, count, repeats, chunk = args.case
        print(json.dumps(run_case(kind, int(n), int(count), int(repeats), int(chunk))))
        return
    if args.interleave:
        n, count, chunk, rounds, backward, *threads = args.interleave
        print(json.dumps(run_interleaved(n, count, chunk, rounds, bool(backward), *threads)))
        return
    if args.headroom:
        stored = json.loads(RESULTS.read_text())
        stored["headroom"] = headroom(args.headroom, timeout=3600)
        stored["headroom_command"] = f"python benchmarks/bench_propagation.py --headroom {args.headroom}"
        stored["headroom_note"] = (
            "median of interleaved (bare, bare + one multiply, labflow) triples, each first in turn; run on "
            "the shared 2-core machine while other jobs ran (load_average_1min at start and end), so "
            "ratio_range is wide and a quiet machine may differ")
        RESULTS.write_text(json.dumps(stored, indent=2))
        return
    if args.interleaved_only:
        stored = json.loads(RESULTS.read_text())
        stored["interleaved"] = interleaved(args.quick, timeout=3600)
        stored["interleaved_command"] = " ".join(
            ["python", "benchmarks/bench_propagation.py", "--interleaved-only"]
            + (["--quick"] if args.quick else []))
        RESULTS.write_text(json.dumps(stored, indent=2))
        return
    results = []
    for kind, n, count, chunk, repeats, skip in plan(args.quick):
        if kind.startswith("torchoptics") and machine()["torchoptics"] is None:
            skip = "torchoptics is not installed"
        entry = {"kind": kind, "n": n, "wavelengths": count, "skipped": skip} if skip else spawn(
            kind, n, count, repeats, chunk, timeout=1800)
        results.append(entry)
        print(json.dumps(entry), flush=True)
    summary = summarise(results)
    inter = interleaved(args.quick, timeout=3600)
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    RESULTS.write_text(json.dumps({
        "command": " ".join(["python", "benchmarks/bench_propagation.py"]
                            + (["--quick"] if args.quick else [])),
        "machine": machine(),
        "distance_m": Z,
        "pitch_m": PITCH,
        "dtype": "complex64",
        "timing": "time_s: best of `repeats` calls after one warm-up call (cold_s: FFT plans, first touch, "
                  "transfer functions built)",
        "results": results,
        "ratios": summary,
        "interleaved": inter,
    }, indent=2))
    print(json.dumps(summary, indent=2))


def summarise(results: list[dict]) -> list[dict]:
    """Time ratios of each case to the bare round trip of the same size and wavelength count."""
    times = {(r["kind"], r["n"], r["wavelengths"]): r["time_s"] for r in results if "time_s" in r}
    rows = []
    for r in results:
        key = (r["n"], r["wavelengths"])
        if r["kind"] == "bare" or "time_s" not in r or ("bare", *key) not in times:
            continue
        passes = 2 if r["kind"] == "labflow_fwd_bwd" else 1  # fwd+bwd is two round trips
        row = {"kind": r["kind"], "n": r["n"], "wavelengths": r["wavelengths"],
               "ratio_to_bare_per_pass": round(r["time_s"] / (passes * times[("bare", *key)]), 3),
               "peak_rss_gb": round(r["peak_rss_bytes"] / 1e9, 2)}
        for peer in ("torchoptics_matched_pad", "torchoptics_default_pad"):
            if r["kind"] == "labflow_fwd" and (peer, *key) in times:
                row[f"labflow_over_{peer}"] = round(r["time_s"] / times[(peer, *key)], 3)
        rows.append(row)
    return rows


if __name__ == "__main__":
    main()
