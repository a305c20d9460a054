"""Recipe ``design.imaging`` and ``labflow design imaging``: records, report, checkpoints, refusals."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch
from typer.testing import CliRunner

from labflow.cli import app
from labflow.errors import InputError
from labflow.recipes._runtime.runner import load_recipe_file, run_recipe
from labflow.store import Store

ROOT = Path(__file__).resolve().parents[2]
# a 128 µm lens of f = 2 mm on the 2 µm grid (64² pixels), three channels: a few steps in well under 1 s
TINY = {"aperture_m": 128e-6, "focal_length_m": 2e-3, "channels": 3, "material": "fused silica",
        "sensor_pitch_m": 4e-6, "sensor_px": 9, "levels": 64, "steps": 4, "checkpoint_every": 2}


def invoke(*args):
    return CliRunner().invoke(app, [str(a) for a in args])


@pytest.fixture()
def litho(store: Store):
    """A nearest-upsample litho model record, 1 µm → 500 nm (no weights to train)."""
    return store.put("litho_model", "nearest-r2", {
        "model": "nearest", "config": {"model": {"name": "nearest", "r": 2, "factor": 1}},
        "input_pitch_m": [1e-6, 1e-6], "output_pitch_m": [0.5e-6, 0.5e-6], "upsample_ratio": 2})


@pytest.mark.slow
def test_the_small_recipe_file_designs_and_reports(store):
    name, params = load_recipe_file(ROOT / "recipes" / "imaging_lens_small.toml")
    result = run_recipe(store, name, params, {"steps": 10})
    design, report = result.outputs
    assert design.ref == "design:imaging-lens-small@1" and report.ref == "report:imaging-lens-small.report@1"
    height = design.read("height")
    assert height.shape == (128, 128) and design.arrays["height"].pitch == (2e-6, 2e-6)
    levels = np.arange(256) * design.metadata["extra"]["max_height_m"] / 255
    assert np.abs(height[..., None] - levels.astype(np.float32)).min(-1).max() < 1e-12  # writer levels only
    assert design.read("intensity").shape == (5, 15, 15) and design.read("loss").shape == (10,)
    m = design.metadata["metrics"]
    assert set(m["channels"]) == {"450nm", "500nm", "550nm", "600nm", "650nm"}
    assert m["loss"]["total"] < design.read("loss")[0]  # Adam lowered B.3's loss from the Fresnel start
    designs = report.metadata["metrics"]["designs"]
    assert list(designs) == ["Fresnel (λ0 = 550 nm)", "optimised (conventional grid)"]
    assert designs["Fresnel (λ0 = 550 nm)"]["cst"] > m["cst"]
    page = report.read("html").tobytes().decode()
    assert "Chromatic consistency" in page and "650nm" in page and page.count("data:image/png") == 4
    assert report.parents[-1] == design.id and report.metadata["report_type"] == "imaging_design"


@pytest.mark.slow
def test_through_a_litho_model_all_three_designs_and_a_material_out_of_range(store, litho):
    # OrmoComp's dispersion holds from 589 nm: the 450 nm channel warns, and the report says so
    params = TINY | {"litho": litho.id, "steps": 2, "checkpoint_every": 100, "material": "OrmoComp"}
    with pytest.warns(UserWarning) as caught:
        result = run_recipe(store, "design.imaging", params)
    assert any("valid range" in str(w.message) for w in caught)
    design, conventional, report = result.outputs
    assert any("valid range" in w for w in report.metadata["warnings"])
    assert 'class="warning"' in report.read("html").tobytes().decode()
    assert litho.id in design.parents and design.metadata["extra"]["simulation_pitch_m"] == 0.5e-6
    assert conventional.ref == "design:imaging-lens.conventional@1"
    assert list(report.metadata["metrics"]["designs"]) == [
        "Fresnel (λ0 = 550 nm)", "conventional (nearest upsample)", "fabrication-aware"]
    assert design.read("intensity").shape == (3, 9, 9)


def test_resume_latest_equals_an_uninterrupted_design(store):
    base = TINY | {"report": False}
    whole = run_recipe(store, "design.imaging", base | {"name": "whole"}).outputs[-1]
    run_recipe(store, "design.imaging", base | {"name": "part", "steps": 2})
    assert store.get("design:part.checkpoint@latest").metadata["checkpoint"]["step"] == 2
    resumed = run_recipe(store, "design.imaging", base | {"name": "part", "resume": "latest"}).outputs[-1]
    np.testing.assert_array_equal(resumed.read("height"), whole.read("height"))
    np.testing.assert_allclose(resumed.read("loss"), whole.read("loss"), rtol=1e-6)
    with pytest.raises(InputError, match="other settings .*lr"):
        run_recipe(store, "design.imaging", base | {"name": "part", "resume": "latest", "lr": 0.1})


def test_a_non_finite_loss_stops_keeps_the_checkpoint_and_stores_no_design(store, monkeypatch):
    from labflow.design.imaging import ImagingForward

    real, calls = ImagingForward.loss, []

    def failing(self, heights, target, eps=1e-8):
        calls.append(1)
        terms = real(self, heights, target, eps)
        return terms if len(calls) < 4 else type(terms)(*(t * torch.nan for t in (
            terms.psf, terms.focus, terms.energy_cst, terms.channel_cst, terms.energy)))

    monkeypatch.setattr(ImagingForward, "loss", failing)
    with pytest.raises(InputError, match=r"not finite at step 4; design:imaging-lens.checkpoint@latest "
                                         r"\(step 2\) is kept"):
        run_recipe(store, "design.imaging", TINY | {"steps": 6})
    assert [r.ref for r in store.log()] == ["design:imaging-lens.checkpoint@1"]


def test_cli_designs_and_prints_json(store):
    out = invoke("design", "imaging", "--focal-length", "2mm", "--aperture", "128um", "--sensor-pitch", "4um",
                 "--steps", 2, "--set", "channels=3", "--set", "material='fused silica'",
                 "--set", "sensor_px=9", "--set", "report=false", "--json", "--store", store.root)
    assert out.exit_code == 0, out.output
    data = json.loads(out.stdout)
    assert data["metrics"]["steps"] == 2 and set(data["metrics"]["channels"]) == {"450nm", "550nm", "650nm"}
    out = invoke("design", "imaging", "--focal-length", "2mm", "--aperture", "128um", "--sensor-pitch", "4um",
                 "--steps", 1, "--name", "again", "--set", "channels=3", "--set", "material='fused silica'",
                 "--set", "sensor_px=9", "--set", "report=false", "--store", store.root)
    assert out.exit_code == 0, out.output
    assert out.stdout.startswith("design:again@1") and "L_cst" in out.stdout


@pytest.mark.parametrize(("args", "message"), [
    (("--focal-length", "1mm", "--aperture", "2mm"),
     "use an aperture D <= 0.225 mm or a focal length f >= 8.889 mm"),
    (("--litho", "LITHO", "--set", "simulation_pitch_m=250e-9"), "outputs at 5e-07 m (r = 2)"),
    (("--litho", "LITHO", "--design-pitch", "1.5um"), "not an integer multiple"),
    (("--aperture", "128um", "--set", "sensor_px=8"), "odd number"),
])
def test_refusals_are_one_line_exit_2_and_store_nothing(store, litho, args, message):
    before = [r.id for r in store.log()]
    args = [litho.id if a == "LITHO" else a for a in args]
    out = invoke("design", "imaging", "--focal-length", "2mm", "--aperture", "128um", *args, "--steps", 1,
                 "--set", "material='fused silica'", "--store", store.root)
    assert out.exit_code == 2, out.output
    assert message in out.stderr and len(out.stderr.strip().splitlines()) == 1, out.stderr
    assert "Traceback" not in out.output and [r.id for r in store.log()] == before


def test_the_paper_recipe_file_is_complete_and_valid(monkeypatch):
    """Every key known and every value in range. Its 2 mm aperture at 250 nm is 8000² simulation px,
    some 34 GB by the recipe's estimate: valid on a 128 GB machine, refused in one line on a 24 GB one."""
    from labflow.recipes._runtime import params as recipe_params
    from labflow.recipes._runtime.params import build_params
    from labflow.recipes.design_imaging import Params

    name, params = load_recipe_file(ROOT / "recipes" / "imaging_lens.toml")
    monkeypatch.setattr(recipe_params, "available_memory_bytes", lambda: 24 * 10**9)
    with pytest.raises(InputError, match=r"would need 3\d\.\d GB of memory; this machine has 24(\.0)? GB"):
        build_params(name, Params, params)
    monkeypatch.setattr(recipe_params, "available_memory_bytes", lambda: 128 * 10**9)
    p = build_params(name, Params, params)
    assert name == "design.imaging" and set(params) == set(Params.__dataclass_fields__)
    assert (p.design_pitch_m, p.simulation_pitch_m, p.fresnel_wavelength_m) == (2e-6, 250e-9, 550e-9)
    assert (p.wavelength_min_m, p.wavelength_max_m, p.material, p.optic) == (450e-9, 650e-9, "OrmoComp",
                                                                             "replica")


def test_through_a_measured_contrast_curve_every_height_is_a_level_it_writes(store, shared_data):
    from labflow.design.forward import curve_levels
    from labflow.litho.contrast_curve import fit_contrast_curve

    gray, thickness_um = np.loadtxt(shared_data / "calibration" / "pymoe_calibration_128_levels.csv",
                                    delimiter=",", unpack=True)
    curve = fit_contrast_curve(gray, -thickness_um * 1e-6, n_levels=128)
    cal = store.put("calibration", "dwl-curve", {"calibration_type": "contrast_curve",
                                                 "params": curve.to_dict()})
    design = run_recipe(store, "design.imaging", TINY | {"report": False, "calibration": cal.ref,
                                                         "max_height_m": 1e-6}).outputs[-1]
    written = curve_levels(curve).numpy()
    written = written[written <= 1e-6 * (1 + 1e-9)].astype(np.float32)
    heights = np.unique(design.read("height"))
    assert np.isin(heights, written).all() and len(heights) > 2
    assert cal.id in design.parents
