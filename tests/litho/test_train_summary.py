"""What a training is summarised by: losses in m², the pairs of each part of the split, errors on the
held-out parts, the share of the epochs done, the shape check of a dataset's stacks, and the physical
model's step memory."""

from __future__ import annotations

import math
from dataclasses import asdict

import numpy as np
import pytest

from labflow.design.footprint import blur_bytes, blur_pitch_bytes
from labflow.errors import InputError
from labflow.litho.registry import build_model
from labflow.litho.train import (
    TrainConfig,
    TrainResult,
    check_pair_stacks,
    epoch_fraction,
    evaluate,
    held_out_metrics,
    piston_free_rmse,
    split_pairs,
)


def _result(unit: float = 1e-6, train_loss=(), val_loss=(), scans=(["a", "b"], ["c"], ["d"])) -> TrainResult:
    return TrainResult({}, {"name": "nearest", "r": 1}, asdict(TrainConfig(unit=unit)), *scans,
                       train_loss=list(train_loss), val_loss=list(val_loss))


def test_losses_are_given_in_square_metres_of_the_residual_unit():
    result = _result(unit=2e-6, train_loss=[3.0, 2.0, 1.5], val_loss=[4.0, 1.0, 2.5])
    assert result.loss_unit_m2 == pytest.approx(4e-12, rel=1e-15)
    np.testing.assert_allclose(result.train_loss_m2(), [12e-12, 8e-12, 6e-12], rtol=1e-15)
    np.testing.assert_allclose(result.val_loss_m2(), [16e-12, 4e-12, 10e-12], rtol=1e-15)
    assert result.train_loss_m2().dtype == np.float64
    assert result.last_train_loss_m2 == pytest.approx(6e-12, rel=1e-15)  # the last epoch's, not the least
    assert result.best_val_loss_m2 == pytest.approx(4e-12, rel=1e-15)  # the least, not the last
    fixed = _result()  # a model without weights runs no epoch
    assert fixed.last_train_loss_m2 is None and fixed.best_val_loss_m2 is None
    assert fixed.train_loss_m2().shape == (0,)


def _pair(scan: str, value: float, side: int = 4):
    layout = np.full((side, side), value, np.float32)
    return scan, layout, layout + np.float32(1e-8)


def test_split_pairs_puts_every_pair_in_the_part_of_its_scan_in_order():
    pairs = [_pair(s, i * 1e-7) for i, s in enumerate("abcadbc")]
    parts = split_pairs(pairs, _result())
    assert [q[0] for q in parts.train] == ["a", "b", "a", "b"]
    assert [q[0] for q in parts.val] == ["c", "c"] and [q[0] for q in parts.test] == ["d"]
    assert parts.train[0] is pairs[0] and parts.val[1] is pairs[6]
    assert list(parts.held_out) == ["val", "test"] and parts.held_out["test"] == parts.test
    assert len(parts.train) + len(parts.val) + len(parts.test) == len(pairs)


def test_held_out_metrics_are_each_models_errors_in_nm_by_part_and_nan_for_an_empty_part():
    rng = np.random.default_rng(1)
    layouts = [rng.uniform(0, 1e-6, (8, 8)).astype(np.float32) for _ in range(2)]
    pairs = [("s", x, x + np.float32(50e-9)) for x in layouts]  # the surface 50 nm above the layout
    noisy = [("t", x, x + rng.normal(0, 20e-9, x.shape).astype(np.float32)) for x in layouts]
    nearest = build_model("nearest", r=1)
    metrics = held_out_metrics({"": nearest, "nearest_": nearest}, {"val": pairs, "test": noisy, "none": []})
    assert list(metrics) == [f"{m}{part}_{k}" for part in ("val", "test", "none") for m in ("", "nearest_")
                             for k in ("rmse_nm", "psnr_db", "rmse_piston_free_nm")]
    rmse, psnr = evaluate(nearest, noisy)
    assert metrics["test_rmse_nm"] == rmse * 1e9 and metrics["nearest_test_psnr_db"] == psnr
    assert metrics["test_rmse_piston_free_nm"] == piston_free_rmse(nearest, noisy) * 1e9
    assert metrics["test_rmse_nm"] == pytest.approx(20, rel=0.2)
    # a constant offset is all RMSE and no piston-free RMSE
    assert metrics["val_rmse_nm"] == pytest.approx(50, rel=1e-4)
    assert metrics["val_rmse_piston_free_nm"] < 1e-3
    assert all(math.isnan(v) for k, v in metrics.items() if "none_" in k)


def test_epoch_fraction_is_the_share_of_the_budget_done_after_each_epoch():
    assert [epoch_fraction(e, 4) for e in range(4)] == [0.25, 0.5, 0.75, 1.0]


def test_pair_stacks_must_agree_with_the_ratio_and_the_pair_count():
    check_pair_stacks((3, 4, 5), (3, 8, 10), 3, 2, "dataset:d@1")
    for inputs, targets, n in [((3, 4, 5), (3, 8, 9), 3), ((3, 4, 5), (3, 8, 10), 2),
                               ((3, 4, 5), (2, 8, 10), 3), ((4, 5), (8, 10), 1), ((3, 4, 5), (3, 4, 5), 3)]:
        with pytest.raises(InputError) as e:
            check_pair_stacks(inputs, targets, n, 2, "dataset:d@1")
        assert str(e.value) == (f"dataset:d@1: inputs {inputs}, targets {targets} and {n} pairs must be "
                                f"(N, H, W), (N, 2·H, 2·W) and N (r = 2 from the pitches)")


def test_blur_pitch_bytes_blurs_the_crop_on_the_output_grid_in_its_finer_pixels():
    # 16 input px at r = 4: 64 output px; σ = 1 µm on a (0.25, 0.5) µm grid is 4 px of the finer axis
    assert blur_pitch_bytes(16, 4, 1e-6, (0.25e-6, 0.5e-6), 8) == blur_bytes(64, 4.0, 8)
    assert blur_bytes(64, 4.0, 8) == 16 * 8 * (64 + 2 * 16) ** 2
