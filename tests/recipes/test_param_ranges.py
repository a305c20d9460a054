"""Recipe parameters are range-checked before anything runs or is stored: one line, exit 2."""

from __future__ import annotations

import re
import types
from pathlib import Path

import pytest
from typer.testing import CliRunner

from labflow.cli import app
from labflow.errors import InputError
from labflow.recipes._runtime.params import build_params
from labflow.recipes._runtime.registry import load_recipe, recipe_names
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


# -- sizes against memory, before anything is allocated ---------------------------------------------

GB = 10**9


@pytest.fixture()
def memory(monkeypatch):
    """This machine has 8 GB available, whatever it really has; no recipe's ``run`` starts."""
    from labflow.recipes._runtime import params, runner

    monkeypatch.setattr(params, "available_memory_bytes", lambda: 8 * GB, raising=False)
    real, started = runner.load_recipe, []

    def no_work(name):
        module = real(name)

        def run(ctx, p):
            started.append(name)
            raise InputError("validation passed")

        return types.SimpleNamespace(Params=module.Params, run=run)

    monkeypatch.setattr(runner, "load_recipe", no_work)
    return started


def _one_line(result) -> str:
    assert result.exit_code == 2, result.output
    assert result.output.strip().count("\n") == 0 and "Traceback" not in result.output, result.output
    return result.output


@pytest.mark.parametrize("args, message", [
    (["design", "imaging", "--aperture", "0.1mm", "--set", "channels=100000"],
     r"would need [\d.]+ GB of memory; this machine has 8 GB available"),
    (["design", "imaging", "--set", "levels=1e12"],
     r"'levels' is 1000000000000; a writer's number of gray levels must be at most 65536"),
    (["design", "imaging", "--set", "init='random'", "--set", "seed=1180591620717411303424"],
     r"'seed' is 1180591620717411303424; a seed must be at most 9223372036854775807"),
    (["design", "hologram", "--target", "t.npy", "--set", "design_px=100000"],
     r"would need [\d.]+ TB of memory; this machine has 8 GB available"),
    (["design", "imaging", "--set", "sensor_px=2000000"], r"would need [\d.]+ TB of memory"),
    (["layout", "step-wedge", "--set", "patch_px=1000000"], r"would need [\d.]+ TB of memory"),
    (["design", "hologram", "--target", "t.npy", "--set", "steps=1e12"],
     r"'steps' is 1000000000000; a count or size must be at most 2147483647"),
])
def test_a_size_too_large_is_refused_in_one_line_before_the_recipe_runs(tmp_path, memory, args, message):
    store = Store.create(tmp_path / "s")
    result = _cli(store, *args)
    assert re.search(message, _one_line(result)), result.output
    assert memory == []
    _nothing_stored(store)


def test_the_largest_seed_numpy_and_torch_take_passes():
    p = build_params("design.imaging", load_recipe("design.imaging").Params, {"seed": 2**63 - 1})
    assert p.seed == 2**63 - 1
    for seed in (2**63, -1):
        with pytest.raises(InputError, match="seed"):
            build_params("design.imaging", load_recipe("design.imaging").Params, {"seed": seed})


def test_a_size_known_only_from_the_inputs_is_refused_in_run_before_the_design(tmp_path, monkeypatch):
    """design.hologram sizes its design from the target image: checked once it is read, before any grid."""
    import numpy as np

    from labflow.recipes._runtime import params

    monkeypatch.setattr(params, "available_memory_bytes", lambda: 10**6, raising=False)
    np.save(tmp_path / "t.npy", np.ones((64, 64), np.float32))
    store = Store.create(tmp_path / "s")
    result = _cli(store, "design", "hologram", "--target", tmp_path / "t.npy", "--steps", "1")
    assert re.search(r"design.hologram of a 64 x 64 px design at ratio 1 would need [\d.]+ MB of memory; "
                     r"this machine has 1 MB available; lower design_px", _one_line(result)), result.output
    _nothing_stored(store)


def test_available_memory_is_read_from_proc_meminfo():
    from labflow.recipes._runtime.params import available_memory_bytes

    meminfo = Path("/proc/meminfo")
    if not meminfo.is_file():
        pytest.skip("no /proc/meminfo on this platform")
    line = next(x for x in meminfo.read_text().splitlines() if x.startswith("MemAvailable:"))
    assert abs(available_memory_bytes() - int(line.split()[1]) * 1024) < 2 * GB  # it moves meanwhile


