"""The PSF report page: its figures are real PNGs, its numbers and warnings are on it, imports stay cheap."""

from __future__ import annotations

import base64
import json
import re
import subprocess
import sys

import numpy as np
import pytest

from labflow.capture.compare import compare
from labflow.report.psf_report import Restorations, build


def _gauss(n: int, sigma_px: float) -> np.ndarray:
    y = np.arange(n) - n // 2
    g = np.exp(-(y[:, None] ** 2 + y[None, :] ** 2) / (2 * sigma_px**2))
    return g / g.sum()


def comparison():
    pixel = 4e-6
    meas = {c: _gauss(48, s) for c, s in zip("RGB", (2.5, 2.0, 2.2))}
    sim = {c: _gauss(48, s) for c, s in zip("RGB", (2.0, 1.8, 2.0))}
    return compare(meas, pixel, sim, (pixel, pixel))


@pytest.mark.slow
def test_report_embeds_png_figures_the_metrics_and_flags_warnings():
    rng = np.random.default_rng(0)
    image = lambda: rng.integers(0, 255, (40, 60, 3), dtype=np.uint8)  # noqa: E731
    rest = Restorations(image(), image(), image(), 31.5, 1e-3, (4e-6, 4e-6))
    rep, data = build(comparison(), rest, {"measured": "psf_capture:x@1"},
                      ["channel G: 12 pixels at the white level (saturated core)"], "PSF report")
    page = rep.html()
    pngs = re.findall(r'src="data:image/png;base64,([^"]+)"', page)
    assert len(pngs) == 4                                  # PSFs, MTF, encircled energy, restorations
    for data_uri in pngs:
        png = base64.b64decode(data_uri)
        assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 5000
    assert '<p class="warning">&#9888; channel G: 12 pixels at the white level' in page
    assert "MTF50 difference (measured − simulated)</td><td>cycles/mm" in page
    assert "<script" not in page and not re.search(r"(src|href)=\"(?!data:)", page)   # nothing fetched
    text = json.dumps(data, allow_nan=False)               # strict JSON: undefined values are null
    back = json.loads(text)
    assert back["restoration"]["psnr_measured_vs_simulated_db"] == 31.5
    assert back["channels"]["G"]["mtf50_difference_cy_per_mm"] < 0   # the measured PSF is wider
    assert set(back["consistency"]) == {"measured", "simulated"}


@pytest.mark.slow
def test_report_without_a_scene_says_so():
    rep, data = build(comparison(), None, {}, [], "PSF report")
    assert "No scene capture was given" in rep.html() and data["restoration"] is None


def test_the_cli_does_not_import_matplotlib():
    code = "import sys, labflow.cli; print('matplotlib' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


# ---- measurements that know their limits: a clipped core, a dark frame brighter than the capture ------

@pytest.fixture(scope="module")
def small_lab(tmp_path_factory):
    """A store with a Gaussian simulation and two point-source captures of it: one exposed, one clipped."""
    from labflow.capture.synthetic import SensorModel, psf_scene, render_mosaic, write_dng
    from labflow.recipes._runtime.runner import run_recipe
    from labflow.store import Array, Store
    from tests.recipes.test_report_psf import PIXEL, SIGMA, SIM_PITCH, simulated, truth_on_sensor

    root = tmp_path_factory.mktemp("lab")
    store = Store.create(root / "labstore")
    sim = simulated()
    store.put("simulation", "gauss", {
        "method": "analytic Gaussians", "wavelengths_m": list(SIGMA), "distance_m": 10e-3,
        "pitch_m": [SIM_PITCH, SIM_PITCH]}, {"intensity": Array(sim, "1", pitch=(SIM_PITCH, SIM_PITCH))})
    sensor = SensorModel(vignetting=0.0)
    truth = truth_on_sensor(sim)
    for name, peak, seed in (("spot", 0.8, 1), ("hot", 3.0, 3)):
        write_dng(root / f"{name}.dng", render_mosaic(psf_scene(truth, (128, 128), (64, 64), peak=peak),
                                                      sensor, seed=seed), sensor)
        run_recipe(store, "capture.ingest", {"files": [str(root / f"{name}.dng")], "pitch_m": PIXEL,
                                             "name": name})
    write_dng(root / "lit.dng", render_mosaic(np.full((3, 128, 128), 0.3), sensor, seed=4), sensor)
    run_recipe(store, "capture.ingest", {"files": [str(root / "lit.dng")], "role": "dark", "name": "lit"})
    return root, store


