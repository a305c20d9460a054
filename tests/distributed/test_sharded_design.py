"""Both design recipes on P ranks (Gloo, ranks forked by the test): the same designs as one process,
checkpoints as per-rank shards, and every bad start or dying rank stopped in one line with nothing stored.

Tolerances: a sharded design computes the same float32 numbers in another order (row FFTs, an
all-to-all, column FFTs; each loss sum per slab, then over ranks), so each figure differs from one
process's by float32 rounding, a few 1e-8 relative per step (1.4e-7 measured over 4 steps); the
tests allow 1e-5. Heights are snapped to writer levels, and a height that lies within rounding of
the midpoint between two levels may snap to the other one: they are compared to one level.
"""

from __future__ import annotations

import time

import numpy as np
import pytest
import sharded_design_ranks as ranks
from typer.testing import CliRunner

from labflow import __version__
from labflow.cli import app
from labflow.errors import LabflowError
from labflow.litho.registry import build_model
from labflow.recipes._runtime.runner import run_recipe
from labflow.recipes._runtime.sharded import ShardRequest, run_sharded
from labflow.store import Array, Store

pytestmark = pytest.mark.slow

RTOL = 1e-5
HOLOGRAM = {"design_px": 7, "levels": 1024, "steps": 4, "checkpoint_every": 100, "lr": 0.03}
"""7 design rows: neither 2 nor 3 ranks divide them; a physical litho model (halo of 2 rows) at r = 2."""
IMAGING = {"aperture_m": 40e-6, "focal_length_m": 0.5e-3, "channels": 2, "material": "fused silica",
           "sensor_pitch_m": 4e-6, "sensor_px": 5, "levels": 1024, "steps": 3, "checkpoint_every": 100,
           "report": False}
"""A 20 x 20 px lens on the 2 µm grid, two channels, the fabrication-aware and conventional designs."""


@pytest.fixture()
def lab(store: Store) -> dict:
    """A store with a physical litho model (1 µm -> 500 nm, a blur wider than a row) and a target."""
    model = build_model("physical", sigma=1.5e-6, pitch=1e-6, r=2, n_knots=4, x_max=1e-6)
    weights = {f"w.{k}": Array(v.detach().numpy().astype(np.float32), "1")
               for k, v in model.state_dict().items()}
    litho = store.put("litho_model", "physical-r2", {
        "model": "physical", "config": {"model": model.config}, "input_pitch_m": [1e-6, 1e-6],
        "output_pitch_m": [0.5e-6, 0.5e-6], "upsample_ratio": 2}, weights)
    image = np.zeros((8, 8), np.float32)
    image[2:6, 3] = image[2, 3:6] = 1
    source = {"filename": "t.npy", "sha256": "0" * 64, "format": "npy"}
    target = store.put("target", "letter", {"description": "a letter", "source": source},
                       {"intensity": Array(image, "1")})
    return {"store": store, "litho": litho.id, "target": target.id}


def sharded(lab: dict, recipe: str, params: dict, p: int, rank_fn=None) -> list:
    kwargs = {"rank_fn": rank_fn} if rank_fn else {}
    ids = run_sharded(ShardRequest(str(lab["store"].root), recipe, (params,)), p, timeout_s=60,
                      start_method="fork", **kwargs)
    return [lab["store"].get(i) for i in [*ids["outputs"], ids["run"]]]


def level(design) -> float:
    return design.metadata["extra"]["max_height_m"] / (design.metadata["extra"]["levels"] - 1)


def assert_same_design(got, want) -> None:
    np.testing.assert_allclose(got.read("loss"), want.read("loss"), rtol=RTOL)
    np.testing.assert_allclose(got.read("height"), want.read("height"), rtol=0, atol=1.01 * level(want))
    peak = want.read("intensity").max() if "intensity" in want.arrays else 0
    if peak:
        np.testing.assert_allclose(got.read("intensity"), want.read("intensity"), rtol=0, atol=RTOL * peak)
    assert got.arrays["height"].pitch == want.arrays["height"].pitch
    assert set(got.parents) == set(want.parents)


def test_a_hologram_on_two_and_three_ranks_is_the_one_process_design(lab):
    params = {"target": lab["target"], "litho": lab["litho"], **HOLOGRAM}
    one = run_recipe(lab["store"], "design.hologram", params | {"name": "one"}).outputs[-1]
    for p in (2, 3):
        design, run = sharded(lab, "design.hologram", params | {"name": f"p{p}"}, p)
        assert_same_design(design, one)
        np.testing.assert_allclose(design.read("psnr_db"), one.read("psnr_db"), rtol=RTOL)
        assert run.metadata["extra"]["ranks"] == p and run.metadata["outputs"] == [design.id]


