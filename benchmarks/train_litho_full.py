"""The Table S1 neural litho model against the fitted physical model and nearest upsampling, on the
96 real registered pairs, with errors reported on test scans that neither trained a model nor
picked its epoch, over several splits.

Run from the project root:
    python benchmarks/train_litho_full.py [--epochs 60] [--seeds 1] [--features 100] [--raw]
Writes benchmarks/results/litho_full_training.json (``litho_f<F>_training.json`` for another
feature count, ``_raw`` appended with ``--raw``). Each seed splits the 24 scans into 14 to train on,
5 for early stopping and 5 to test on (``val_fraction = test_fraction = 0.2``). Both models are
trained as the CI test trains its reduced one: on the shape (piston-free loss, one offset refit over
the training scans) with mirrored crops; ``--raw`` trains on the raw heights without mirrors
instead. The full model (F = 100) takes about 15 minutes a seed on 2 CPU cores for 60 epochs; the
JSON records the epochs actually run, and the mean and spread of the test errors over the seeds.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PAIRS = ROOT.parent / "shared" / "data" / "litho_pairs" / "registered"
RESULTS = ROOT / "benchmarks" / "results"
REPORTED = ("test_rmse_nm", "test_rmse_piston_free_nm", "nearest_test_rmse_nm",
            "nearest_test_rmse_piston_free_nm", "val_rmse_nm", "val_rmse_piston_free_nm")


def _spread(values: list[float]) -> dict[str, float]:
    return {"mean": statistics.fmean(values), "std": statistics.stdev(values) if len(values) > 1 else 0.0,
            "min": min(values), "max": max(values)}


def _write(results: dict, out: Path) -> None:
    """The summary over the seeds run so far, and the JSON (rewritten after every seed)."""
    per_seed = results["seeds"].values()
    results["summary"] = {
        "neural_test_rmse_nm": _spread([e["neural"]["metrics"]["test_rmse_nm"] for e in per_seed]),
        "neural_test_rmse_piston_free_nm":
            _spread([e["neural"]["metrics"]["test_rmse_piston_free_nm"] for e in per_seed]),
        "physical_test_rmse_nm": _spread([e["physical"]["metrics"]["test_rmse_nm"] for e in per_seed]),
        "physical_test_rmse_piston_free_nm":
            _spread([e["physical"]["metrics"]["test_rmse_piston_free_nm"] for e in per_seed]),
        "nearest_test_rmse_nm": _spread([e["neural"]["metrics"]["nearest_test_rmse_nm"] for e in per_seed]),
        "nearest_test_rmse_piston_free_nm":
            _spread([e["neural"]["metrics"]["nearest_test_rmse_piston_free_nm"] for e in per_seed]),
        "neural_beats_physical_on": [s for s, e in results["seeds"].items()
                                     if e["neural"]["metrics"]["test_rmse_nm"]
                                     < e["physical"]["metrics"]["test_rmse_nm"]],
    }
    out.write_text(json.dumps(results, indent=2) + "\n")


def main() -> None:
    import torch

    from labflow.recipes._runtime.runner import run_recipe
    from labflow.store import Store

    parser = argparse.ArgumentParser()
    parser.add_argument("--epochs", type=int, default=60)
    parser.add_argument("--steps", type=int, default=40)
    parser.add_argument("--seeds", type=int, nargs="+", default=[1])
    parser.add_argument("--features", type=int, default=100, help="F0 = Fi of Table S1 (100 in the paper)")
    parser.add_argument("--raw", action="store_true", help="raw-height loss, no mirrored crops")
    args = parser.parse_args()
    results: dict = {"command": "python benchmarks/train_litho_full.py " + " ".join(sys.argv[1:]),
                     "machine": {"platform": platform.platform(), "cpus": os.cpu_count(),
                                 "torch": torch.__version__, "threads": torch.get_num_threads()},
                     "units": "nm (RMSE over all pixels of the held-out tiles)", "seeds": {}}
    f = args.features
    runs = {"neural": {"model": "neural", "f0": f, "fi": f, "n_blocks": 2, "batch": 8,
                       "max_epochs": args.epochs, "lr": 1e-3 if f >= 64 else 2e-3},
            "physical": {"model": "physical", "sigma_m": 0.2e-6, "batch": 16, "steps_per_epoch": 25,
                         "max_epochs": args.epochs, "lr": 0.03}}
    name = "litho_full_training" if f == 100 else f"litho_f{f}_training"
    out = RESULTS / f"{name}{'_raw' if args.raw else ''}.json"
    with tempfile.TemporaryDirectory() as tmp:
        store = Store.create(Path(tmp) / "labstore")
        (ds,) = run_recipe(store, "dataset.import-pairs", {"folder": str(PAIRS)}).outputs
        common = {"dataset": ds.id, "crop": 64, "val_fraction": 0.2, "test_fraction": 0.2, "patience": 10,
                  "steps_per_epoch": args.steps, "augment": "none" if args.raw else "flips",
                  "piston_free": not args.raw}
        results["common"] = {k: v for k, v in common.items() if k != "dataset"} | {"runs": runs}
        for seed in args.seeds:
            entry: dict = {}
            for label, params in runs.items():
                t0 = time.perf_counter()
                (model,) = run_recipe(store, "litho.train", {**common, **params, "seed": seed}).outputs
                entry[label] = {"wall_time_s": time.perf_counter() - t0, "metrics": model.metadata["metrics"]}
                entry["split"] = {k: model.metadata["training"][k] for k in ("val_scans", "test_scans")}
                print(seed, label, json.dumps({k: round(model.metadata["metrics"][k], 1) for k in REPORTED}),
                      flush=True)
            results["seeds"][str(seed)] = entry
            _write(results, out)
    print(json.dumps(results["summary"], indent=1))


if __name__ == "__main__":
    main()
