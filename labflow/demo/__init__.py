"""``labflow demo``: the lab's loop on synthesised data, in a new store, with an HTML report.

1. Calibration: a step wedge is "written" through a known contrast curve and proximity blur, its
   master "scanned" by an AFM (rotated, scaled, tilted, noisy), and the scan file ingested,
   levelled, registered to the layout and turned into a contrast curve, compared with the truth.
2. Design: the replica polymer's dispersion is fitted to a synthetic ellipsometer table, a Fresnel
   lens is designed in it, turned into writer gray levels through that measured curve, and the PSF
   of the replica it writes is simulated at three wavelengths (450, 550, 650 nm) by band-limited
   angular-spectrum propagation (the focus at the design wavelength is checked against Airy).
3. Litho models: random layouts (a smooth relief in gray steps, with tiles of random 2 µm pixels
   like a hologram's) are "fabricated" and "scanned" at twice the layout resolution, registered, cut
   into a pair data set split by scan, and a small neural litho model (Table S1) and the physical
   one (Gaussian blur, monotone curve) are trained on it and compared with nearest-neighbour
   upsampling on a test scan that neither trained them nor chose their epoch.
4. Hologram: a 64² far-field hologram is designed through each of the three models
   (``design.hologram``) and every design is evaluated under every model and under the synthetic
   fabrication itself (Table S2's cross-evaluation, :mod:`labflow.demo.hologram`).
5. Capture and compare: the "fabricated" lens (its simulated PSF with a little scatter added) is
   photographed as a point source and as a test chart on a synthetic Bayer sensor, written as DNG
   files, ingested, and its measured PSF reported against the simulated one (``report.psf``).
6. Handoff: the lens layout is exported as a writer package (GDS with 1 mm cells and a 16-bit
   TIFF, manifest and preview) and verified pixel for pixel by reading it back.

Every step is a recipe, so the store holds the ``run`` records and the lineage a real experiment
would have. Synthetic truths come from :mod:`labflow.synthetic`.
"""

from __future__ import annotations

import contextlib
import datetime as dt
import math
import warnings
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from labflow.errors import StoreError
from labflow.records import AfmScan, Handoff, Layout, LithoModel, Simulation
from labflow.records import Report as ReportRecord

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
LITHO_SCANS = 4            # synthetic replica scans: training, early stopping and test ones
HOLOGRAM_MAX_GRAY = 904    # one 2π depth at 550 nm in the replica polymer (1.06 µm) in gray levels


class _Demo:
    """The demo's store, the folder of its other files (``<store>/demo``), and a runner that reports
    each step."""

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
        from labflow.recipes._runtime.runner import run_recipe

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
    return {"design": design, "layout": layout, "simulation": sim, "psf_checks": checks, "material": material}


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