def test_an_imaging_lens_on_two_and_three_ranks_is_the_one_process_design(lab):
    params = {"litho": lab["litho"], **IMAGING}
    one = {r.name: r for r in run_recipe(lab["store"], "design.imaging", params | {"name": "one"}).outputs}
    for p in (2, 3):
        got = {r.name: r for r in sharded(lab, "design.imaging", params | {"name": f"p{p}"}, p)}
        assert set(got) == {f"p{p}", f"p{p}.conventional", "design.imaging"}
        assert_same_design(got[f"p{p}"], one["one"])
        assert_same_design(got[f"p{p}.conventional"], one["one.conventional"])


def test_resume_with_the_same_ranks_is_bit_identical_and_another_number_is_refused(lab):
    store = lab["store"]
    params = {"target": lab["target"], "litho": lab["litho"], **HOLOGRAM, "checkpoint_every": 2}
    whole, _ = sharded(lab, "design.hologram", params | {"name": "whole"}, 2)
    sharded(lab, "design.hologram", params | {"name": "part", "steps": 2}, 2)
    checkpoint = store.get("design:part.checkpoint@latest")
    assert checkpoint.metadata["checkpoint"]["config"]["ranks"] == 2
    assert checkpoint.read("adam_exp_avg").shape == checkpoint.read("height").shape == (7, 7)
    before = [r.id for r in store.log()]
    resume = params | {"name": "part", "resume": "latest"}
    for p, run in ((3, lambda: sharded(lab, "design.hologram", resume, 3)),
                   (1, lambda: run_recipe(store, "design.hologram", resume))):
        with pytest.raises(LabflowError) as refused:
            run()
        assert str(refused.value) == (f"{checkpoint.ref} holds the shards of 2 rank(s); this run has {p}: "
                                      "resume it with --ranks 2 (the same number of ranks); nothing was "
                                      "changed")
    assert [r.id for r in store.log()] == before
    resumed, _ = sharded(lab, "design.hologram", resume, 2)
    np.testing.assert_array_equal(resumed.read("height"), whole.read("height"))
    np.testing.assert_array_equal(resumed.read("loss"), whole.read("loss"))


def test_bad_starts_and_a_dying_rank_stop_every_rank_in_one_line_with_nothing_stored(lab):
    store = lab["store"]
    params = {"target": lab["target"], "litho": lab["litho"], **HOLOGRAM}
    before = [r.id for r in store.log()]
    cases = [
        (ranks.other_lr_on_rank_1, "rank 1 of 2 was started with other settings than rank 0 (settings "
                                   "digest "),
        (ranks.store_elsewhere_on_rank_1, f"rank 1 of 2 cannot open the store: {store.root}-not-mounted-here "
                                          "does not exist"),
        (ranks.killed_in_step_2_on_rank_1, "rank 1 of 2 died (exit code -9); 1 other rank(s) stopped with it "
                                           "(rank 0: "),
    ]
    for rank_fn, says in cases:
        with pytest.raises(LabflowError) as failed:
            sharded(lab, "design.hologram", params, 2, rank_fn)
        message = str(failed.value)
        assert message.startswith(says) and "\n" not in message and "terminated" not in message, message
        assert failed.value.exit_code == 2
    assert [r.id for r in store.log()] == before
    assert not list(store.tmp_dir.glob("*.part"))  # no record file half-written either


def test_the_cli_runs_ranks_and_refuses_more_ranks_than_rows_in_one_line(lab, tmp_path):
    store = lab["store"]
    common = ["design", "hologram", "--litho", lab["litho"], "--steps", "2", "--store", str(store.root)]
    out = CliRunner().invoke(app, [*common, "--target", lab["target"], "--ranks", "2",
                                   "--set", "design_px=7"])
    assert out.exit_code == 0, out.output
    assert "PSNR" in out.stdout and "design:hologram-letter@1" in out.stdout
    two = tmp_path / "two.npy"
    np.save(two, np.eye(2, dtype=np.float32))
    before = [r.id for r in store.log()]
    out = CliRunner().invoke(app, [*common, "--target", str(two), "--ranks", "3", "--set", "design_px=2"])
    assert out.exit_code == 2 and out.stderr.strip().count("\n") == 0, out.output
    assert out.stderr.strip() == ("labflow: error: 3 ranks for a grid of 2 rows: every rank needs at least "
                                  "one row of the field; use at most 2 ranks")
    assert [r.id for r in store.log()] == before  # not even the target file's record


def test_a_rank_with_another_labflow_version_is_refused_in_one_line_with_nothing_stored(lab):
    store = lab["store"]
    params = {"target": lab["target"], "litho": lab["litho"], **HOLOGRAM}
    before = [r.id for r in store.log()]
    with pytest.raises(LabflowError) as refused:
        sharded(lab, "design.hologram", params, 2, ranks.other_version_on_rank_1)
    message = str(refused.value)
    assert message.startswith("rank 1 of 2 was started with other settings than rank 0"), message
    assert f"labflow 0.0.1 vs {__version__}" in message and message.endswith("nothing was stored")
    assert "\n" not in message
    assert refused.value.exit_code == 2
    assert [r.id for r in store.log()] == before


