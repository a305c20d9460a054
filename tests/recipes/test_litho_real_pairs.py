"""litho.train on the 96 real registered pairs, through the store: the numbers land in the records."""

from __future__ import annotations

import pytest

from labflow.recipes._runtime.runner import run_recipe
from labflow.store import Store


@pytest.mark.slow
def test_neural_model_matches_physical_and_beats_nearest_on_unseen_real_test_scans(tmp_path, shared_data):
    """The reduced Table S1 model (F = 16) against the fitted physical model and nearest upsampling,
    on 5 test scans that neither trained a model nor picked its epoch (5 more pick the epoch).

    Each AFM tile has its own height zero (its scan's minimum), so the per-scan offset (113..204 nm
    across scans) is noise no layout-driven model can predict. Both learned models are therefore
    trained on the shape (``piston_free``: each crop's mean residual removed) with one offset refit
    over the training scans, and on random mirrors of the crops (``augment = "flips"``, which keeps
    the writer's axes). Measured on the test scans of split seed 1 on an earlier CI machine: neural
    55.4 nm RMSE, 28.4 nm with each tile's mean residual removed; physical 58.6 / 28.1 nm; nearest
    112.6 / 77.2 nm. On the early-stopping scans the same models read 50.8 and 54.7 nm: the figures
    before this split were of that biased kind.

    The reduced model's training is chaotic in the CPU's vector kernels: on an AMD EPYC machine,
    whose torch kernels are AVX2, the same run reads neural 59.5 / 30.1 nm (physical and nearest
    unchanged), and with ``ATEN_CPU_CAPABILITY=default`` (scalar kernels) neural is ahead again.
    With these settings the neural model won on raw heights on all four splits measured on the
    earlier machine and on three of them on this one (seeds 0..3,
    benchmarks/results/litho_f16_training.json), and ties the physical one in shape. Its order
    against the physical model on one split is within the kernels' spread, so this test asserts the
    neural model within 5 % of the physical one (10 % in shape); the order is the benchmark's, over
    splits.
    """
    store = Store.create(tmp_path / "labstore")
    (dataset,) = run_recipe(store, "dataset.import-pairs",
                            {"folder": str(shared_data / "litho_pairs" / "registered")}).outputs
    assert dataset.arrays["inputs"].shape == (96, 256, 256)
    common = {"dataset": dataset.id, "crop": 64, "seed": 1, "val_fraction": 0.2, "test_fraction": 0.2,
              "patience": 10,
              "max_epochs": 60, "augment": "flips", "piston_free": True}
    # Table S1 with fewer features (CI budget); r = 1 because layout and AFM share the 0.1 um grid
    (neural,) = run_recipe(store, "litho.train", {**common, "model": "neural", "f0": 16, "fi": 16,
                                                  "n_blocks": 2, "batch": 8, "steps_per_epoch": 40,
                                                  "lr": 2e-3}).outputs
    (physical,) = run_recipe(store, "litho.train", {**common, "model": "physical", "sigma_m": 0.2e-6,
                                                    "batch": 16, "steps_per_epoch": 25, "lr": 0.03}).outputs
    n, p = neural.metadata["metrics"], physical.metadata["metrics"]
    split = neural.metadata["training"]
    assert split["test_scans"] == physical.metadata["training"]["test_scans"]
    assert len(split["test_scans"]) == 5
    assert not set(split["test_scans"]) & set(split["train_scans"] + split["val_scans"])
    message = (f"test scans {split['test_scans']}: neural {n['test_rmse_nm']:.1f} nm, physical "
               f"{p['test_rmse_nm']:.1f} nm, nearest {n['nearest_test_rmse_nm']:.1f} nm RMSE; each "
               f"tile's mean residual removed: neural {n['test_rmse_piston_free_nm']:.1f} nm, physical "
               f"{p['test_rmse_piston_free_nm']:.1f} nm, "
               f"nearest {n['nearest_test_rmse_piston_free_nm']:.1f} nm")
    print(message)
    assert n["test_rmse_nm"] < 1.05 * p["test_rmse_nm"], message
    assert p["test_rmse_nm"] < 0.6 * n["nearest_test_rmse_nm"], message
    # In shape the two learned models tie on these scans (measured 28.4 against 28.1 nm; 30.1 with AVX2
    # kernels): neither order is asserted there, only that both are far better than nearest and
    # within 10 % of each other.
    assert max(n["test_rmse_piston_free_nm"], p["test_rmse_piston_free_nm"]) < 0.5 * n[
        "nearest_test_rmse_piston_free_nm"], message
    assert abs(n["test_rmse_piston_free_nm"] / p["test_rmse_piston_free_nm"] - 1) < 0.10, message
