"""``labflow demo``: the lab's loop on synthesised data, in a new store, with an HTML report.

1. Calibration: a step wedge is "written" through a known contrast curve and proximity blur, its
   master "scanned" by an AFM (rotated, scaled, tilted, noisy), and the scan file ingested,
   levelled, registered to the layout and turned into a contrast curve, compared with the truth.
2. Design: the replica polymer's dispersion is fitted to a synthetic ellipsometer table, a Fresnel
   lens is designed in it, turned into writer gray levels through that measured curve, and the PSF
   of the replica it writes is simulated at three wavelengths (450, 550, 650 nm) by band-limited
   angular-spectrum propagation (the focus at the design wavelength is checked against Airy).
3. Litho model: random layouts are "fabricated" and "scanned" at twice the layout resolution,
   registered, cut into a pair data set, and a small neural litho model (Table S1) is trained on it
   and compared with nearest-neighbour upsampling on held-out scans.
4. Capture and compare: the "fabricated" lens (its simulated PSF with a little scatter added) is
   photographed as a point source and as a test chart on a synthetic Bayer sensor, written as DNG
   files, ingested, and its measured PSF reported against the simulated one (``report.psf``).

4. Handoff: the lens layout is exported as a writer package (GDS with 1 mm cells and a 16-bit
   TIFF, manifest and preview) and verified pixel for pixel by reading it back.

Every step is a recipe, so the store holds the ``run`` records and the lineage a real experiment
would have. Synthetic truths come from :mod:`labflow.synthetic`.
"""

from __future__ import annotations

import datetime as dt
import math
import warnings
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from labflow.errors import StoreError

FOCAL_LENGTH_M = 10e-3
DIAMETER_M = 0.5e-3
WAVELENGTHS_M = (450e-9, 550e-9, 650e-9)  # blue, green, red: inside the replica polymer's measured range
DESIGN_WAVELENGTH_M = 550e-9  # a 2 pi step, 1.06 um, within the 1.2 um the resist reaches
POLYMER_CAUCHY = (1.505, 0.0042)  # the synthetic replica polymer: n = A + B / (lambda / 1 um)^2
POLYMER_RANGE_M = (400e-9, 1000e-9)  # where its synthetic ellipsometer table was "measured"
WRITER_PITCH_M = 1e-6
LEVELS = 1024
BLUR_SIGMA_M = 0.8e-6
SENSOR_PITCH_M = 4e-6
SCATTER_SIGMA_M = 1.5e-6   # the fabricated lens's extra blur (surface roughness) in the synthetic truth


class _Demo:
    """The demo's store, the folder of its other files (``<store>/demo``), and a runner that reports each step."""

    def __init__(self, store: Path, say: Callable[[str], Any]) -> None:
        from labflow.store import Store

        self.say = say
        self.store = Store.create(store)
        self.root = self.store.root / "demo"  # inputs, report and bundle, beside the records
        self.root.mkdir()
        say(f"made store {self.store.root}")

    def wrote(self, path: Path) -> Path:
        self.say(f"wrote {path}")
        return path

    def run(self, name: str, params: dict[str, Any]):
        from labflow.optics import SamplingWarning
        from labflow.recipes.runner import run_recipe

        with warnings.catch_warnings():
            warnings.simplefilter("ignore", SamplingWarning)  # windows are sized for what is shown
            result = run_recipe(self.store, name, params)
        self.say(f"{result.run.ref}: " + ", ".join(r.ref for r in result.outputs))
        return result.outputs


