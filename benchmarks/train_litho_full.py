"""The full Table S1 neural litho model (F0 = Fi = 100, N = 2, r = 1) against the fitted physical
model and nearest upsampling, trained on the 96 real registered pairs, held out by scan.

Run from the project root:  python benchmarks/train_litho_full.py [--epochs 40]
Writes benchmarks/results/litho_full_training.json. Wall time is hours-scale on 2 CPU cores for
long runs; the JSON records the epochs actually run.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PAIRS = ROOT.parent / "shared" / "data" / "litho_pairs" / "registered"
OUT = ROOT / "benchmarks" / "results" / "litho_full_training.json"


def main() -> None:
    import torch

    from labflow.recipes.runner import run_recipe
    from labflow.store import Store

    parser = argparse.ArgumentParser()
    parser.add_argument("--epochs", type=int, default=40)
    parser.add_argument("--steps", type=int, default=40)
    args = parser.parse_args()
    results = {"command": "python benchmarks/train_litho_full.py " + " ".join(sys.argv[1:]),
               "machine": {"platform": platform.platform(), "cpus": os.cpu_count(),
                           "torch": torch.__version__, "threads": torch.get_num_threads()}}
    with tempfile.TemporaryDirectory() as tmp:
        store = Store.create(Path(tmp) / "labstore")
        (ds,) = run_recipe(store, "dataset.import-pairs", {"folder": str(PAIRS)}).outputs
        common = {"dataset": ds.id, "crop": 64, "seed": 1, "val_fraction": 0.2, "patience": 8,
                  "steps_per_epoch": args.steps}
        runs = {"neural_table_s1": {"model": "neural", "f0": 100, "fi": 100, "n_blocks": 2, "batch": 8,
                                    "max_epochs": args.epochs, "lr": 1e-3},
                "physical": {"model": "physical", "sigma_m": 0.2e-6, "batch": 16,
                             "max_epochs": args.epochs, "lr": 0.03}}
        for label, params in runs.items():
            t0 = time.perf_counter()
            (model,) = run_recipe(store, "litho.train", {**common, **params}).outputs
            results[label] = {"params": params, "wall_time_s": time.perf_counter() - t0,
                              "metrics": model.metadata["metrics"],
                              "val_scans": model.metadata["training"]["val_scans"]}
            print(label, json.dumps(results[label]["metrics"]), flush=True)
    OUT.write_text(json.dumps(results, indent=2) + "\n")


if __name__ == "__main__":
    main()