# Parameters whose value sizes no array and no loop: a huge value is valid and costs what the
# default does (a threshold, a learning rate, a physical length that sets a phase, a seed). Every
# other numeric parameter must be refused at 1e12 and 2**70 before its recipe runs.
COST_FREE = {
    "design.fresnel-lens": {"focal_length_m", "design_wavelength_m",
                            "diameter_m", "window_m"},  # streamed; the run refuses a window past int64
    "design.hologram": {"wavelength_m", "distance_m", "max_height_m", "level_height_m", "lr", "beta",
                        "eps", "seed"},
    "design.imaging": {"focal_length_m", "wavelength_min_m", "wavelength_max_m", "wavelengths_m",
                       "fresnel_wavelength_m", "max_height_m", "level_height_m", "target_sigma_px",
                       "ee_radius_m", "lr", "eps", "seed"},
    "design.table-s2": {"wavelength_m", "distance_m", "max_height_m", "train_lr", "lr", "beta", "seed",
                        "physical_lr"},
    "design.table-s3": {"wavelength_m", "distance_m", "max_height_m", "train_lr", "lr", "beta", "seed"},
    "layout.from-design": {"level_height_m"},
    "layout.import": {"level_height_m"},
    "litho.train": {"lr", "huber_delta", "seed", "unit",
                    "sigma_m"},  # its blur at the dataset's pitch is checked in run
    "report.psf": {"min_snr", "wiener_nsr"},
    "simulate.psf": {"distance_m", "wavelengths_m", "aperture_diameter_m"},
}
NEGATIVE_OK = {("afm.register", "min_ncc")}  # a correlation: -1 accepts any registration
HUGE = ("1e12", str(2**70))


def _numeric_fields(name):
    import dataclasses
    import typing

    cls = load_recipe(name).Params
    hints = typing.get_type_hints(cls, include_extras=True)
    for f in dataclasses.fields(cls):
        text = str(hints[f.name])
        if ("int" in text or "float" in text) and "bool" not in text:
            yield f.name, "tuple" in text


def _recipe_file(tmp_path, name) -> Path:
    import dataclasses
    import typing

    cls = load_recipe(name).Params
    hints = typing.get_type_hints(cls, include_extras=True)
    lines = [f'recipe = "{name}"', "[params]"]
    for f in dataclasses.fields(cls):
        if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
            lines.append(f'{f.name} = {"1e-6" if hints[f.name] is float else chr(34) + "x" + chr(34)}')
    path = tmp_path / f"{name}.toml"
    path.write_text("\n".join(lines) + "\n")
    return path


@pytest.mark.parametrize("name", recipe_names())
def test_every_numeric_parameter_at_an_absurd_value_is_refused_in_one_line_or_costs_nothing(
        tmp_path, memory, monkeypatch, name):
    """1e12, 2**70, -1 and nan for every numeric parameter of every recipe, through `labflow run`:
    always one line and exit 2 (here the recipe's ``run`` only says that validation passed), and
    validation passes only where the value sizes nothing."""
    import typer.testing

    command = typer.main.get_command(app)  # built once, not for each of ~100 calls (0.25 s each)
    monkeypatch.setattr(typer.testing, "_get_command", lambda app: command, raising=False)
    store, recipe = Store.create(tmp_path / "s"), _recipe_file(tmp_path, name)
    accepted = set()
    for key, is_tuple in _numeric_fields(name):
        for value in (*HUGE, "-1", "nan"):
            memory.clear()
            result = _cli(store, "run", recipe, "--set", f"{key}={f'[{value}]' if is_tuple else value}")
            text = _one_line(result)
            if memory:
                assert "validation passed" in text
                accepted.add((key, "huge" if value in HUGE else value))
    assert {k for k, v in accepted if v == "huge"} <= COST_FREE.get(name, set())
    assert {(name, k) for k, v in accepted if v == "-1"} <= NEGATIVE_OK
    assert not {k for k, v in accepted if v == "nan"}
    _nothing_stored(store)


@pytest.mark.parametrize("model, setting, message", [
    ("physical", {"sigma_m": 1e3}, "physical model .* would need .*; lower batch or crop, or sigma_m"),
    ("neural", {"crop": 2048, "f0": 1, "fi": 1}, "neural model .* would need .*; lower batch or crop"),
])
def test_a_training_step_too_large_at_the_datasets_ratio_is_refused(monkeypatch, model, setting, message):
    """litho.train knows its ratio only from the dataset: checked there, before the model is built."""
    from labflow.recipes import litho_train
    from labflow.recipes._runtime import params

    monkeypatch.setattr(params, "available_memory_bytes", lambda: 8 * GB, raising=False)
    p = build_params("litho.train", litho_train.Params, {"dataset": "x", "model": model}, setting)
    with pytest.raises(InputError, match=message):
        litho_train._require_memory(p, 10, [1e-7, 1e-7])
    litho_train._require_memory(build_params("litho.train", litho_train.Params, {"dataset": "x"}), 10,
                                [1e-7, 1e-7])  # the paper's model at r = 10 fits