def _material(demo: _Demo):
    """The replica polymer's n(λ), fitted to a synthetic ellipsometer table as a lab measures its lot."""
    lam = np.linspace(*POLYMER_RANGE_M, 13)
    n = POLYMER_CAUCHY[0] + POLYMER_CAUCHY[1] / (lam / 1e-6) ** 2
    path = demo.wrote(demo.root / "replica-polymer-n.csv")
    path.write_text("# synthetic ellipsometer table of the cured replica polymer\nwavelength_nm,n\n"
                    + "".join(f"{w * 1e9:.1f},{v:.5f}\n" for w, v in zip(lam, n)))
    (material,) = demo.run("calibrate.material", {"file": str(path), "name": "demo-replica-polymer",
                                                  "model": "cauchy", "terms": 2})
    return material


def _lens(demo: _Demo, curve) -> dict[str, Any]:
    from labflow.capture.psf import centroid, first_minimum_radius, radial_profile

    material = _material(demo)
    (design,) = demo.run("design.fresnel-lens", {
        "name": "demo-lens", "focal_length_m": FOCAL_LENGTH_M, "diameter_m": DIAMETER_M,
        "design_wavelength_m": DESIGN_WAVELENGTH_M, "window_m": 2 * DIAMETER_M,
        "pitch_m": WRITER_PITCH_M, "material": material.ref})
    (layout,) = demo.run("layout.from-design", {"design": design.id, "calibration": curve.id})
    (sim,) = demo.run("simulate.psf", {"layout": layout.id, "distance_m": FOCAL_LENGTH_M,
                                       "wavelengths_m": list(WAVELENGTHS_M), "material": material.ref,
                                       "aperture_diameter_m": DIAMETER_M})
    psf = sim.read("intensity")
    pitch = sim.arrays["intensity"].pitch[0]
    checks = []
    for lam, image in zip(WAVELENGTHS_M, psf, strict=True):
        r, prof = radial_profile(image, pitch, centroid(image))
        checks.append({"wavelength_m": lam, "peak": float(image.max()),
                       "first_zero_m": first_minimum_radius(r, prof),
                       "airy_first_zero_m": 1.22 * lam * FOCAL_LENGTH_M / DIAMETER_M,
                       "focal_length_m": FOCAL_LENGTH_M * DESIGN_WAVELENGTH_M / lam})
    return {"design": design, "layout": layout, "simulation": sim, "psf_checks": checks}


def _calibration(demo: _Demo) -> dict[str, Any]:
    from labflow.io.afm.gsf_writer import write_gsf
    from labflow.synthetic import ContrastTruth, afm_scan, fabricate

    truth = ContrastTruth()
    (wedge,) = demo.run("layout.step-wedge", {"name": "demo-wedge", "pitch_m": WRITER_PITCH_M,
                                              "levels": LEVELS, "patch_px": 16, "gap_px": 8})
    gray = wedge.read("gray")
    master = -fabricate(gray, LEVELS, WRITER_PITCH_M, BLUR_SIGMA_M, truth)  # pits in the resist
    shape = (gray.shape[0] + 24, gray.shape[1] + 24)
    scan = afm_scan(master, WRITER_PITCH_M, shape, 0.985 * WRITER_PITCH_M,  # 1.5 % piezo scale error
                    centre_px=(gray.shape[1] / 2 + 3.3, gray.shape[0] / 2 - 2.1), angle_deg=1.2,
                    tilt=(2e-10, -1e-10), line_offset_m=1e-9, noise_m=3e-9, seed=1)
    path = demo.wrote(write_gsf(demo.root / "step-wedge-scan.gsf", scan, WRITER_PITCH_M))  # heights in m
    _source, raw = demo.run("afm.ingest", {"files": [str(path)]})
    (level,) = demo.run("afm.level", {"scan": raw.id, "steps": ["masked_polynomial:order=1"]})
    (registered,) = demo.run("afm.register", {"scan": level.id, "layout": wedge.id,
                                               "motion": "affine"})
    (curve,) = demo.run("calibrate.contrast-curve", {"scan": registered.id, "wedge": wedge.id})
    grays = np.arange(LEVELS)
    fitted = curve.read("depth_per_level")
    # the truth at each level, after the proximity blur has acted on a patch interior (none left)
    true = truth.depth(grays / (LEVELS - 1))
    inside = (grays > 1.2 * truth.dead_zone * LEVELS) & (grays < 0.95 * truth.saturation * LEVELS)
    return {"wedge": wedge, "scan": registered, "curve": curve, "true_depth": true,
            "fit_error_rms_m": float(np.sqrt(np.mean((fitted[inside] - true[inside]) ** 2)))}


