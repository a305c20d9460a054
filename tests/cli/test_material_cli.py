"""A material from a CSV of measured n(λ): fitted, stored as a calibration, usable by recipes."""

from __future__ import annotations

import json
from pathlib import Path

import jsonschema
import numpy as np
import pytest
from typer.testing import CliRunner

from labflow.cli import app
from labflow.store import Store

ROOT = Path(__file__).resolve().parents[2]


def malitson(lam_um):
    """Fused silica, Malitson, J. Opt. Soc. Am. 55, 1205 (1965), the published Sellmeier form."""
    l2 = lam_um**2
    return np.sqrt(1 + 0.6961663 * l2 / (l2 - 0.0684043**2) + 0.4079426 * l2 / (l2 - 0.1162414**2)
                   + 0.8974794 * l2 / (l2 - 9.896161**2))


def test_measured_csv_becomes_a_material_recipes_can_use(tmp_path):
    lam_nm = np.linspace(400, 1000, 13)
    csv = tmp_path / "silica.csv"
    csv.write_text("wavelength_nm,n\n" + "".join(f"{w:.1f},{malitson(w / 1e3):.6f}\n" for w in lam_nm))
    store = Store.create(tmp_path / "labstore")
    recipe = tmp_path / "m.toml"
    recipe.write_text(f'recipe = "calibrate.material"\n[params]\n'
                      f'file = "{csv}"\nname = "silica"\nmodel = "sellmeier"\n')
    out = CliRunner().invoke(app, ["run", str(recipe), "--store", str(store.root), "--json"])
    assert out.exit_code == 0, out.output
    rec = store.get("calibration:silica")
    # the data are a 3-term Sellmeier rounded to 6 digits: the fit must reach the rounding, 5e-7
    assert rec.metadata["quality"]["rms_residual"] < 2e-6
    from labflow.recipes._runtime.inputs import material_from_record
    model = material_from_record(rec)
    assert float(model.n(587.6e-9)) == pytest.approx(1.4585, abs=1e-4)  # Malitson's n_d
    np.testing.assert_allclose(rec.read("n_fitted"), rec.read("n_measured"), atol=5e-6)
    assert rec.arrays["wavelength_m"].units == "m"
    lens = CliRunner().invoke(app, ["run", "recipes/fresnel_lens.toml",
                                    "--set", 'material="calibration:silica"', "--set", "diameter_m=1e-4",
                                    "--store", str(store.root), "--json"])
    assert lens.exit_code == 0, lens.output
    design = store.get(json.loads(lens.stdout)["outputs"][0]["id"])
    assert design.parents == (rec.id,)
    # the 2 pi height is lambda / (n - 1) at the design wavelength: 633 nm / 0.4570
    assert design.read("height").max() == pytest.approx(633e-9 / (float(model.n(633e-9)) - 1), rel=1e-2)


def test_bad_csv_is_refused(tmp_path):
    csv = tmp_path / "bad.csv"
    csv.write_text("colour,n\nred,1.5\n")
    store = Store.create(tmp_path / "labstore")
    recipe = tmp_path / "m.toml"
    recipe.write_text(f'recipe = "calibrate.material"\n[params]\nfile = "{csv}"\nname = "x"\n')
    out = CliRunner().invoke(app, ["run", str(recipe), "--store", str(store.root)])
    assert out.exit_code == 2 and "wavelength" in out.stderr and store.log() == []


@pytest.mark.parametrize("content", [b"\x89PNG\r\n\x1a\n\x00\x00\x00\rIHDR\xff\xfe",
                                     b"wavelength_nm,n\n\x00\x00\n"], ids=["png", "nul-bytes"])
def test_a_binary_file_given_as_the_csv_is_one_line_exit_2(tmp_path, content):
    image = tmp_path / "design.png"
    image.write_bytes(content)
    store = Store.create(tmp_path / "labstore")
    out = CliRunner().invoke(app, ["calibrate", "material", str(image), "--name", "x",
                                   "--store", str(store.root)])
    assert out.exit_code == 2, out.output
    assert out.stderr.count("\n") == 1 and "is not a text file" in out.stderr
    assert "wavelength_nm,n" in out.stderr
    assert "Traceback" not in out.output and store.log() == []


def test_the_calibration_is_written_as_a_typed_material_and_reads_back_the_same(tmp_path):
    from labflow.recipes._runtime.runner import run_recipe
    from labflow.records import Material

    csv = tmp_path / "m.csv"
    csv.write_text("wavelength_um,n\n" + "".join(f"{w},{malitson(w):.6f}\n" for w in (0.45, 0.55, 0.65, 0.8)))
    (rec,) = run_recipe(Store.create(tmp_path / "labstore"), "calibrate.material",
                        {"file": str(csv), "name": "silica", "terms": 2}).outputs
    schema = json.loads((ROOT / "data_schema" / "calibration.v1.json").read_text())
    jsonschema.Draft202012Validator(schema).validate(rec.metadata)
    typed = Material.from_record(rec)
    assert typed.to_metadata() == rec.metadata and typed.description == f"{typed.quality['method']} of m.csv"
    assert typed.quality is not None and typed.quality["n_points"] == 4
    lam = rec.read("wavelength_m")
    assert rec.arrays["wavelength_m"].units == "m"
    assert typed.params["valid_range"] == [lam.min(), lam.max()]  # metres, as the stored wavelengths
    assert typed.params["valid_range"] == pytest.approx([0.45e-6, 0.8e-6], rel=1e-12)
    np.testing.assert_allclose(typed.material().n(lam), rec.read("n_fitted"), rtol=1e-12)  # the stored fit
    np.testing.assert_allclose(rec.read("n_fitted"), malitson(lam / 1e-6), atol=5e-4)