@pytest.mark.parametrize("victim", [0, 1])
def test_a_killed_rank_ends_the_other_within_seconds_in_one_line_with_nothing_stored(lab, victim, tmp_path,
                                                                                    monkeypatch):
    """Rank 0 (the writer) or rank 1 is killed mid-design: the survivor's next exchange fails when the
    connection closes, so every rank has ended well within the 60 s group timeout of the kill (10 s
    allows for a loaded machine)."""
    store = lab["store"]
    params = {"target": lab["target"], "litho": lab["litho"], **HOLOGRAM}
    before = [r.id for r in store.log()]
    monkeypatch.setenv(ranks.KILLED_AT, str(tmp_path / "killed_at"))
    rank_fn = (ranks.killed_in_step_2_on_rank_0, ranks.killed_in_step_2_on_rank_1)[victim]
    with pytest.raises(LabflowError) as failed:
        sharded(lab, "design.hologram", params, 2, rank_fn)
    after_kill = time.time() - float((tmp_path / "killed_at").read_text())
    message = str(failed.value)
    assert message.startswith(f"rank {victim} of 2 died (exit code -9); 1 other rank(s) stopped with it "
                              f"(rank {1 - victim}: ") and "\n" not in message, message
    assert failed.value.exit_code == 2 and 0 < after_kill < 10, (after_kill, message)
    assert [r.id for r in store.log()] == before
    assert not list(store.tmp_dir.glob("*.part"))


def test_resume_with_another_number_of_ranks_or_another_grid_is_one_line_exit_2_nothing_changed(lab):
    store = lab["store"]
    cli = ["design", "hologram", "--target", lab["target"], "--litho", lab["litho"], "--name", "part",
           "--store", str(store.root), "--set", "design_px=7", "--set", "checkpoint_every=2"]
    made = CliRunner().invoke(app, [*cli, "--steps", "2", "--ranks", "2"])
    assert made.exit_code == 0, made.output
    checkpoint = store.get("design:part.checkpoint@latest")
    before = [r.id for r in store.log()]
    resume = [*cli, "--steps", "4", "--resume", "latest"]
    refusals = {
        ("--ranks", "3"): f"labflow: error: {checkpoint.ref} holds the shards of 2 rank(s); this run has 3: "
                          "resume it with --ranks 2 (the same number of ranks); nothing was changed",
        ("--ranks", "2", "--set", "design_px=9"): f"labflow: error: {checkpoint.ref} was made with other "
                                                  "settings (design_px: design_px 7 vs now 9); resume with "
                                                  "the same parameters",
    }
    for extra, says in refusals.items():
        out = CliRunner().invoke(app, [*resume, *extra])
        assert out.exit_code == 2 and out.stderr.strip() == says, out.output
    assert [r.id for r in store.log()] == before


def test_more_ranks_than_a_lens_has_rows_is_refused_in_one_line(lab):
    """A 4 µm lens at the 2 µm design pitch has 2 rows of design pixels: 3 ranks cannot share them."""
    store = lab["store"]
    before = [r.id for r in store.log()]
    out = CliRunner().invoke(app, ["design", "imaging", "--aperture", "4um", "--focal-length", "0.5mm",
                                   "--litho", lab["litho"], "--store", str(store.root), "--ranks", "3",
                                   "--sensor-pitch", "1um", "--set", "sensor_px=3", "--set", "report=false"])
    assert out.exit_code == 2, out.output
    assert out.stderr.strip() == ("labflow: error: 3 ranks for a grid of 2 rows: every rank needs at least "
                                  "one row of the field; use at most 2 ranks")
    assert [r.id for r in store.log()] == before


def _on_a_terminal(args: list[str]) -> tuple[int, str, str]:
    """``python -m labflow ARGS``, stderr on a pseudo-terminal: exit code, stdout, what the terminal got."""
    import sys

    from tests.terminal import on_a_terminal

    code, stdout, drawn = on_a_terminal([sys.executable, "-m", "labflow", *args], 300)
    return code, stdout, drawn.decode(errors="replace")


def test_local_ranks_draw_progress_on_a_terminal_but_not_with_json(lab):
    """Rank 0 of ``--ranks 2`` draws the bar on a terminal; with --json stderr holds errors only."""
    import json

    cli = ["design", "hologram", "--litho", lab["litho"], "--target", lab["target"], "--steps", "2",
           "--ranks", "2", "--set", "design_px=7", "--store", str(lab["store"].root)]
    code, stdout, drawn = _on_a_terminal([*cli, "--name", "with-bar"])
    assert code == 0 and "PSNR" in stdout, (stdout, drawn)
    assert "design.hologram" in drawn and "━" in drawn, drawn
    code, stdout, drawn = _on_a_terminal([*cli, "--name", "quiet", "--json"])
    assert code == 0, (stdout, drawn)
    assert json.loads(stdout)["outputs"] and drawn.strip() == "", drawn