def _litho(demo: _Demo) -> dict[str, Any]:
    import cv2
    from scipy.ndimage import gaussian_filter

    from labflow.io.afm.gsf_writer import write_gsf
    from labflow.synthetic import ContrastTruth, afm_scan, fabricate

    truth = ContrastTruth()
    rng = np.random.default_rng(7)
    registered = []
    fine = WRITER_PITCH_M / 2
    for i in range(4):
        field = gaussian_filter(rng.normal(size=(96, 96)), 3.0)
        gray = np.clip(np.rint((field - field.min()) / np.ptp(field) * 9) * 100, 0, LEVELS - 1)
        image = demo.root / f"layout-{i}.png"
        cv2.imwrite(str(image), gray.astype(np.uint16))
        demo.wrote(image)
        (layout,) = demo.run("layout.import", {
            "file": str(image), "pitch_m": WRITER_PITCH_M, "levels": LEVELS, "polarity": "depth",
            "level_height_m": truth.max_depth_m / (LEVELS - 1), "name": f"demo-random-{i}"})
        replica = fabricate(np.kron(gray, np.ones((2, 2))), LEVELS, fine, BLUR_SIGMA_M, truth)
        scan = afm_scan(replica, fine, (180, 180), fine, centre_px=(96 + i, 95 - i), angle_deg=0.5 * i,
                        noise_m=2e-9, seed=10 + i)
        path = demo.wrote(write_gsf(demo.root / f"replica-scan-{i}.gsf", scan, fine))
        _source, raw = demo.run("afm.ingest", {"files": [str(path)]})
        (reg,) = demo.run("afm.register", {"scan": raw.id, "layout": layout.id, "upsample": 2,
                                           "motion": "affine"})
        registered.append(reg.id)
    (dataset,) = demo.run("dataset.build", {"scans": registered, "input_pitch_m": WRITER_PITCH_M,
                                            "output_pitch_m": fine, "crop_px": 24, "stride_px": 12,
                                            "name": "demo-pairs"})
    # 24 epochs at lr 1e-2: shape error (crop means removed) 24.5 nm against nearest's 33.3 nm;
    # 12 epochs at 3e-3 left it at 43.9 nm, behind nearest
    (model,) = demo.run("litho.train", {"dataset": dataset.id, "model": "neural", "f0": 12, "fi": 12,
                                        "n_blocks": 2, "crop": 16, "batch": 8, "steps_per_epoch": 20,
                                        "max_epochs": 24, "patience": 6, "lr": 1e-2, "seed": 0,
                                        "name": "demo-neural"})
    return {"dataset": dataset, "model": model}


