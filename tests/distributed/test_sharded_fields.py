"""Sharded fields on torch.distributed (Gloo, ranks forked by the test): FFT, BL-ASM, focal plane,
sensor pixels and the litho halo against the single-process code, gradchecks, and a rank that dies."""

from __future__ import annotations

import pytest
from sharded_rank_checks import GRID, checks, die_or_reduce, subgroup_checks

from labflow.distributed.launch import RanksFailed, run_ranks
from labflow.distributed.layout import SlabLayout

TOLERANCE = {"c64": 1e-6, "c128": 1e-12, "float32": 1e-6, "float64": 1e-12}


def _assert_checks(result: dict, p: int) -> None:
    for key, value in result.items():
        if key.startswith(("fft_", "ifft_", "asm", "focal_", "sensor_", "litho_")):
            assert value <= TOLERANCE[key.rsplit("_", 1)[1]], f"P = {p}: {key} off by {value:.3g}"
        elif key.startswith(("grad_", "msg_")) and not key.endswith("_text") and key != "msg_ranks":
            assert value is True, f"P = {p}: {key}: {value}"
    assert "band-limited ASM drops" in result["msg_band_limit_text"]
    assert result["msg_ranks"] == ("4 ranks for a grid of 3 rows: every rank needs at least one row of the "
                                   "field; use at most 3 ranks")


def test_one_rank_needs_no_process_group():
    _assert_checks(checks(SlabLayout.balanced(GRID, 1, 0)), 1)


@pytest.mark.slow
def test_two_three_and_four_ranks_equal_the_single_process_code():
    results = run_ranks(subgroup_checks, 4, timeout_s=60, start_method="fork")
    for p in (2, 3, 4):
        for rank in range(p):
            _assert_checks(results[rank][p], p)


@pytest.mark.slow
def test_a_rank_that_dies_stops_the_others_with_one_line():
    with pytest.raises(RanksFailed) as failed:
        run_ranks(die_or_reduce, 3, timeout_s=20, start_method="fork")
    message = str(failed.value)
    assert "\n" not in message
    assert message.startswith("rank 1 of 3 died (exit code 1); 2 other rank(s) stopped with it (rank 0: ")
    assert "terminated" not in message