def _random_layout(rng: np.random.Generator, n: int = 96) -> np.ndarray:
    """Gray levels of a training layout: a smooth relief in 10 steps, with a checkerboard of 24 px tiles
    holding random 2 µm pixels of any level up to ``HOLOGRAM_MAX_GRAY``, as a hologram design has."""
    from scipy.ndimage import gaussian_filter

    field = gaussian_filter(rng.normal(size=(n, n)), 3.0)
    gray = np.rint((field - field.min()) / np.ptp(field) * 9) * 100
    pixels = np.kron(rng.integers(0, HOLOGRAM_MAX_GRAY + 1, size=(n // 2, n // 2)), np.ones((2, 2)))
    tiles = np.kron(np.indices((n // 24, n // 24)).sum(axis=0) % 2, np.ones((24, 24), bool)).astype(bool)
    return np.where(tiles, pixels, gray)


def _litho(demo: _Demo) -> dict[str, Any]:
    import cv2

    from labflow.io.afm.gsf_writer import write_gsf
    from labflow.synthetic import ContrastTruth, afm_scan, fabricate

    truth = ContrastTruth()
    rng = np.random.default_rng(7)
    registered = []
    fine = WRITER_PITCH_M / 2
    for i in range(LITHO_SCANS):
        gray = _random_layout(rng)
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
    common = {"dataset": dataset.id, "crop": 16, "batch": 8, "steps_per_epoch": 20, "seed": 0}
    (model,) = demo.run("litho.train", common | {"model": "neural", "f0": 12, "fi": 12, "n_blocks": 2,
                                                 "max_epochs": 24, "patience": 6, "lr": 1e-2,
                                                 "name": "demo-neural"})
    (physical,) = demo.run("litho.train", common | {"model": "physical", "sigma_m": 0.5e-6, "max_epochs": 24,
                                                    "patience": 6, "lr": 3e-2, "name": "demo-physical"})
    (nearest,) = demo.run("litho.train", {"dataset": dataset.id, "model": "nearest", "seed": 0,
                                          "name": "demo-nearest"})
    return {"dataset": dataset, "model": model, "physical": physical, "nearest": nearest}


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
                      for psf in channel_psfs(sim.read("intensity"),
                                              Simulation.from_record(sim).wavelengths_m).values()])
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
                                        "name": "demo-lens"})  # the crop from the energy, as `report psf`
    page, data = save(report, demo.root / "psf-report.html")
    metrics = dict(ReportRecord.from_record(report).metrics)
    return {"record": report, "html": page, "json": data, "metrics": metrics}


def _handoff(demo: _Demo, layout) -> dict[str, Any]:
    from labflow.recipes.handoff_export import verify_against_store

    (package,) = demo.run("handoff.export", {"layout": layout.id, "out": str(demo.root / "lens-handoff"),
                                             "formats": ["gds", "tiff"]})
    folder = Handoff.from_record(package).package
    report = verify_against_store(Path(folder), demo.store.root)
    demo.say(report.verdict)
    return {"package": folder, "record": package.id, "verified": report.ok,
            "verdict": report.verdict}


def run_demo(store: Path | None = None, echo: Callable[[str], Any] | None = None) -> dict[str, Any]:
    """Run the demo in a new store ``store`` (default ``./labflow-demo-<time>``), its files in ``store/demo``.

    ``echo`` receives one line per step and per record or file written.

    Returns
    -------
    dict
        ``store``, ``report`` and ``bundle`` paths, the record ids, and the physical checks.
    """
    store = Path(store or f"labflow-demo-{dt.datetime.now():%Y%m%d-%H%M%S}")
    if store.exists() and any(store.iterdir()):
        raise StoreError(f"{store} exists and is not empty; the demo makes a new store, give a new folder")
    say = echo or (lambda text: None)
    with _one_torch_thread():
        return _run(_Demo(store, say), say)


@contextlib.contextmanager
def _one_torch_thread():
    """Torch on one thread while the demo runs: its tensors are small, and on a loaded 2-core machine
    torch's thread pool cost 18x the work (a physical-model training step: 113 ms on 2 threads, 6 ms on 1)."""
    import torch

    before = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        yield
    finally:
        torch.set_num_threads(before)


def _run(demo: _Demo, say: Callable[[str], Any]) -> dict[str, Any]:
    from labflow.demo.hologram import design_holograms
    from labflow.store.bundle import export_bundle
    from labflow.synthetic import ContrastTruth, fabrication_litho

    say("step 1 of 6: a contrast curve from a synthetic step-wedge scan")
    calib = _calibration(demo)
    say("step 2 of 6: a Fresnel lens designed, written through that curve, its PSF simulated")
    lens = _lens(demo, calib["curve"])
    say("step 3 of 6: neural and physical litho models trained on synthetic fabricated pairs")
    litho = _litho(demo)
    say("step 4 of 6: a hologram designed through each litho model, evaluated under each and the truth")
    truth = ContrastTruth()
    hologram = design_holograms(
        demo, {"nearest": litho["nearest"], "physical": litho["physical"], "neural": litho["model"]},
        lens["material"], DESIGN_WAVELENGTH_M, truth.max_depth_m / (LEVELS - 1), LEVELS,
        fabrication_litho(truth, BLUR_SIGMA_M, WRITER_PITCH_M, 2))
    say("step 5 of 6: the lens photographed on a synthetic sensor and compared with its simulation")
    capture = _capture(demo, lens["simulation"])
    verify = demo.store.verify()
    root = demo.root
    bundle = export_bundle(demo.store, [lens["simulation"].id, litho["model"].id], root / "demo-bundle.h5")
    demo.wrote(root / "demo-bundle.h5")
    say("step 6 of 6: the lens layout handed to the writer (GDS and TIFF), read back and verified")
    handoff = _handoff(demo, lens["layout"])
    report = demo.wrote(_report(demo, lens, calib, litho, hologram, verify, len(bundle), capture, handoff))
    design_check = next(c for c in lens["psf_checks"]
                        if math.isclose(c["wavelength_m"], DESIGN_WAVELENGTH_M))
    metrics = dict(LithoModel.from_record(litho["model"]).metrics or {})
    return {"store": str(demo.store.root), "report": str(report), "bundle": str(root / "demo-bundle.h5"),
            "records": [r.id for r in demo.store.log()], "verified": bool(verify),
            "airy_check": design_check, "psf_checks": lens["psf_checks"],
            "registration_ncc": (AfmScan.from_record(calib["scan"]).registration or {})["ncc"],
            "contrast_curve_error_rms_m": calib["fit_error_rms_m"], "litho_metrics": metrics,
            "physical_litho_metrics": dict(LithoModel.from_record(litho["physical"]).metrics or {}),
            "hologram": {"table": hologram["table"].to_json(), "seconds": hologram["seconds"],
                         "designs": {k: d.id for k, d in hologram["designs"].items()},
                         "surface_error_m": hologram["surface_error_m"]},
            "psf_report": {"record": capture["record"].id, "html": str(capture["html"]),
                           "json": str(capture["json"]), "metrics": capture["metrics"]},
            "handoff": handoff}


def ring_cell(check: dict, key: str) -> str:
    """A dark-ring radius (``key`` of a PSF check) in µm for the table, or n/a for a channel whose focus,
    f(λ), lies beyond the depth of focus 2 λ (f / D)² from the simulated plane (no Airy ring there)."""
    in_focus = abs(check["focal_length_m"] - FOCAL_LENGTH_M) <= 2 * check["wavelength_m"] * (
        FOCAL_LENGTH_M / DIAMETER_M) ** 2
    return f"{check[key] * 1e6:.2f}" if in_focus else "n/a (out of focus)"


def _litho_section(rep, store, litho: dict[str, LithoModel]) -> None:
    """The litho models against nearest upsampling on held-out scans: what each number is, on which scans.

    ``litho`` holds the typed ``model`` (neural) and ``physical`` litho model records."""
    neural, physical = litho["model"], litho["physical"]
    t, names = neural.training or {}, lambda ids: ", ".join(store.get(i).ref for i in ids)
    if (physical.training or {})["test_scans"] != t["test_scans"]:
        raise RuntimeError("the demo's litho models were split differently; their test errors do not compare")
    rep.text(f"Pairs: {t['train_pairs'] + t['val_pairs'] + t['test_pairs']} crops of 24 × 24 layout pixels "
             "(48 × 48 scan pixels) from the registered replica scans, each of a layout of a smooth relief "
             "in 10 gray steps with a checkerboard of tiles of random 2 µm pixels like a hologram's. "
             f"Split by scan: {t['train_pairs']} crops of {names(t['train_scans'])} trained the models, "
             f"{t['val_pairs']} of {names(t['val_scans'])} chose their epoch (early stopping; the neural "
             f"model's best of {t['epochs']} was {(neural.metrics or {})['best_epoch'] + 1}), and the "
             f"{t['test_pairs']} of {names(t['test_scans'])} did neither: the test errors are the ones to "
             "judge by. The neural model is Table S1's with 12 channels; the physical one a Gaussian dose "
             "blur (fitted σ) and a monotone resist curve; nearest-neighbour upsampling takes the layout's "
             "linear depth as fabricated, knowing neither the proximity blur nor the resist's nonlinear "
             "contrast curve (dead zone, power law, saturation) that the synthetic fabrication applies.")
    rows = []
    for part, label in (("test", "test"), ("val", "early-stopping")):
        for what, key, unit in (("RMS height error", "rmse_nm", "nm"),
                                ("RMS error, each crop's mean removed (shape)", "rmse_piston_free_nm", "nm"),
                                ("PSNR (peak = the scans' height range)", "psnr_db", "dB")):
            m, q = neural.metrics or {}, physical.metrics or {}
            rows.append([f"{what} on the {label} scan ({unit})", f"{m[f'{part}_{key}']:.1f}",
                         f"{q[f'{part}_{key}']:.1f}", f"{m[f'nearest_{part}_{key}']:.1f}"])
    rep.table(["held-out scans", "neural model", "physical model", "nearest-neighbour upsampling"], rows)
    lost = [f"the {name} model on {what}" for name, rec in (("neural", neural), ("physical", physical))
            for what, key in (("RMS height", "test_rmse_nm"), ("shape", "test_rmse_piston_free_nm"))
            if (rec.metrics or {})[key] >= (rec.metrics or {})[f"nearest_{key}"]]
    if lost:
        rep.warning(f"Nearest upsampling is as good as or better than {' and '.join(lost)} on the test scan: "
                    "the demo trains briefly on few scans so that it finishes in minutes.")


def _report(demo: _Demo, lens: dict, calib: dict, litho: dict, hologram: dict, verify, n_bundle: int,
            capture: dict, handoff: dict) -> Path:
    from labflow.demo.hologram import hologram_section
    from labflow.report.figures import (
        HEIGHT_UM,
        Quantity,
        field_figure,
        fields_figure,
        gray_levels,
        picture_figure,
    )
    from labflow.report.html import Report
    from labflow.report.quantities import length_text

    store = demo.store
    rep = Report("labflow demo: design, calibration and litho model on synthesised data")
    rep.text(f"Store: {store.root}. Every record was made by a recipe; `labflow lineage "
             f"{litho['model'].ref} --store {store.root}` prints the history of the litho model.")
    rep.heading("1. Contrast curve from a step wedge")
    reg = AfmScan.from_record(calib["scan"]).registration or {}
    wedge = calib["wedge"]
    wedge_pitch = _pitch(wedge, "gray")
    rep.figure(field_figure(wedge.read("gray"), wedge_pitch, gray_levels(LEVELS), cmap="gray",
                            size_in=(5.6, 4.6)),
               f"{wedge.ref}: the step-wedge layout, {length_text(wedge_pitch[1])} writer pixels")
    rep.figure(picture_figure(calib["scan"].read("overlay"), wedge_pitch,
                              {"layout": "#ff00ff", "registered scan": "#00ff00", "both": "#c0c0c0"}),
               f"registered scan (green) on the layout (magenta), gray where they agree: NCC "
               f"{reg['ncc']:.4f} (correlation, dimensionless), scale {reg['scale']:.4f} (the scan's true "
               f"pitch over its nominal one; the synthetic piezo error is 0.985)")
    if "plot" in calib["curve"].arrays:
        rep.plot(calib["curve"].read("plot"), f"{calib['curve'].ref}: the fitted contrast curve")
    rep.text(f"RMS difference between the fitted curve and the true one over the levels between dead zone "
             f"and saturation: {calib['fit_error_rms_m'] * 1e9:.2f} nm (true depth 0.."
             f"{calib['true_depth'].max() * 1e6:.2f} µm, 3 nm AFM noise per pixel).")
    rep.heading("2. A Fresnel lens: design, layout through the contrast curve, simulated PSF")
    design, layout, sim = lens["design"], lens["layout"], lens["simulation"]
    h, pitch = design.read("height"), _pitch(design, "height")
    rep.figure(field_figure(h, pitch, HEIGHT_UM, size_in=(5.6, 4.6)),
               f"{design.ref}: height, {length_text(pitch[1])} pixels")
    quantisation_rms_m = (Layout.from_record(layout).extra or {})["quantisation_rms_m"]
    rep.figure(field_figure(layout.read("gray"), _pitch(layout, "gray"), gray_levels(LEVELS), cmap="gray",
                            size_in=(5.6, 4.6)),
               f"{layout.ref}: gray levels through the measured contrast curve, quantisation RMS "
               f"{quantisation_rms_m * 1e9:.2f} nm")
    psf, psf_pitch = sim.read("intensity"), _pitch(sim, "intensity")
    cy, cx, crop = psf.shape[1] // 2, psf.shape[2] // 2, 40
    crops = psf[:, cy - crop:cy + crop, cx - crop:cx + crop]
    rep.figure(fields_figure({f"{lam * 1e9:.0f} nm": image / crops.max()
                              for lam, image in zip(WAVELENGTHS_M, crops, strict=True)},
                             psf_pitch, Quantity("intensity", "brightest peak = 1"), gamma=0.5,
                             cmap="magma", centred=True, low=0.0, high=1.0),
               f"PSF at each wavelength in the focal plane of {FOCAL_LENGTH_M * 1e3:g} mm, "
               f"{length_text(2 * crop * psf_pitch[1])} square, intensity ** 0.5 on one scale for the three")
    rep.text("A diffractive lens focuses λ at f(λ) = f₀ λ₀ / λ, so only the design wavelength is in focus "
             "at this plane; there its first dark ring must sit at the Airy radius 1.22 λ f / D. A channel "
             "whose focus lies beyond the depth of focus, 2 λ (f / D)², from this plane has no Airy ring "
             "here: its dark-ring columns are marked n/a.")

    rep.table(["λ (nm)", "its focal length (mm)", "first dark ring (µm)", "Airy 1.22λf/D (µm)",
               "peak (fraction of the window's light in the brightest 1 µm pixel)"],
              [[f"{c['wavelength_m'] * 1e9:.0f}", f"{c['focal_length_m'] * 1e3:.2f}",
                ring_cell(c, "first_zero_m"), ring_cell(c, "airy_first_zero_m"), f"{c['peak']:.4f}"]
               for c in lens["psf_checks"]])
    rep.heading("3. Neural and physical litho models trained on synthetic fabricated pairs")
    _litho_section(rep, store, {k: LithoModel.from_record(litho[k]) for k in ("model", "physical")})
    rep.heading("4. A hologram designed through each litho model")
    hologram_section(rep, hologram)
    rep.heading("5. The fabricated lens photographed, and compared with its simulation")
    m = capture["metrics"]
    rep.link("The measured-vs-simulated PSF report", capture["html"].name,
             f"({capture['record'].ref}; metrics in {capture['json'].name}): the PSFs, MTFs, encircled "
             "energy and the restored test chart.")
    rep.text(f"`labflow lineage {capture['record'].ref} --store {store.root}` leads from it back to the "
             "step wedge.")
    rep.table(["channel", "MTF50 measured (cycles/mm)", "MTF50 simulated (cycles/mm)", "peak ratio", "NCC"],
              [[c, *(f"{v:.4g}" if v is not None else "n/a" for v in (
                  x["mtf50_measured_cy_per_mm"], x["mtf50_simulated_cy_per_mm"], x["peak_ratio"], x["ncc"]))]
               for c, x in m["channels"].items()])
    rep.heading("6. The lens handed to the writer")
    _handoff_section(rep, store, handoff, layout)
    rep.heading("Store")
    rep.table(["record", "id", "parents"], [[r.ref, r.short_id, ", ".join(p[:12] for p in r.parents) or "-"]
                                            for r in store.log()])
    rep.text(f"verify: {verify.checked} records checked, {len(verify.damaged)} damaged. Bundle of the "
             f"simulation, the litho model and all their ancestors: demo-bundle.h5 ({n_bundle} records).")
    return rep.write(demo.root / "report.html")


def _pitch(record, name: str) -> tuple[float, float]:
    """The pixel pitch (dy, dx) of a record's stored image ``name``, metres."""
    dy, dx = record.arrays[name].pitch
    return float(dy), float(dx)


def _handoff_section(rep, store, handoff: dict, layout) -> None:
    """The handoff step in the demo's report: the package's files, and its read-back verdict."""
    record = store.get(handoff["record"])
    package = Handoff.from_record(record)
    rep.text(f"{record.ref}: {layout.ref} exported as a writer package in {package.package} (recipe "
             f"handoff.export), then every file read back and compared with the stored layout pixel for "
             f"pixel (`labflow handoff verify {package.package} --store {store.root}` does it again).")
    rep.table(["file", "format", "size (kB)"],
              [[f.path, f.format, f"{f.bytes / 1e3:.1f}"] for f in package.files])
    (rep.text if handoff["verified"] else rep.warning)(f"Read back: {handoff['verdict']}")