def _report(root, store, measured, *extra):
    from typer.testing import CliRunner

    from labflow.cli import app

    out = root / f"{measured}-{len(extra)}.html"
    return out, CliRunner().invoke(app, ["report", "psf", "--measured", f"psf_capture:{measured}",
                                         "--simulated", "simulation:gauss", "-o", str(out), "--store",
                                         str(store.root), "--set", "crop_px=40", "--json", *extra])


@pytest.mark.slow
def test_a_clipped_psf_core_is_flagged_in_json_and_page_and_refused_with_strict(small_lab):
    root, store = small_lab
    page, result = _report(root, store, "hot")
    assert result.exit_code == 0, result.output
    flagged = [w for w in json.loads(result.stdout)["metrics"]["warnings"] if "saturated core" in w]
    beside = json.loads(page.with_suffix(".json").read_text())
    assert flagged and set(flagged) <= set(beside["warnings"])
    assert "saturated core" in page.read_text(encoding="utf-8")
    before = len(store.log())
    page, strict = _report(root, store, "hot", "--strict")
    lines = [line for line in strict.stderr.splitlines() if line.strip()]
    assert strict.exit_code == 2 and len(lines) == 1
    assert "saturated core" in lines[0] and "(strict)" in lines[0]
    assert not page.exists() and len(store.log()) == before
    page, fine = _report(root, store, "spot", "--strict")
    assert fine.exit_code == 0 and not json.loads(fine.stdout)["metrics"]["warnings"], fine.output


@pytest.mark.slow
def test_a_dark_frame_brighter_than_the_capture_is_refused(small_lab):
    """Before, a lit frame used as the dark reference clipped the capture and still gave a report (exit 0)."""
    root, store = small_lab
    before = len(store.log())
    page, result = _report(root, store, "spot", "--dark", "calibration:lit")
    lines = [line for line in result.stderr.splitlines() if line.strip()]
    assert result.exit_code == 2 and len(lines) == 1 and "dark frame is brighter than the capture" in lines[0]
    assert not page.exists() and len(store.log()) == before


def _panels(fig):
    from labflow.report.figures import panels, pyplot

    shown = panels(fig)
    norms = [im.norm for ax in fig.axes for im in ax.get_images()]
    pyplot().close(fig)
    return shown, norms


def test_each_psf_has_a_scale_bar_and_measured_and_simulated_of_a_channel_share_one_colour_bar():
    from labflow.report.psf_report import psf_figure

    shown, norms = _panels(psf_figure(comparison()))
    assert len(shown) == 6 and all(p["kind"] == "field" for p in shown)
    assert [p["colour_key"] for p in shown] == ["energy per pixel (channel peak = 1)"] * 6
    assert {p["scale_bar"] for p in shown} == {"50 µm"}              # 0.3 × 48 pixels of 4 µm = 57.6 µm
    measured, simulated = norms[:3], norms[3:]                       # row by row: R, G, B each
    assert all(m is s and (m.vmin, m.vmax) == (0.0, 1.0) for m, s in zip(measured, simulated))


def test_the_restorations_are_pictures_with_scale_bars():
    from labflow.report.psf_report import Restorations, restoration_figure

    image = np.random.default_rng(1).integers(0, 255, (40, 60, 3), dtype=np.uint8)
    shown, _ = _panels(restoration_figure(Restorations(image, image, image, 30.0, 1e-3, (4e-6, 4e-6))))
    assert [(p["kind"], p["scale_bar"]) for p in shown] == [("picture", "50 µm")] * 3  # 0.3 × 240 µm
