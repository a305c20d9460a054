"""Training core: split by scan, determinism, early stopping, and the real two-photon pairs."""

from __future__ import annotations

import time

import numpy as np
import pytest
import torch

from labflow.errors import InputError
from labflow.io.litho_pairs import load_litho_pairs
from labflow.litho.registry import build_model
from labflow.litho.train import (
    TrainConfig,
    _symmetry,
    epoch_line,
    evaluate,
    mean_residual,
    piston_free_rmse,
    split_by_scan,
    train,
)


def _synthetic_pairs(n_scans: int = 4, tiles: int = 2, size: int = 24):
    """Blocky layouts and their 'fabricated' heights from a blur-and-curve model, 0.5 µm pitch."""
    torch.manual_seed(3)
    truth = build_model("physical", sigma=0.6e-6, pitch=0.5e-6, r=1, n_knots=3, x_max=1e-6)
    truth.curve.set_values([0.0, 0.2e-6, 0.8e-6])
    rng = np.random.default_rng(0)
    pairs = []
    for scan in range(n_scans):
        for _ in range(tiles):
            layout = (
                np.kron(rng.integers(0, 5, (size // 4, size // 4)), np.ones((4, 4))).astype(np.float32)
                * 0.25e-6
            )
            with torch.no_grad():
                afm = truth(torch.from_numpy(layout)[None, None])[0, 0].numpy()
            pairs.append((f"scan{scan}", layout, afm))
    return pairs


TINY = {"name": "neural", "f0": 6, "fi": 6, "n_blocks": 2, "r": 1}


def test_split_is_by_scan_and_reproducible():
    scans = [f"s{i // 4}" for i in range(40)]
    train_scans, val_scans, test_scans = split_by_scan(scans, 0.2, seed=5)
    assert len(val_scans) == 2 and not set(train_scans) & set(val_scans) and test_scans == []
    assert set(train_scans) | set(val_scans) == set(scans)
    assert split_by_scan(scans, 0.2, seed=5) == (train_scans, val_scans, [])
    # a test set is taken beside the validation set: the validation scans stay those of seed 5
    three = split_by_scan(scans, 0.2, seed=5, test_fraction=0.3)
    assert [len(part) for part in three] == [5, 2, 3] and three[1] == val_scans
    assert sorted(sum(three, [])) == sorted(set(scans))
    with pytest.raises(InputError, match="at least 2 distinct scans"):
        split_by_scan(["only"] * 3, 0.5, 0)
    with pytest.raises(InputError, match="training, validation and test needs at least 3 distinct scans"):
        split_by_scan(["a", "b"], 0.5, 0, test_fraction=0.2)


def test_test_scans_neither_train_nor_pick_the_epoch():
    """The test set's error is the model's on scans it never saw; the validation one picked the epoch."""
    pairs = _synthetic_pairs()
    cfg = TrainConfig(crop=16, batch=4, steps_per_epoch=10, max_epochs=2, patience=2, lr=3e-3,
                      val_fraction=0.25, test_fraction=0.25)
    result = train(pairs, TINY, cfg)
    assert result.test_scans and not set(result.test_scans) & set(result.train_scans + result.val_scans)
    test_pairs = [p for p in pairs if p[0] in result.test_scans]
    assert result.test_rmse == pytest.approx(evaluate(result.model(), test_pairs)[0])
    assert np.isfinite(result.test_psnr)
    with pytest.raises(InputError, match="test_fraction"):
        TrainConfig(val_fraction=0.5, test_fraction=0.5)


def test_training_is_deterministic_reports_progress_and_learns():
    pairs = _synthetic_pairs()
    cfg = TrainConfig(
        crop=16, batch=4, steps_per_epoch=30, max_epochs=4, patience=4, lr=3e-3, val_fraction=0.25
    )
    seen = []
    first = train(pairs, TINY, cfg, progress=lambda epoch, tl, vl: seen.append((epoch, tl, vl)))
    second = train(pairs, TINY, cfg)
    for key, value in first.state_dict.items():
        torch.testing.assert_close(second.state_dict[key], value, rtol=0, atol=0)
    assert [s[0] for s in seen] == [0, 1, 2, 3] and [s[2] for s in seen] == first.val_loss
    val_pairs = [p for p in pairs if p[0] in first.val_scans]
    nearest, _ = evaluate(build_model("nearest", r=1), val_pairs)
    assert first.val_rmse == pytest.approx(evaluate(first.model(), val_pairs)[0])
    assert first.val_rmse < 0.7 * nearest, (
        f"trained {first.val_rmse_nm:.1f} nm vs nearest {nearest * 1e9:.1f} nm"
    )
    assert np.isfinite(first.val_psnr) and first.config["crop"] == 16


def test_the_epoch_line_shows_the_loss_in_square_micrometres_whatever_the_unit():
    """A loss of 4 in nm² (a 2 nm residual) is 4e-6 µm²; in µm² it stays 4."""
    assert epoch_line(0, 4.0, 9.0, 1e-9) == "epoch 1: loss 4e-06, validation 9e-06 µm²"
    assert epoch_line(2, 4.0, 9.0, 1e-6) == "epoch 3: loss 4, validation 9 µm²"


def test_early_stopping_keeps_the_best_epoch():
    pairs = _synthetic_pairs(n_scans=2, tiles=1)
    cfg = TrainConfig(
        crop=16, batch=2, steps_per_epoch=2, max_epochs=50, patience=2, lr=1e-12, val_fraction=0.5
    )
    result = train(pairs, TINY, cfg)
    assert len(result.val_loss) < 50  # stopped: a learning rate of 1e-12 cannot improve anything
    assert result.best_epoch == int(np.argmin(result.val_loss))
    assert len(result.val_loss) - 1 - result.best_epoch == cfg.patience


@pytest.mark.parametrize(
    "make, words",
    [
        (lambda: TrainConfig(loss="l1"), "'loss' is 'l1'; allowed: 'mse', 'huber'"),
        (lambda: TrainConfig(crop=0), "'crop' is 0; it must be at least 1"),
        (lambda: TrainConfig(lr=0.0), "'lr' is 0.0; it must be positive"),
        (lambda: TrainConfig(lr="fast"), "'lr' must be float; got 'fast'"),
        (lambda: TrainConfig(val_fraction=1.0), r"'val_fraction' is 1.0; it must be in \(0, 1\)"),
        (lambda: TrainConfig(val_fraction=0.5, test_fraction=0.5),
         r"val_fraction 0.5 \+ test_fraction 0.5 must be < 1"),
        (
            lambda: train(_synthetic_pairs(2, 1), {"name": "neural", "r": 2}, TrainConfig(crop=8)),
            "AFM = 2× layout",
        ),
        (
            lambda: train([(s, x, np.where(x > 0.9e-6, np.nan, y)) for s, x, y in _synthetic_pairs(2, 1)],
                          TINY, TrainConfig(crop=8)),
            r"pair of scan 'scan0': \d+ NaN or infinite heights",
        ),
    ],
)
def test_bad_training_input_is_refused(make, words):
    with pytest.raises(InputError, match=words):
        make()


@pytest.mark.slow
def test_neural_model_beats_both_baselines_on_scans_unseen_even_by_early_stopping(shared_data):
    """A harder split than the recipe test's: held out FOV43, FOV61, FOV64, FOV71 and FOV73.

    Four of the five come from the FOV6x/7x scans, whose AFM-to-layout slope (0.50) differs from
    that of FOV1x-4x (0.67), and which leaves only four of that kind among the 15 training scans.
    Measured: neural 54.6 nm RMSE against physical 59.6 nm and nearest 112.5 nm; with each tile's
    mean residual removed 27.6, 27.5 and 77.5 nm. The shapes tie (0.4 %), so the shape test allows
    the neural model 2 % above the physical one; the RMSE order is strict.
    """
    start = time.perf_counter()
    pairs = load_litho_pairs(shared_data / "litho_pairs" / "registered")
    assert len(pairs) == 96 and all(x.shape == y.shape == (256, 256) for _, x, y in pairs)
    scans = sorted({p[0] for p in pairs})
    # 5 of 24 scans never seen in training nor in early stopping (train() holds out 4 more of its
    # own); another split than the recipe test's (seed 1), so CI measures two.
    _, held_out, _ = split_by_scan(scans, 0.2, seed=2)
    fit_pairs = [p for p in pairs if p[0] not in held_out]
    test_pairs = [p for p in pairs if p[0] in held_out]

    physical_cfg = {
        "name": "physical",
        "sigma": 0.2e-6,
        "pitch": 1e-7,
        "r": 1,
        "n_knots": 14,
        "x_max": 1.3e-6,
    }
    shape_only = {"augment": "flips", "piston_free": True, "max_epochs": 60, "patience": 10, "crop": 64}
    physical_run = TrainConfig(batch=16, steps_per_epoch=25, lr=0.03, **shape_only)
    physical = train(fit_pairs, physical_cfg, physical_run)
    neural_cfg = {"name": "neural", "f0": 16, "fi": 16, "n_blocks": 2, "r": 1}  # Table S1, fewer features
    neural_run = TrainConfig(batch=8, steps_per_epoch=40, lr=2e-3, **shape_only)
    neural = train(fit_pairs, neural_cfg, neural_run)
    models = {"nearest": build_model("nearest", r=1), "physical": physical.model(), "neural": neural.model()}
    rmse = {name: evaluate(model, test_pairs)[0] * 1e9 for name, model in models.items()}
    shape = {name: piston_free_rmse(model, test_pairs) * 1e9 for name, model in models.items()}
    report = (
        f"held-out scans {held_out}: RMSE neural {rmse['neural']:.1f} nm, physical {rmse['physical']:.1f} nm "
        f"(σ = {physical.model().blur.sigma[0] * 1e9:.0f} nm), nearest {rmse['nearest']:.1f} nm; each tile's "
        f"mean removed: {shape['neural']:.1f}, {shape['physical']:.1f}, {shape['nearest']:.1f} nm; "
        f"{time.perf_counter() - start:.0f} s"
    )
    print(report)
    assert rmse["neural"] < rmse["physical"] < rmse["nearest"], report
    assert shape["neural"] < 1.02 * shape["physical"] and shape["physical"] < shape["nearest"], report


def test_piston_free_rmse_ignores_a_constant_offset_per_tile_but_not_shape():
    rng = np.random.default_rng(4)
    pairs = [(f"s{i}", rng.uniform(0, 1e-6, (16, 16)).astype(np.float32), None) for i in range(3)]
    offsets = [30e-9, -50e-9, 10e-9]
    shifted = [(s, x, x + c) for (s, x, _), c in zip(pairs, offsets)]  # AFM = layout + a piston per tile
    nearest = build_model("nearest", r=1)  # predicts the layout itself
    raw, _ = evaluate(nearest, shifted)
    assert raw == pytest.approx(np.sqrt(np.mean(np.square(offsets))), rel=1e-5)
    assert piston_free_rmse(nearest, shifted) < 1e-12
    tilted = [(s, x, x + 20e-9 * np.arange(16, dtype=np.float32)[None, :]) for s, x, _ in pairs]
    ramp = 20e-9 * np.arange(16)
    assert piston_free_rmse(nearest, tilted) == pytest.approx(np.std(ramp), rel=1e-4)  # shape error stays


@pytest.mark.parametrize("augment, images", [("none", 1), ("flips", 4), ("dihedral", 8)])
def test_augment_moves_layout_and_afm_together(augment, images):
    rng = np.random.default_rng(0)
    layout = rng.random((5, 5))  # no symmetry of its own: each of the 8 images is distinct
    seen = set()
    for _ in range(200):  # P(missing one of 8 images) < 8·(7/8)^200 ≈ 2e-11
        x, y = _symmetry(layout, np.kron(layout, np.ones((2, 2))), augment, rng)
        np.testing.assert_array_equal(y, np.kron(x, np.ones((2, 2))))  # the AFM (2× grid) follows
        seen.add(np.ascontiguousarray(x).tobytes())
    assert len(seen) == images
    with pytest.raises(InputError, match="'augment' is 'rotate'; allowed: 'none', 'flips', 'dihedral'"):
        TrainConfig(augment="rotate")


@pytest.mark.parametrize(
    "config",
    [{"name": "neural", "f0": 4, "fi": 4, "n_blocks": 1, "r": 2},
     {"name": "physical", "sigma": 0.3e-6, "pitch": 0.5e-6, "r": 2, "order": "curve_then_blur"},
     {"name": "physical", "sigma": 0.3e-6, "pitch": 0.5e-6, "r": 1}],
)
def test_shift_heights_adds_a_constant_to_every_prediction(config):
    torch.manual_seed(0)
    model = build_model(**config)
    x = torch.rand(2, 1, 9, 9) * 1e-6
    with torch.no_grad():
        before = model(x)
        model.shift_heights(-70e-9)
        torch.testing.assert_close(model(x), before - 70e-9, rtol=0, atol=1e-12)
    with pytest.raises(InputError, match="no height offset"):
        build_model("nearest", r=2).shift_heights(1e-9)


def test_piston_free_training_ignores_per_scan_offsets_and_refits_one():
    """AFM tiles offset by up to ±200 nm per scan: the shape is still learnt, the mean offset refit."""
    rng = np.random.default_rng(7)
    offsets = {f"scan{i}": rng.uniform(-200e-9, 200e-9) for i in range(6)}
    pairs = [(s, x, y + np.float32(offsets[s])) for s, x, y in _synthetic_pairs(n_scans=6, tiles=2)]
    physical = {"name": "physical", "sigma": 0.3e-6, "pitch": 0.5e-6, "r": 1, "n_knots": 3, "x_max": 1e-6}
    runs = {
        free: train(pairs, physical, TrainConfig(crop=16, batch=6, steps_per_epoch=25, max_epochs=8,
                                                 patience=8, lr=0.03, val_fraction=0.34, piston_free=free))
        for free in (False, True)
    }
    result = runs[True]
    train_pairs = [p for p in pairs if p[0] in result.train_scans]
    val_pairs = [p for p in pairs if p[0] in result.val_scans]
    assert abs(mean_residual(result.model(), train_pairs)) < 1e-12  # the refit offset, least squares
    shape = {free: piston_free_rmse(run.model(), val_pairs) for free, run in runs.items()}
    sigma = result.model().blur.sigma[0]
    assert shape[True] < 0.5 * shape[False], shape
    assert sigma == pytest.approx(0.6e-6, rel=0.1), sigma  # the truth's blur, found despite the offsets
