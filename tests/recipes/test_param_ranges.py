"""Recipe parameters are range-checked before anything runs or is stored: one line, exit 2."""

from __future__ import annotations

import re
from pathlib import Path

import pytest
from typer.testing import CliRunner

from labflow.cli import app
from labflow.errors import InputError
from labflow.recipes.params import build_params
from labflow.recipes.registry import load_recipe
from labflow.store import Store
from labflow.units import parse_length

ROOT = Path(__file__).resolve().parents[2]


def _cli(store, *args):
    return CliRunner().invoke(app, [*map(str, args), "--store", str(store.root)])


def _nothing_stored(store):
    assert store.log() == []
    assert not list((store.root / "tmp").glob("*.part"))


@pytest.mark.parametrize("setting, message", [
    ("diameter_m=inf", "diameter_m.* must be finite"),
    ("diameter_m=nan", "diameter_m.* must be finite"),
    ("pitch_m=0", "pitch_m.* must be positive"),
    ("pitch_m=-1e-6", "pitch_m.* must be positive"),
    ("focal_length_m=0.0", "focal_length_m.* must be positive"),
    ("window_m=-1e-3", "window_m.* must be zero .* or positive"),
])
def test_bad_design_parameters_exit_2_in_one_line(tmp_path, setting, message):
    store = Store.create(tmp_path / "s")
    result = _cli(store, "run", ROOT / "recipes" / "fresnel_lens.toml", "--set", setting)
    assert result.exit_code == 2, result.output
    assert result.output.strip().count("\n") == 0 and "Traceback" not in result.output
    assert re.search(message, result.output), result.output
    _nothing_stored(store)


def test_a_recipe_too_large_for_memory_exits_2_before_it_runs(tmp_path):
    """design.imaging holds its whole grid: a 1 m aperture at 2 µm would need ~52 TB (a Fresnel lens
    of any size is designed tile by tile: tests/recipes/test_design_lens_stream.py)."""
    store = Store.create(tmp_path / "s")
    result = _cli(store, "run", ROOT / "recipes" / "imaging_lens_small.toml", "--set", "aperture_m=1.0")
    assert result.exit_code == 2 and result.output.strip().count("\n") == 0, result.output
    assert re.search(r"would need [\d.]+ TB of memory; this machine has", result.output), result.output
    _nothing_stored(store)


def test_out_of_range_float_on_the_command_line(tmp_path):
    store = Store.create(tmp_path / "s")
    result = _cli(store, "layout", "step-wedge", "--pitch", "1e400m")
    assert result.exit_code == 2 and result.output.strip().count("\n") == 0, result.output
    assert "--pitch" in result.output and "finite" in result.output
    _nothing_stored(store)
    with pytest.raises(InputError, match="finite"):
        parse_length("1e-400m", "--pitch")  # underflows to zero


@pytest.mark.parametrize("recipe, key, value", [
    ("layout.step-wedge", "patch_px", 0),
    ("layout.step-wedge", "levels", -3),
    ("layout.step-wedge", "pitch_m", float("inf")),
    ("litho.train", "batch", 0),
    ("simulate.psf", "wavelengths_m", (550e-9, 0.0)),
    ("simulate.psf", "distance_m", float("-inf")),
])
def test_generic_ranges_hold_for_every_recipe(recipe, key, value):
    base = {"litho.train": {"dataset": "x"}, "simulate.psf": {"layout": "x", "distance_m": 1e-3}}
    with pytest.raises(InputError, match=key):
        build_params(recipe, load_recipe(recipe).Params, base.get(recipe, {}), {key: value})


def test_meaningful_zeros_and_defaults_still_pass():
    for name in ("layout.step-wedge", "design.fresnel-lens"):
        build_params(name, load_recipe(name).Params)
    p = build_params("design.fresnel-lens", load_recipe("design.fresnel-lens").Params, {"window_m": 0.0})
    assert p.window_m == 0.0
