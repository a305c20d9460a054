"""One-process designs before and after the sharded path: the same bits, and the time of each.

Run ``OMP_NUM_THREADS=1 python benchmarks/bench_sharded_single.py [--base COMMIT] [--rounds 20]``;
writes ``benchmarks/results/sharded_single_process.json``.

The labflow of ``--base`` (a commit without the sharded designs) is extracted with ``git archive``
into a temporary folder, and one worker process is started per tree (the base's and this one),
each importing only its own labflow. Each worker prepares a store with its labflow (a physical
litho model and a target) and runs ``design.hologram`` and ``design.imaging`` once untimed (the
first run in a process pays for the lazy imports of torch and the recipe, which are the same
code in both trees). Then, for each recipe, each round runs the design through
:func:`~labflow.recipes._runtime.runner.run_recipe` (what ``labflow design ...`` without ``--ranks``
calls) in each worker on a fresh copy of its store, in the order base, head on even rounds and
head, base on odd ones, so that a change of the machine's load falls on both. A run's times are
its ``run`` record's ``wall_time_s`` and the worker's CPU time over :func:`run_recipe` (one torch
thread: the CPU time is the work itself, which other processes on a loaded machine do not stretch
as they stretch the wall time). Every run's heights and loss history are compared byte for byte
(SHA-256) with the base's first run. For each time, the ratio of the medians, head over base, is
reported, and the median of each round's ratio (the two runs of a round share the machine's load).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import shlex
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
WORKER = r"""
import hashlib, json, shutil, sys, tempfile, time
from pathlib import Path
import numpy as np
import labflow
from labflow.litho.registry import build_model
from labflow.recipes._runtime.runner import run_recipe
from labflow.store import Array, Store

work = Path(tempfile.mkdtemp(prefix="labflow-bench-"))
template = Store.create(work / "template")
model = build_model("physical", sigma=1.5e-6, pitch=1e-6, r=2, n_knots=4, x_max=1e-6)
weights = {f"w.{k}": Array(v.detach().numpy().astype(np.float32), "1") for k, v in model.state_dict().items()}
template.put("litho_model", "physical-r2", {"model": "physical", "config": {"model": model.config},
    "input_pitch_m": [1e-6, 1e-6], "output_pitch_m": [0.5e-6, 0.5e-6], "upsample_ratio": 2}, weights)
image = np.zeros((48, 48), np.float32); image[10:38, 20:26] = image[10:16, 20:34] = 1
np.save(work / "target.npy", image)
print(json.dumps({"labflow": labflow.__file__}), flush=True)
for k, line in enumerate(sys.stdin):
    recipe, params = json.loads(line)
    if recipe == "design.hologram":
        params["target"] = str(work / "target.npy")
    store_path = work / f"run{k}"
    shutil.copytree(template.root, store_path)
    cpu = time.process_time()
    result = run_recipe(Store.open(store_path), recipe, params)
    cpu = time.process_time() - cpu
    digests = {r.ref: {a: hashlib.sha256(r.read(a).tobytes()).hexdigest() for a in ("height", "loss")}
               for r in result.outputs if r.kind == "design"}
    shutil.rmtree(store_path)
    print(json.dumps({"wall_time_s": result.run.metadata["wall_time_s"], "cpu_time_s": cpu,
                      "digests": digests}), flush=True)
shutil.rmtree(work)
"""
LITHO = "litho_model:physical-r2@latest"
RECIPES = {
    "design.hologram": {"litho": LITHO, "name": "bench", "steps": 30, "design_px": 48, "levels": 64},
    "design.imaging": {"litho": LITHO, "name": "bench", "aperture_m": 64e-6, "focal_length_m": 1e-3,
                       "steps": 10, "channels": 3, "sensor_px": 9, "sensor_pitch_m": 4e-6,
                       "material": "fused silica", "report": False},
}
"""The designs: a 48 px hologram (a 96 px simulation grid), a 32 px lens of 3 channels (64 px)."""


class Worker:
    """A process importing labflow from ``tree`` that runs one design per request on a fresh store."""

    def __init__(self, tree: Path) -> None:
        env = os.environ | {"PYTHONPATH": str(tree),
                            "OMP_NUM_THREADS": os.environ.get("OMP_NUM_THREADS", "1")}
        self.process = subprocess.Popen([sys.executable, "-c", WORKER], env=env, cwd=tree, text=True,
                                        stdin=subprocess.PIPE, stdout=subprocess.PIPE)
        imported = Path(self.answer()["labflow"])
        if not imported.is_relative_to(tree):
            raise SystemExit(f"labflow was imported from {imported}, not from {tree}")

    def answer(self) -> dict:
        line = self.process.stdout.readline() if self.process.stdout else ""
        if not line:
            raise SystemExit(f"a benchmark worker stopped (exit code {self.process.wait()})")
        return json.loads(line)

    def run(self, recipe: str) -> dict:
        """Run ``recipe`` once: its ``wall_time_s`` and the SHA-256 of its designs' heights and losses."""
        assert self.process.stdin is not None
        self.process.stdin.write(json.dumps([recipe, RECIPES[recipe]]) + "\n")
        self.process.stdin.flush()
        return self.answer()

    def close(self) -> None:
        if self.process.stdin:
            self.process.stdin.close()
        self.process.wait()


