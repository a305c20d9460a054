"""The small recipes alone and beside two CPU-bound processes: labflow's threads against torch's default.

Run from the project root:  python benchmarks/bench_load.py [--repeats 1] [--recipes NAME ...]
Writes benchmarks/results/load.json.

Each case is a whole ``labflow run recipes/<name>.toml`` in a new store, timed wall-clock, under
two thread settings:

- ``labflow``: what :mod:`labflow.threads` chooses (one thread per CPU this process may use,
  ``OMP_WAIT_POLICY=PASSIVE``);
- ``default``: the same count with OpenMP's default waits (``OMP_WAIT_POLICY`` empty, which labflow
  keeps): a waiting thread spins a while, then sleeps -- torch's own behaviour where the count is
  the same, as on a machine whose CPUs are all this process's;
- ``spinning``: ``OMP_WAIT_POLICY=ACTIVE``, waits that only spin;

each alone and beside two CPU-bound processes (a busy loop each) on the same CPUs. The figure of
merit is ``loaded / alone`` per recipe and setting (target: <= 2 with labflow's setting). Cases run
in an order that alternates between repeats, so slow drifts of a shared machine cancel in the
ratios; ``load_average`` notes what else the machine ran.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import shutil
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "benchmarks" / "results" / "load.json"
RECIPES = ("hologram_table_s2_small", "hologram_table_s3_small", "imaging_lens_small")
SETTINGS = {"labflow": {}, "default": {"OMP_WAIT_POLICY": ""}, "spinning": {"OMP_WAIT_POLICY": "ACTIVE"}}
BUSY = "while True: pass"


def run_once(recipe: str, setting: str, loaded: bool) -> float:
    """Wall-clock seconds of one ``labflow run`` of ``recipe`` in a new store (made before timing)."""
    env = {k: v for k, v in os.environ.items()
           if k not in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS", "OMP_WAIT_POLICY")}
    env |= SETTINGS[setting]
    hogs = [subprocess.Popen([sys.executable, "-c", BUSY]) for _ in range(2 if loaded else 0)]
    folder = Path(tempfile.mkdtemp(prefix="bench-load-"))
    try:
        time.sleep(0.5 if loaded else 0)  # the busy loops running before the recipe starts
        labflow = [sys.executable, "-c", "from labflow.console import main; main()"]
        subprocess.run(labflow + ["init", "--store", str(folder / "labstore")], env=env, check=True,
                       capture_output=True)
        t0 = time.perf_counter()
        subprocess.run(labflow + ["run", str(ROOT / "recipes" / f"{recipe}.toml"), "--store",
                                  str(folder / "labstore")],
                       env=env, check=True, capture_output=True, cwd=ROOT)
        return time.perf_counter() - t0
    finally:
        for hog in hogs:
            hog.kill()
            hog.wait()
        shutil.rmtree(folder, ignore_errors=True)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=1)
    parser.add_argument("--recipes", nargs="+", default=list(RECIPES))
    parser.add_argument("--settings", nargs="+", default=list(SETTINGS), choices=list(SETTINGS))
    args = parser.parse_args()
    signal.signal(signal.SIGTERM, lambda signum, frame: sys.exit(1))  # the busy loops end with it
    cases = [(r, s, loaded) for r in args.recipes for s in args.settings for loaded in (False, True)]
    times: dict[str, list[float]] = {}
    load_average = []
    for repeat in range(args.repeats):
        for recipe, setting, loaded in cases if repeat % 2 == 0 else cases[::-1]:
            load_average.append(os.getloadavg()[0])
            seconds = run_once(recipe, setting, loaded)
            key = f"{recipe}:{setting}:{'loaded' if loaded else 'alone'}"
            times.setdefault(key, []).append(seconds)
            print(f"{key}: {seconds:.1f} s", flush=True)
    rows = []
    for recipe in args.recipes:
        for setting in args.settings:
            alone = statistics.median(times[f"{recipe}:{setting}:alone"])
            loaded = statistics.median(times[f"{recipe}:{setting}:loaded"])
            rows.append({"recipe": recipe, "setting": setting, "alone_s": round(alone, 2),
                         "loaded_s": round(loaded, 2), "ratio": round(loaded / alone, 2)})
    from labflow.threads import usable_cpus

    result = {"machine": {"processor": platform.processor() or platform.machine(), "cpus": os.cpu_count(),
                          "usable_cpus": usable_cpus(), "python": platform.python_version()},
              "command": "python benchmarks/bench_load.py " + " ".join(sys.argv[1:]),
              "busy_processes": 2, "repeats": args.repeats,
              "load_average_1min": {"min": min(load_average), "max": max(load_average)},
              "rows": rows, "times_s": times}
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    RESULTS.write_text(json.dumps(result, indent=2) + "\n")
    for row in rows:
        print(f"{row['recipe']:<26} {row['setting']:<9} alone {row['alone_s']:6.1f} s  "
              f"loaded {row['loaded_s']:6.1f} s  x{row['ratio']:.2f}")


if __name__ == "__main__":
    main()
