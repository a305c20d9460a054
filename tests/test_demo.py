"""`labflow demo` runs the loop end to end: its focus is the Airy pattern, its litho models beat nearest
upsampling on a held-out scan, its hologram designs cross-evaluate as Table S2, its capture is reported."""

from __future__ import annotations

import json
import math

import pytest
from typer.testing import CliRunner

from labflow.cli import app
from labflow.store import Store


@pytest.mark.slow
def test_demo_runs_the_loop_and_its_focus_is_airy(tmp_path, monkeypatch):
    result = CliRunner().invoke(app, ["demo", "--store", str(tmp_path / "demo"), "--json"])
    assert result.exit_code == 0, result.output
    out = json.loads(result.stdout)
    assert out["store"] == str(tmp_path / "demo")  # --store DIR makes DIR the store
    store = Store.open(tmp_path / "demo")
    # progress and every file written, on stderr
    assert "step 6 of 6" in result.stderr and f"wrote {out['report']}" in result.stderr
    assert f"wrote {tmp_path / 'demo' / 'demo' / 'step-wedge-scan.gsf'}" in result.stderr
    kinds = [r.kind for r in store.log()]
    assert {"design", "layout", "simulation", "run"} <= set(kinds)
    assert out["verified"] and store.verify()
    report = (tmp_path / "demo" / "demo" / "report.html").read_text()
    assert "<img" in report and "RMS height error on the test scan (nm)" in report
    check = out["airy_check"]
    # first dark ring of a uniformly lit circular aperture at its focus: 1.22 lambda f / D; the
    # 1 um sampling and 1024-level quantisation keep it within 2 % (measured: 0.3 %)
    assert check["first_zero_m"] == pytest.approx(check["airy_first_zero_m"], rel=0.02)
    # the step wedge: the curve recovered through ingest, levelling and registration matches the
    # synthetic truth to a few nm over 0..1.2 um (3 nm pixel noise, patches of 16 px eroded)
    assert out["contrast_curve_error_rms_m"] < 5e-9
    assert out["registration_ncc"] > 0.7  # gray vs a nonlinear depth: not 1 even when aligned
    # on the test scan (it neither trained the models nor chose their epoch) both litho models beat
    # nearest upsampling on height and on shape (each crop's mean removed) by more than 2x; measured
    # over four layout seeds (7, 8, 9, 11), errors are 0.15..0.18x nearest's raw, 0.23..0.27x piston-free
    for m in (out["litho_metrics"], out["physical_litho_metrics"]):
        for key in ("test_rmse_nm", "test_rmse_piston_free_nm"):
            assert m[key] < 0.5 * m[f"nearest_{key}"], (key, m)
    assert "physical model" in report and "nearest-neighbour upsampling" in report
    assert {"afm_scan", "calibration", "dataset", "litho_model"} <= set(kinds)
    # the hologram designed through each litho model, evaluated under each model and the truth
    table = out["hologram"]["table"]
    models = ["nearest", "physical", "neural"]
    assert table["columns"] == models and table["rows"] == [*models, "truth"]
    psnr = {(r, c): v for r, row in zip(table["rows"], table["psnr_db"])
            for c, v in zip(table["columns"], row)}
    assert all(math.isfinite(v) for v in psnr.values()) and "evaluated under" in report
    # each design scores best under the model it was designed through (Table S2's diagonal): what it
    # optimised. Margin over the next model, measured over four layout seeds: 4.3..26 dB
    for c in models:
        assert all(psnr[c, c] > psnr[r, c] + 2 for r in models if r != c), (c, table)
    # under the synthetic fabrication itself the design through the neural model is the best (the
    # paper's Table S2 pattern): measured 3.3..11 dB above the physical one's and 11..13 dB above the
    # nearest one's over the four seeds. (The physical design is not robustly better than the
    # nearest one there: 6.5, -0.1, 9.5 and 5.5 dB.)
    assert all(psnr["truth", "neural"] > psnr["truth", c] + 1 for c in ("nearest", "physical")), table
    for name, rid in out["hologram"]["designs"].items():
        design = store.get(rid)
        assert design.kind == "design" and store.get(f"litho_model:demo-{name}").id in design.parents
    # the lens layout was made through the measured curve: its error is at most half a level's step
    layout, cal = store.get("layout:demo-lens@latest"), store.get("calibration:contrast-demo-wedge")
    assert cal.id in layout.parents and "level_height_m" not in layout.metadata
    assert layout.metadata["extra"]["quantisation_max_m"] <= cal.read("quantisation_error_m").max() + 1e-12
    # a design deeper than the calibrated curve reaches is refused, and nothing is stored
    from labflow.errors import InputError
    from labflow.recipes._runtime.runner import run_recipe
    (deep,) = run_recipe(store, "design.fresnel-lens", {"name": "ir-lens", "design_wavelength_m": 1.55e-6,
                                                        "diameter_m": 1e-4}).outputs
    before = len(store.log())
    with pytest.raises(InputError, match=r"needs 3\.\d+ µm of depth but .* reaches 1\.\d+ µm"):
        run_recipe(store, "layout.from-design", {"design": deep.id, "calibration": cal.id})
    assert len(store.log()) == before
    sim = store.get("simulation:demo-lens@latest")
    assert [r.kind for r in store.produced_by(sim.id)] == ["run"]
    # the photographed lens: its measured PSF against the simulation, one report page and its JSON
    psf = out["psf_report"]
    page = tmp_path / "demo" / "demo" / "psf-report.html"
    data = json.loads((tmp_path / "demo" / "demo" / "psf-report.json").read_text())
    assert psf["html"] == str(page) and page.read_text().count("data:image/png;base64,") == 4
    g = data["channels"]["G"]
    # the synthetic fabricated lens adds 1.5 um rms scatter to the simulated focus (core sigma ~4.6 um
    # with the pixel): the peak drops by sigma^2 / (sigma^2 + 1.5^2) ~ 0.9 (measured 0.93), the shape stays
    assert 0.85 < g["peak_ratio"] < 0.98 and g["mtf50_difference_cy_per_mm"] < 0 and g["ncc"] > 0.99
    # the scene restored with the measured and with the simulated PSF agree: measured 29.8 dB with the
    # crop that holds 99.5 % of the simulated energy (214 px), above 30 dB with the former fixed 128 px
    # crop, which cut the defocused channels' halo (the wider crop lets more sensor noise into the filter)
    assert data["restoration"]["psnr_measured_vs_simulated_db"] > 29
    assert data["extraction"]["crop_px"] == 214 and not data["warnings"]
    refs, todo = set(), [store.lineage(psf["record"])]
    while todo:
        node = todo.pop()
        refs.add(node["record"].ref)
        todo += node["parents"]
    assert {"simulation:demo-lens@1", "psf_capture:demo-spot@1", "layout:demo-wedge@1"} <= refs
    # the demo ends by handing the lens to the writer: a package read back pixel-identical
    assert out["handoff"]["verified"] and "pixel-identical to layout:demo-lens" in out["handoff"]["verdict"]
    assert store.get(out["handoff"]["record"]).parents == (layout.id,)
    # the README's capture steps run as written on the demo's DNG files (its first line is this demo)
    from tests.test_readme import readme_block, run_as_written

    first, *steps = readme_block("capture")
    assert first.startswith("labflow demo --store demo-lab")
    (tmp_path / "readme").mkdir()
    (tmp_path / "readme" / "demo-lab").symlink_to(tmp_path / "demo")
    run_as_written(steps, tmp_path / "readme", monkeypatch)
    assert (tmp_path / "readme" / "psf-report.html").stat().st_size > 10_000
    assert store.get("report:demo-lens@latest").parents
    assert (tmp_path / "readme" / "demo-report.html").exists()
    again = CliRunner().invoke(app, ["demo", "--store", str(tmp_path / "demo")])
    assert again.exit_code == 2 and "not empty" in again.stderr
