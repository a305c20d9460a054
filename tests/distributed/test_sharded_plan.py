"""The memory planner of sharded designs and its `--plan` command line."""

from __future__ import annotations

import math

import pytest
from typer.testing import CliRunner

from labflow.cli import app
from labflow.distributed.plan import HEADROOM, MODELS, parse_bytes, parse_grid, plan, rank_bytes, require_fits
from labflow.errors import InputError

PAPER = (128_640, 85_760)


def run(*args):
    return CliRunner().invoke(app, [str(a) for a in args], prog_name="labflow")


def test_memory_sizes_and_grids_parse_and_bad_ones_are_refused():
    assert parse_bytes("80GB") == 80e9 and parse_bytes("24 GiB") == 24 * 2**30 and parse_bytes("5e8") == 5e8
    assert parse_grid("128640x85760") == PAPER
    for bad in ("80XB", "-1GB", "0GB", ""):
        with pytest.raises(InputError, match="--device-memory"):
            parse_bytes(bad)
    with pytest.raises(InputError, match="ROWSxCOLUMNS"):
        parse_grid("0x5")


@pytest.mark.parametrize("kind", ["hologram", "imaging"])
def test_the_plan_is_the_measured_linear_model_and_its_smallest_p_is_the_first_that_fits(kind):
    m = MODELS[kind]
    assert m.per_sample > 0 and m.fixed_bytes > 0 and m.measured  # measured, not assumed
    per = m.per_sample + (3 * m.per_channel if kind == "imaging" else 0)
    assert rank_bytes(kind, PAPER, 3) == int(m.fixed_bytes + per * math.ceil(PAPER[0] / 3) * PAPER[1])
    p = plan(kind, PAPER, 80e9)
    assert list(p.bytes_per_rank) == [2**k for k in range(len(p.bytes_per_rank))]
    best = p.smallest_ranks
    assert best is not None and p.bytes_per_rank[best] <= HEADROOM * 80e9
    assert best == 1 or p.bytes_per_rank[best // 2] > HEADROOM * 80e9
    require_fits(kind, PAPER, best, 80e9)
    if best > 1:
        with pytest.raises(InputError, match=f"use at least {best} ranks"):
            require_fits(kind, PAPER, best // 2, 80e9)


def test_plan_command_prints_bytes_per_rank_and_refuses_bad_input_in_one_line():
    ok = run("design", "hologram", "--plan", "128640x85760", "--device-memory", "80GB")
    assert ok.exit_code == 0, ok.output
    assert "smallest that fits" in ok.output and "bytes per rank =" in ok.output
    imaging = run("design", "imaging", "--plan", "8000x8000", "--device-memory", "24GB", "--json")
    assert imaging.exit_code == 0 and '"smallest_ranks"' in imaging.output
    for args, says in ((["--plan", "8x8", "--device-memory", "lots"], "--device-memory"),
                       (["--plan", "big"], "--plan"),
                       (["--plan", "128640x85760", "--device-memory", "1MB"], "no number of ranks fits")):
        bad = run("design", "hologram", *args)
        assert bad.exit_code == 2 and bad.stderr.count("\n") == 1 and says in bad.stderr, bad.output
    missing = run("design", "hologram", "--steps", "3")
    assert missing.exit_code == 2 and "missing option '--target'" in missing.stderr
