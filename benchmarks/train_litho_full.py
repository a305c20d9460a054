"""The full Table S1 neural litho model (F0 = Fi = 100, N = 2, r = 1) against the fitted physical
model and nearest upsampling, trained on the 96 real registered pairs, held out by scan.

Run from the project root:  python benchmarks/train_litho_full.py [--epochs 60] [--raw]
Writes benchmarks/results/litho_full_training.json (``_raw.json`` with ``--raw``). Both models
are trained as the CI test trains its reduced one: on the shape (piston-free loss, one offset
refit over the training scans) with mirrored crops; ``--raw`` trains on the raw heights without
mirrors instead. About half an hour on 2 CPU cores for 60 epochs; the JSON records the epochs
actually run.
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
    parser.add_argument("--epochs", type=int, default=60)
    parser.add_argument("--steps", type=int, default=40)
    parser.add_argument("--raw", action="store_true", help="raw-height loss, no mirrored crops")
    args = parser.parse_args()
    results = {"command": "python benchmarks/train_litho_full.py " + " ".join(sys.argv[1:]),
               "machine": {"platform": platform.platform(), "cpus": os.cpu_count(),
                           "torch": torch.__version__, "threads": torch.get_num_threads()}}
    with tempfile.TemporaryDirectory() as tmp:
        store = Store.create(Path(tmp) / "labstore")
        (ds,) = run_recipe(store, "dataset.import-pairs", {"folder": str(PAIRS)}).outputs
        common = {"dataset": ds.id, "crop": 64, "seed": 1, "val_fraction": 0.2, "patience": 10,
                  "steps_per_epoch": args.steps, "augment": "none" if args.raw else "flips",
                  "piston_free": not args.raw}
        runs = {"neural_table_s1": {"model": "neural", "f0": 100, "fi": 100, "n_blocks": 2, "batch": 8,
                                    "max_epochs": args.epochs, "lr": 1e-3},
                "physical": {"model": "physical", "sigma_m": 0.2e-6, "batch": 16,
                             "max_epochs": args.epochs, "lr": 0.03}}
        results["common"] = {k: v for k, v in common.items() if k != "dataset"}
        for label, params in runs.items():
            t0 = time.perf_counter()
            (model,) = run_recipe(store, "litho.train", {**common, **params}).outputs
            results[label] = {"params": params, "wall_time_s": time.perf_counter() - t0,
                              "metrics": model.metadata["metrics"],
                              "val_scans": model.metadata["training"]["val_scans"]}
            print(label, json.dumps(results[label]["metrics"]), flush=True)
    out = OUT.with_name(OUT.stem + "_raw.json") if args.raw else OUT
    out.write_text(json.dumps(results, indent=2) + "\n")


if __name__ == "__main__":
    main()