def compare(runs: dict[str, list[dict]], clock: str) -> dict:
    """Times ``clock`` of each way's runs, their medians, the ratio of the medians (head / base) and the
    median of the rounds' ratios."""
    times = {way: [round(r[clock], 3) for r in rs] for way, rs in runs.items()}
    median = {way: statistics.median(t) for way, t in times.items()}
    ratio = median["head"] / median["base"]
    return {"times_s": times, "median_s": median, "ratio_of_medians": round(ratio, 3),
            "median_ratio_of_rounds": round(statistics.median(
                h / b for h, b in zip(times["head"], times["base"])), 3)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--base", default="09f080b")
    parser.add_argument("--rounds", type=int, default=20)
    parser.add_argument("--output", type=Path,
                        default=ROOT / "benchmarks" / "results" / "sharded_single_process.json")
    args = parser.parse_args()
    uptime = subprocess.run(["uptime"], capture_output=True, text=True).stdout.strip()
    results: dict = {}
    with tempfile.TemporaryDirectory(prefix="labflow-base-") as tmp:
        archive = subprocess.run(["git", "-C", str(ROOT), "archive", args.base, "labflow", "data_schema"],
                                 check=True, capture_output=True).stdout
        subprocess.run(["tar", "-x", "-C", tmp], input=archive, check=True)
        workers = {"base": Worker(Path(tmp)), "head": Worker(ROOT)}
        warm = {f"{way} {recipe}": round(w.run(recipe)["wall_time_s"], 3)
                for recipe in RECIPES for way, w in workers.items()}
        print("first runs (untimed):", warm, flush=True)
        for recipe in RECIPES:
            runs: dict[str, list[dict]] = {way: [] for way in workers}
            for k in range(args.rounds):
                for way in (list(workers) if k % 2 == 0 else list(reversed(workers))):
                    runs[way].append(workers[way].run(recipe))
                    print(recipe, way, round(runs[way][-1]["wall_time_s"], 3),
                          round(runs[way][-1]["cpu_time_s"], 3), flush=True)
            reference = runs["base"][0]["digests"]
            results[recipe] = {clock: compare(runs, clock) for clock in ("wall_time_s", "cpu_time_s")} | {
                "same_bits_as_base": {way: all(r["digests"] == reference for r in runs[way])
                                      for way in workers},
                "digests": reference}
        for w in workers.values():
            w.close()
    data = {"benchmark": "one-process designs before and after the sharded path",
            "command": shlex.join(["OMP_NUM_THREADS=" + os.environ.get("OMP_NUM_THREADS", "1"), "python",
                                   "benchmarks/bench_sharded_single.py", *sys.argv[1:]]),
            "designs": RECIPES, "base_commit": args.base,
            "head_commit": subprocess.run(["git", "-C", str(ROOT), "rev-parse", "--short", "HEAD"],
                                          capture_output=True, text=True).stdout.strip(),
            "head_labflow_uncommitted": bool(subprocess.run(
                ["git", "-C", str(ROOT), "status", "--porcelain", "labflow"], capture_output=True,
                text=True).stdout.strip()),
            "first_runs_s": warm,
            "machine": {"platform": platform.platform(), "cpus": os.cpu_count(), "uptime_at_start": uptime,
                        "uptime_at_end": subprocess.run(["uptime"], capture_output=True,
                                                        text=True).stdout.strip()},
            "results": results}
    args.output.parent.mkdir(parents=True, exist_ok=True)
    args.output.write_text(json.dumps(data, indent=1) + "\n")
    print(json.dumps({r: {k: v for k, v in d.items() if k != "digests"} for r, d in results.items()},
                     indent=1))


if __name__ == "__main__":
    main()
