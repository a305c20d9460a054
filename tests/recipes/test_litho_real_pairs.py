"""litho.train on the 96 real registered pairs, through the store: the numbers land in the records."""

from __future__ import annotations

import pytest

from labflow.recipes.runner import run_recipe
from labflow.store import Store


@pytest.mark.slow
def test_neural_model_beats_physical_and_nearest_on_held_out_real_scans(tmp_path, shared_data):
    """The reduced Table S1 model (F = 16) beats the fitted physical model and nearest upsampling.

    Each AFM tile has its own height zero (its scan's minimum), so the per-scan offset (113..204 nm
    across scans) is noise no layout-driven model can predict. Both learned models are therefore
    trained on the shape (``piston_free``: each crop's mean residual removed) with one offset refit
    over the training scans, and on random mirrors of the crops (``augment = "flips"``, which keeps
    the writer's axes). Measured here (5 held-out scans, split seed 1): neural 46.3 nm RMSE, 28.8 nm
    with each tile's mean residual removed; physical 51.3 / 30.2 nm; nearest 104.8 / 77.4 nm. The
    same settings on the splits of seeds 0 and 2: neural 43.6 / 26.9 and 54.0 / 25.8 nm, physical
    46.8 / 27.6 and 58.3 / 26.6 nm. Trained on raw heights instead, early stopping follows the
    offsets of the validation scans and neural (51.4 nm) and physical (50.8 nm) are level.
    """
    store = Store.create(tmp_path / "labstore")
    (dataset,) = run_recipe(store, "dataset.import-pairs",
                            {"folder": str(shared_data / "litho_pairs" / "registered")}).outputs
    assert dataset.arrays["inputs"].shape == (96, 256, 256)
    common = {"dataset": dataset.id, "crop": 64, "seed": 1, "val_fraction": 0.2, "patience": 10,
              "max_epochs": 60, "augment": "flips", "piston_free": True}
    # Table S1 with fewer features (CI budget); r = 1 because layout and AFM share the 0.1 um grid
    (neural,) = run_recipe(store, "litho.train", {**common, "model": "neural", "f0": 16, "fi": 16,
                                                  "n_blocks": 2, "batch": 8, "steps_per_epoch": 40,
                                                  "lr": 2e-3}).outputs
    (physical,) = run_recipe(store, "litho.train", {**common, "model": "physical", "sigma_m": 0.2e-6,
                                                    "batch": 16, "steps_per_epoch": 25, "lr": 0.03}).outputs
    n, p = neural.metadata["metrics"], physical.metadata["metrics"]
    held_out = neural.metadata["training"]["val_scans"]
    assert held_out == physical.metadata["training"]["val_scans"] and len(held_out) >= 4
    message = (f"held-out scans {held_out}: neural {n['val_rmse_nm']:.1f} nm, physical "
               f"{p['val_rmse_nm']:.1f} nm, nearest {n['nearest_val_rmse_nm']:.1f} nm RMSE; each tile's mean "
               f"residual removed: neural {n['val_rmse_piston_free_nm']:.1f} nm, physical "
               f"{p['val_rmse_piston_free_nm']:.1f} nm, nearest {n['nearest_val_rmse_piston_free_nm']:.1f} nm")
    print(message)
    assert n["val_rmse_nm"] < p["val_rmse_nm"] < n["nearest_val_rmse_nm"], message
    assert (n["val_rmse_piston_free_nm"] < p["val_rmse_piston_free_nm"]
            < n["nearest_val_rmse_piston_free_nm"]), message
