"""report.psf end to end: synthetic DNG captures of a known PSF, ingested, compared with its simulation."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap

import numpy as np
import pytest
from typer.testing import CliRunner

from labflow.capture.compare import pixel_integrate
from labflow.capture.synthetic import SensorModel, psf_scene, render_mosaic, write_dng
from labflow.cli import app
from labflow.compat import tomllib
from labflow.errors import InputError
from labflow.recipes._runtime.params import build_params
from labflow.recipes._runtime.runner import run_recipe
from labflow.store import Array, Store
from tests.conftest import EXACT_MALLOC

SIM_PITCH, PIXEL, N = 1e-6, 4e-6, 40
SIGMA = {450e-9: 7e-6, 550e-9: 6e-6, 650e-9: 8e-6}   # Gaussian PSF per wavelength, metres


def simulated() -> np.ndarray:
    x = (np.arange(240) + 0.5) * SIM_PITCH - 120e-6
    r2 = x[:, None] ** 2 + x[None, :] ** 2
    stack = np.stack([np.exp(-r2 / (2 * s**2)) for s in SIGMA.values()])
    return (stack / stack.sum(axis=(1, 2), keepdims=True)).astype(np.float32)


def truth_on_sensor(sim: np.ndarray) -> np.ndarray:
    """The simulated PSF itself, integrated over the sensor's pixels 0.3 px off a pixel centre (R, G, B)."""
    offset = 120e-6 - (N // 2 + 0.5 + 0.3) * PIXEL
    rgb = sim[[2, 1, 0]]                                  # 650 nm is R, 450 nm is B
    return pixel_integrate(rgb, (SIM_PITCH,) * 2, (N, N), (PIXEL, PIXEL), (offset, offset))


def ingest(store, path, **params):
    (rec,) = run_recipe(store, "capture.ingest", {"files": [str(path)], **params}).outputs
    return rec


@pytest.fixture(scope="module")
def lab(tmp_path_factory):
    """A store with the simulation, a point-source capture and a scene capture of the same PSF."""
    root = tmp_path_factory.mktemp("lab")
    store = Store.create(root / "labstore")
    sim = simulated()
    sim_rec = store.put("simulation", "gauss", {
        "method": "analytic Gaussians", "wavelengths_m": list(SIGMA), "distance_m": 10e-3,
        "pitch_m": [SIM_PITCH, SIM_PITCH]}, {"intensity": Array(sim, "1", pitch=(SIM_PITCH, SIM_PITCH))})
    truth = truth_on_sensor(sim)
    sensor = SensorModel(vignetting=0.0)
    spot = render_mosaic(psf_scene(truth, (128, 128), (64, 64)), sensor, seed=1)
    write_dng(root / "spot.dng", spot, sensor)
    y, x = np.indices((128, 128)) - 63.5
    chart = 0.1 + 0.6 * (np.cos(np.arctan2(y, x) * 16) > 0)
    from scipy.signal import fftconvolve

    scene = np.stack([fftconvolve(chart, p / p.sum(), mode="same") for p in truth])
    write_dng(root / "star.dng", render_mosaic(np.clip(scene, 0, 1), sensor, seed=2), sensor)
    spot = ingest(store, root / "spot.dng", pitch_m=PIXEL, name="spot")
    star = ingest(store, root / "star.dng", pitch_m=PIXEL, name="star")
    result = CliRunner().invoke(app, [
        "report", "psf", "--measured", "psf_capture:spot", "--simulated", "simulation:gauss", "--scene",
        "psf_capture:star", "-o", str(root / "psf.html"), "--store", str(store.root), "--set", f"crop_px={N}",
        "--json"])
    assert result.exit_code == 0, result.output
    printed = json.loads(result.stdout)
    return {"root": root, "store": store, "sim": sim_rec, "spot": spot, "star": star, "sensor": sensor,
            "truth": truth, "printed": printed, "report": store.get(printed["output"]["id"])}


@pytest.mark.slow
def test_a_capture_of_the_simulated_psf_agrees_with_it(lab):
    rec = lab["report"]
    m = rec.metadata["metrics"]
    assert rec.kind == "report" and set(m["channels"]) == {"R", "G", "B"}
    for name, c in m["channels"].items():
        # the capture is the simulation itself plus shot and read noise, both through the same pixel
        # integration and Bayer sampling: measured NCC 0.9999, peak ratio 0.99-1.00, MTF50 within 0.1 %
        assert c["ncc"] > 0.999, name
        assert abs(c["mtf50_difference_cy_per_mm"]) < 0.01 * c["mtf50_simulated_cy_per_mm"], name
        assert c["peak_ratio"] == pytest.approx(1, abs=0.03), name
        assert c["simulated_energy_in_window"] > 0.99
    # the two restorations agree far better than a restoration with a PSF 1.5 px (rms) too wide does
    # (measured 44.5 dB against 17.8 dB)
    from scipy.ndimage import gaussian_filter

    from labflow.capture.deconvolve import psnr, wiener_rgb
    from labflow.capture.linear import linear_rgb
    from labflow.capture.raw import frame_from_metadata

    star = lab["star"]
    rgb = linear_rgb(frame_from_metadata(star.metadata, star.read("image")))
    measured = np.clip(wiener_rgb(rgb, rec.read("psf_measured"), 1e-3), 0, 1)
    wide = np.stack([gaussian_filter(p, 1.5) for p in rec.read("psf_simulated")])
    wrong = psnr(measured, np.clip(wiener_rgb(rgb, wide, 1e-3), 0, 1))
    agreed = m["restoration"]["psnr_measured_vs_simulated_db"]
    assert agreed > wrong + 15, (agreed, wrong)
    assert m["warnings"] == []
    page = rec.read("html").tobytes().decode()
    assert page.count("data:image/png;base64,") == 4 and "Fig. S6" in page
    assert set(rec.parents) == {lab["spot"].id, lab["sim"].id, lab["star"].id}
    assert rec.metadata["inputs"] == {"measured": lab["spot"].id, "simulated": lab["sim"].id,
                                      "scene": lab["star"].id}


@pytest.mark.slow
def test_a_saturated_core_is_flagged_in_the_record_and_the_page(lab):
    root, store, sensor = lab["root"], lab["store"], lab["sensor"]
    write_dng(root / "hot.dng", render_mosaic(psf_scene(lab["truth"], (128, 128), (64, 64), peak=3.0),
                                              sensor, seed=3), sensor)
    hot = ingest(store, root / "hot.dng", pitch_m=PIXEL, name="hot")
    (rec,) = run_recipe(store, "report.psf", {"measured": hot.id, "simulated": lab["sim"].id,
                                              "crop_px": N}).outputs
    flagged = [w for w in rec.metadata["warnings"] if "saturated core" in w]
    assert flagged and rec.metadata["metrics"]["extraction"]["saturated_pixels"]["G"] > 0
    assert "&#9888; channel G:" in rec.read("html").tobytes().decode()


def test_no_point_source_and_mismatched_references_are_one_line_errors(lab):
    root, store, sensor = lab["root"], lab["store"], lab["sensor"]
    write_dng(root / "dark.dng", render_mosaic(np.full((3, 128, 128), 0.05), sensor, seed=4), sensor)
    flat = ingest(store, root / "dark.dng", pitch_m=PIXEL, name="flat")
    before = len(store.log())
    with pytest.raises(InputError, match="no point source found"):
        run_recipe(store, "report.psf", {"measured": flat.id, "simulated": lab["sim"].id, "crop_px": N})
    cli = CliRunner().invoke(app, ["report", "psf", "--measured", flat.id, "--simulated", lab["sim"].id,
                                   "-o", str(root / "flat.html"), "--store", str(store.root)])
    lines = [line for line in cli.stderr.splitlines() if line.strip()]   # (the progress bar leaves a blank)
    assert cli.exit_code == 2 and len(lines) == 1 and "no point source found" in lines[0]
    assert not (root / "flat.html").exists()
    write_dng(root / "white.dng", render_mosaic(np.full((3, 64, 96), 0.5), sensor, seed=5), sensor)
    white = ingest(store, root / "white.dng", role="white", name="white-small")
    with pytest.raises(InputError, match=r"spot@1: white reference is 64x96 but the capture .* is 128x128"):
        run_recipe(store, "report.psf", {"measured": lab["spot"].id, "simulated": lab["sim"].id,
                                         "white": white.id})
    other = ingest(store, root / "star.dng", pitch_m=5e-6, name="star-other-camera")
    with pytest.raises(InputError, match=r"scene psf_capture:star-other-camera@1 has pixels of \[5e-06"):
        run_recipe(store, "report.psf", {"measured": lab["spot"].id, "simulated": lab["sim"].id,
                                         "scene": other.id})
    with pytest.raises(InputError, match="is a white_reference, not a dark_reference"):
        run_recipe(store, "report.psf", {"measured": lab["spot"].id, "simulated": lab["sim"].id,
                                         "dark": white.id})
    assert len(store.log()) == before + 4               # two ingests and their runs; no report


@pytest.mark.slow
def test_cli_wrote_the_page_and_its_json_and_lineage_reaches_the_inputs(lab):
    root, store, printed = lab["root"], str(lab["store"].root), lab["printed"]
    data = json.loads((root / "psf.json").read_text())
    assert printed["json"] == str(root / "psf.json") and data["record"] == printed["output"]["id"]
    assert data["channels"] == printed["metrics"]["channels"]
    assert (root / "psf.html").read_bytes() == lab["report"].read("html").tobytes()
    runner = CliRunner()
    lineage = json.loads(runner.invoke(app, ["lineage", data["record"], "--store", store, "--json"]).stdout)
    assert {p["ref"] for p in lineage["parents"]} == {"psf_capture:spot@1", "simulation:gauss@1",
                                                     "psf_capture:star@1"}
    again = runner.invoke(app, ["report", "write", data["record"], "-o", str(root / "again.html"),
                                "--store", store])
    assert again.exit_code == 0 and (root / "again.html").read_bytes() == (root / "psf.html").read_bytes()
    assert json.loads((root / "again.json").read_text()) == data
    reports = len(lab["store"].log(kind="report"))
    bad = runner.invoke(app, ["report", "psf", "--measured", "psf_capture:spot", "--simulated",
                              "simulation:gauss", "-o", str(root / "x.json"), "--store", store])
    assert bad.exit_code == 2 and "give the HTML file's name" in bad.stderr
    assert len(lab["store"].log(kind="report")) == reports   # refused before any work


CHILD = textwrap.dedent("""
    import json, resource, sys
    import numpy as np
    from labflow.recipes._runtime.runner import run_recipe
    from labflow.store import Store

    root, headroom, shape = sys.argv[1], int(sys.argv[2]), tuple(json.loads(sys.argv[3]))
    store = Store.open(root)
    params = {"measured": "psf_capture:spot", "crop_px": int(sys.argv[4])}
    # the same report on the small simulation first (imports, FFT plans, the page's figures); the
    # limit then says the big run holds less than the headroom above that run's peak address space
    small = run_recipe(store, "report.psf", {**params, "simulated": "simulation:gauss", "name": "small"})

    def vm(key):
        return next(int(l.split()[1]) * 1024 for l in open("/proc/self/status") if l.startswith(key))

    hard = resource.getrlimit(resource.RLIMIT_AS)[1]
    resource.setrlimit(resource.RLIMIT_AS, (vm("VmPeak:") + headroom, hard))
    try:
        np.ones(shape, np.float32)  # what the in-memory recipe read first: the whole intensity
        sys.exit("the limit does not bind: the simulation fits")
    except MemoryError:
        pass
    big = run_recipe(store, "report.psf", {**params, "simulated": "simulation:big", "name": "big"})
    print(json.dumps({"small": small.outputs[0].id, "big": big.outputs[0].id}))
""")


@pytest.mark.slow  # ~15 s: a fresh interpreter and a 200 MB simulation read in tiles
def test_a_simulation_three_times_the_memory_limit_is_compared_as_the_small_one(lab):
    """The Gaussians of ``simulation:gauss`` on a 4096-cell canvas: the report must be the same."""
    store, headroom, side = lab["store"], 64 << 20, 4096
    sim = simulated()
    corner = (1900, 2117)
    with store.writer("simulation", "big", {**lab["sim"].metadata}) as w:
        sink = w.create_array("intensity", (len(SIGMA), side, side), np.float32, "1",
                              pitch=(SIM_PITCH, SIM_PITCH))
        for y in range(0, side, 512):
            strip = np.zeros((len(SIGMA), 512, side), np.float32)
            rows = slice(max(corner[0], y), min(corner[0] + sim.shape[1], y + 512))
            if rows.stop > rows.start:
                strip[:, rows.start - y:rows.stop - y, corner[1]:corner[1] + sim.shape[2]] = \
                    sim[:, rows.start - corner[0]:rows.stop - corner[0]]
            sink[:, y:y + 512] = strip
    assert 4 * len(SIGMA) * side**2 >= 3 * headroom
    child = subprocess.run([sys.executable, "-c", CHILD, str(store.root), str(headroom),
                            json.dumps([len(SIGMA), side, side]), str(N)], capture_output=True, text=True,
                           timeout=300, env={**os.environ, "OMP_NUM_THREADS": "1", **EXACT_MALLOC})
    assert child.returncode == 0, child.stderr[-3000:]
    ids = json.loads(child.stdout.strip().splitlines()[-1])
    small, big = (store.get(ids[k]).metadata["metrics"]["channels"] for k in ("small", "big"))
    for name, c in small.items():
        for key in ("ncc", "peak_ratio", "mtf50_simulated_cy_per_mm", "simulated_energy_in_window"):
            assert big[name][key] == pytest.approx(c[key], rel=1e-6), (name, key)
    np.testing.assert_allclose(store.get(ids["big"]).read("psf_simulated"),
                               store.get(ids["small"]).read("psf_simulated"), rtol=1e-6, atol=1e-12)


def test_the_recipe_file_names_valid_parameters():
    from pathlib import Path

    doc = tomllib.loads((Path(__file__).resolve().parents[2] / "recipes" / "psf_report.toml").read_text())
    assert doc["recipe"] == "report.psf"
    params = build_params("report.psf", __import__("labflow.recipes.report_psf", fromlist=["Params"]).Params,
                          doc["params"])
    assert params.measured.startswith("psf_capture:") and params.simulated.startswith("simulation:")


def test_the_default_crop_holds_the_simulated_energy(lab):
    """crop_px = 0: the smallest even square (with a pixel of margin) holding 99.5 % of each channel's
    simulated energy; a capture smaller than that is cropped whole, with a warning saying so."""
    from scipy.special import erf

    from labflow.capture.compare import Cells
    from labflow.capture.psf_window import crop_for_energy, energy_side_cells

    (rec,) = run_recipe(lab["store"], "report.psf", {"measured": "psf_capture:spot",
                                                     "simulated": "simulation:gauss", "name": "auto"}).outputs
    extraction = rec.metadata["metrics"]["extraction"]
    # the widest Gaussian, sigma 8 um: a square of half-side a holds erf(a / (sigma sqrt 2))^2
    half = next(a for a in np.arange(0.5, 60) * SIM_PITCH if erf(a / (8e-6 * np.sqrt(2))) ** 2 >= 0.995)
    side_cells = round(2 * half / SIM_PITCH)  # odd: 2 h + 1 cells about the centre cell
    assert energy_side_cells(Cells.of(simulated()[2])) == side_cells
    assert extraction["crop_px"] == 2 * int(np.ceil(side_cells * SIM_PITCH / (2 * PIXEL))) + 2
    assert extraction["crop_rule"].startswith("99.5 %")
    assert not any("energy" in w for w in rec.metadata["warnings"])
    side, warning = crop_for_energy([Cells.of(simulated()[2])], SIM_PITCH, PIXEL, 10)
    assert side == 10 and warning is not None and "larger than the capture's 10 px" in warning