def _capture(demo: _Demo, sim) -> dict[str, Any]:
    from scipy.ndimage import gaussian_filter
    from scipy.signal import fftconvolve

    from labflow.capture.compare import channel_psfs, pixel_integrate
    from labflow.capture.synthetic import SensorModel, psf_scene, render_mosaic, write_dng
    from labflow.report.psf_report import save

    pitch = sim.arrays["intensity"].pitch
    window = np.asarray(sim.arrays["intensity"].shape[-2:]) * np.asarray(pitch)
    n = 160                                       # sensor pixels of the rendered PSF (640 um)
    offset = window / 2 - (n // 2 + 0.5 + np.array([0.3, -0.2])) * SENSOR_PITCH_M  # axis 0.3 px off
    truth = np.stack([pixel_integrate(gaussian_filter(psf, SCATTER_SIGMA_M / pitch[0]), pitch, (n, n),
                                      (SENSOR_PITCH_M, SENSOR_PITCH_M), tuple(offset))
                      for psf in channel_psfs(sim.read("intensity"), sim.metadata["wavelengths_m"]).values()])
    # (R, G, B: the order of labflow.capture.compare.BANDS_M)
    sensor = SensorModel()
    spot = demo.root / "spot.dng"
    write_dng(spot, render_mosaic(psf_scene(truth, (256, 256), (128, 128)), sensor, seed=3), sensor)
    y, x = np.indices((256, 256)) - 127.5
    chart = 0.1 + 0.5 * (np.cos(np.arctan2(y, x) * 36) > 0) * (np.hypot(y, x) < 120)   # a Siemens star
    scene = np.stack([fftconvolve(chart * g, psf / psf.sum(), mode="same")
                      for g, psf in zip((0.9, 1.0, 0.8), truth)])
    chart_file = demo.root / "star.dng"
    write_dng(chart_file, render_mosaic(np.clip(scene, 0, 1), sensor, seed=4), sensor)
    (spot_rec,) = demo.run("capture.ingest", {"files": [str(spot)], "pitch_m": SENSOR_PITCH_M,
                                              "name": "demo-spot"})
    (scene_rec,) = demo.run("capture.ingest", {"files": [str(chart_file)], "pitch_m": SENSOR_PITCH_M,
                                               "name": "demo-star"})
    (report,) = demo.run("report.psf", {"measured": spot_rec.id, "simulated": sim.id, "scene": scene_rec.id,
                                        "crop_px": 128, "name": "demo-lens"})
    page, data = save(report, demo.root / "psf-report.html")
    return {"record": report, "html": page, "json": data, "metrics": report.metadata["metrics"]}


def _handoff(demo: _Demo, layout) -> dict[str, Any]:
    from labflow.recipes.handoff_export import verify_against_store

    (package,) = demo.run("handoff.export", {"layout": layout.id, "out": str(demo.root / "lens-handoff"),
                                             "formats": ["gds", "tiff"]})
    report = verify_against_store(Path(package.metadata["package"]), demo.store.root)
    demo.say(report.verdict)
    return {"package": package.metadata["package"], "record": package.id, "verified": report.ok,
            "verdict": report.verdict}


def run_demo(store: Path | None = None, echo: Callable[[str], Any] | None = None) -> dict[str, Any]:
    """Run the demo in a new store ``store`` (default ``./labflow-demo-<time>``), its files in ``store/demo``.

    ``echo`` receives one line per step and per record or file written.

    Returns
    -------
    dict
        ``store``, ``report`` and ``bundle`` paths, the record ids, and the physical checks.
    """
    from labflow.store.bundle import export_bundle

    store = Path(store or f"labflow-demo-{dt.datetime.now():%Y%m%d-%H%M%S}")
    if store.exists() and any(store.iterdir()):
        raise StoreError(f"{store} exists and is not empty; the demo makes a new store, give a new folder")
    say = echo or (lambda text: None)
    demo = _Demo(store, say)
    say("step 1 of 5: a contrast curve from a synthetic step-wedge scan")
    calib = _calibration(demo)
    say("step 2 of 5: a Fresnel lens designed, written through that curve, its PSF simulated")
    lens = _lens(demo, calib["curve"])
    say("step 3 of 5: a neural litho model trained on synthetic fabricated pairs")
    litho = _litho(demo)
    say("step 4 of 5: the lens photographed on a synthetic sensor and compared with its simulation")
    capture = _capture(demo, lens["simulation"])
    verify = demo.store.verify()
    root = demo.root
    bundle = export_bundle(demo.store, [lens["simulation"].id, litho["model"].id], root / "demo-bundle.h5")
    demo.wrote(root / "demo-bundle.h5")
    report = demo.wrote(_report(demo, lens, calib, litho, verify, len(bundle), capture))
    design_check = next(c for c in lens["psf_checks"]
                        if math.isclose(c["wavelength_m"], DESIGN_WAVELENGTH_M))
    metrics = litho["model"].metadata["metrics"]
    say("step 5 of 5: the lens layout handed to the writer (GDS and TIFF), read back and verified")
    handoff = _handoff(demo, lens["layout"])
    return {"store": str(demo.store.root), "report": str(report), "bundle": str(root / "demo-bundle.h5"),
            "records": [r.id for r in demo.store.log()], "verified": bool(verify),
            "airy_check": design_check, "psf_checks": lens["psf_checks"],
            "registration_ncc": calib["scan"].metadata["registration"]["ncc"],
            "contrast_curve_error_rms_m": calib["fit_error_rms_m"], "litho_metrics": metrics,
            "psf_report": {"record": capture["record"].id, "html": str(capture["html"]),
                           "json": str(capture["json"]), "metrics": capture["metrics"]},
            "handoff": handoff}


def _litho_summary(model) -> str:
    """What the litho comparison means, and why the neural model loses where it does."""
    m, t = model.metadata["metrics"], model.metadata["training"]
    text = (f"Trained on {t['train_pairs']} crops of {len(t['train_scans'])} scans for {t['epochs']} epochs "
            f"(best: {m['best_epoch']}, chosen on the scan(s) {', '.join(s[:12] for s in t['val_scans'])}), "
            f"judged on {t['test_pairs']} crops of the test scan(s) {', '.join(s[:12] for s in t['test_scans'])}, "
            "which neither trained it nor chose its epoch. The baseline is nearest-neighbour upsampling of the "
            "layout's linear depth: it knows what was written, not the proximity blur or the resist's "
            "nonlinear contrast curve, which the model must learn from the pairs.")
    lost = [what for what, ours, theirs in (
        ("the RMS height error", m["test_rmse_nm"], m["nearest_test_rmse_nm"]),
        ("the shape (each crop's mean removed)", m["test_rmse_piston_free_nm"],
         m["nearest_test_rmse_piston_free_nm"])) if ours >= theirs]
    if lost:
        text += (f" Here it does not beat the baseline on {' or '.join(lost)}: the demo trains a small model "
                 "(12 channels) briefly on two synthetic scans so that it finishes in minutes; Table S1's "
                 "model trained on real pairs does (benchmarks/results/litho_full_training.json).")
    return text


def _report(demo: _Demo, lens: dict, calib: dict, litho: dict, verify, n_bundle: int,
            capture: dict) -> Path:
    from labflow.report.html import Report

    store = demo.store
    rep = Report("labflow demo: design, calibration and litho model on synthesised data")
    rep.text(f"Store: {store.root}. Every record was made by a recipe; `labflow lineage "
             f"{litho['model'].ref} --store {store.root}` prints the history of the litho model.")
    rep.heading("1. Contrast curve from a step wedge")
    reg = calib["scan"].metadata["registration"]
    rep.image(calib["wedge"].read("gray"), f"{calib['wedge'].ref}: the step-wedge layout")
    rep.image(calib["scan"].read("overlay"), f"registered scan (green) on the layout (magenta): "
              f"NCC {reg['ncc']:.4f} (correlation, dimensionless), scale {reg['scale']:.4f} (the scan's true "
              f"pitch over its nominal one; the synthetic piezo error is 0.985)")
    if "plot" in calib["curve"].arrays:
        rep.image(calib["curve"].read("plot"), f"{calib['curve'].ref}: the fitted contrast curve", width_px=480)
    rep.text(f"RMS difference between the fitted curve and the true one over the levels between dead zone "
             f"and saturation: {calib['fit_error_rms_m'] * 1e9:.2f} nm (true depth 0.."
             f"{calib['true_depth'].max() * 1e6:.2f} µm, 3 nm AFM noise per pixel).")
    rep.heading("2. A Fresnel lens: design, layout through the contrast curve, simulated PSF")
    design, layout, sim = lens["design"], lens["layout"], lens["simulation"]
    h = design.read("height")
    rep.image(h, f"{design.ref}: height 0 (black) to {h.max() * 1e6:.3f} µm, pitch "
              f"{design.arrays['height'].pitch[0] * 1e6:g} µm")
    rep.image(layout.read("gray"), f"{layout.ref}: gray levels through the measured contrast curve, "
              f"quantisation RMS {layout.metadata['extra']['quantisation_rms_m'] * 1e9:.2f} nm")
    psf = sim.read("intensity")
    cy, cx, crop = psf.shape[1] // 2, psf.shape[2] // 2, 40
    for lam, image in zip(WAVELENGTHS_M, psf, strict=True):
        rep.image(image[cy - crop:cy + crop, cx - crop:cx + crop],
                  f"PSF at {lam * 1e9:.0f} nm, {2 * crop} µm square, intensity ** 0.5", gamma=0.5,
                  width_px=220)
    rep.text("A diffractive lens focuses λ at f(λ) = f₀ λ₀ / λ, so only the design wavelength is in focus "
             "at this plane; there its first dark ring must sit at the Airy radius 1.22 λ f / D.")
    rep.table(["λ (nm)", "its focal length (mm)", "first dark ring (µm)", "Airy 1.22λf/D (µm)",
               "peak (fraction of the window's light in the brightest 1 µm pixel)"],
              [[f"{c['wavelength_m'] * 1e9:.0f}", f"{c['focal_length_m'] * 1e3:.2f}",
                f"{c['first_zero_m'] * 1e6:.2f}", f"{c['airy_first_zero_m'] * 1e6:.2f}", f"{c['peak']:.4f}"]
               for c in lens["psf_checks"]])
    rep.heading("3. A neural litho model trained on synthetic fabricated pairs")
    rep.text(_litho_summary(litho["model"]))
    m = litho["model"].metadata["metrics"]
    rep.table(["held-out scans", "neural model", "nearest-neighbour upsampling"], [
        [f"{what} on the {label} scan(s) ({unit})", f"{m[f'{part}_{key}']:.1f}", f"{m[f'nearest_{part}_{key}']:.1f}"]
        for part, label in (("test", "test"), ("val", "early-stopping"))
        for what, key, unit in (("RMS height error", "rmse_nm", "nm"),
                                ("RMS error with each crop's mean removed", "rmse_piston_free_nm", "nm"),
                                ("PSNR", "psnr_db", "dB"))])
    rep.heading("4. The fabricated lens photographed, and compared with its simulation")
    m = capture["metrics"]
    rep.text(f"{capture['record'].ref}: the measured-vs-simulated PSF report is {capture['html'].name} "
             f"(metrics in {capture['json'].name}); `labflow lineage {capture['record'].ref} --store "
             f"{store.root}` leads from it back to the step wedge.")
    rep.table(["channel", "MTF50 measured (cycles/mm)", "MTF50 simulated (cycles/mm)", "peak ratio", "NCC"],
              [[c, *(f"{v:.4g}" if v is not None else "n/a" for v in (
                  x["mtf50_measured_cy_per_mm"], x["mtf50_simulated_cy_per_mm"], x["peak_ratio"], x["ncc"]))]
               for c, x in m["channels"].items()])
    rep.heading("Store")
    rep.table(["record", "id", "parents"], [[r.ref, r.short_id, ", ".join(p[:12] for p in r.parents) or "-"]
                                            for r in store.log()])
    rep.text(f"verify: {verify.checked} records checked, {len(verify.damaged)} damaged. Bundle of the "
             f"simulation, the litho model and all their ancestors: demo-bundle.h5 ({n_bundle} records).")
    return rep.write(demo.root / "report.html")
