"""Every recipe command prints one JSON shape, and its text numbers carry their units."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import pytest
from typer.testing import CliRunner

from labflow.cli import app

ROOT = Path(__file__).resolve().parents[2]


def run(*args):
    return CliRunner().invoke(app, [str(a) for a in args], prog_name="labflow")


@pytest.fixture(scope="module")
def lab(tmp_path_factory):
    """A store with a small step wedge and the example AFM scan of its master, ingested."""
    folder = tmp_path_factory.mktemp("lab")
    spec = importlib.util.spec_from_file_location("make_examples", ROOT / "examples" / "make_examples.py")
    examples = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(examples)
    examples.main(folder / "files")
    store = folder / "labstore"
    for args in (["init"], ["layout", "step-wedge", "--set", "patch_px=16", "--set", "gap_px=8"],
                 ["afm", "ingest", folder / "files" / "wedge-scan.gsf"]):
        assert run(*args, "--store", store).exit_code == 0
    return store


def test_afm_register_prints_the_json_every_recipe_command_prints(lab):
    shapes = {}
    for name, args in {
        "afm register": ["afm", "register", "afm_scan:wedge-scan-Height", "--layout", "layout:step-wedge",
                         "--motion", "affine"],
        "layout step-wedge": ["layout", "step-wedge", "--name", "w2",
                              "--set", "patch_px=16", "--set", "gap_px=8"],
        "afm level": ["afm", "level", "afm_scan:wedge-scan-Height", "--step", "plane"],
    }.items():
        result = run(*args, "--store", lab, "--json")
        assert result.exit_code == 0, result.output
        out = json.loads(result.stdout)
        shapes[name] = (sorted(out), sorted(out["run"]), [sorted(o) for o in out["outputs"]])
    assert shapes["afm register"] == shapes["layout step-wedge"] == shapes["afm level"]
    assert shapes["afm register"][0] == ["outputs", "run"]


def test_afm_register_text_numbers_have_units(lab):
    result = run("afm", "register", "afm_scan:wedge-scan-Height", "--layout", "layout:step-wedge",
                 "--motion", "affine", "--store", lab)
    assert result.exit_code == 0, result.output
    assert " s\n" in result.stdout  # the run's wall time
    assert "residual" in result.stdout
    assert "(RMS of the robustly normalised difference, dimensionless)" in result.stdout
    assert "(true / nominal pitch)" in result.stdout


def test_import_bundle_into_a_new_folder_makes_the_store(lab, tmp_path):
    bundle = tmp_path / "wedge.h5"
    assert run("export-bundle", "layout:step-wedge", "-o", bundle, "--store", lab).exit_code == 0
    result = run("import-bundle", bundle, "--store", tmp_path / "other-lab")
    assert result.exit_code == 0, result.output
    assert "created store" in result.stdout and run("show", "layout:step-wedge", "--store",
                                                      tmp_path / "other-lab").exit_code == 0
    bad = tmp_path / "bad.h5"
    bad.write_text("not a bundle")
    refused = run("import-bundle", bad, "--store", tmp_path / "third-lab")
    assert refused.exit_code == 2 and not (tmp_path / "third-lab").exists()


def test_recipes_lists_parameters_with_defaults():
    result = run("recipes")
    assert result.exit_code == 0
    text = result.stdout
    # each recipe, then its parameters: required ones marked, the rest with their defaults and units
    assert "simulate.psf" in text and "distance_m (required)" in text
    assert "wavelengths_m = [6.33e-07]" in text and "material = 'OrmoComp'" in text
    assert "design_wavelength_m = 6.33e-07" in text
