"""``labflow demo``: the lab's loop on synthesised data, in a new store, with an HTML report.

What exists so far runs here: a Fresnel lens is designed, turned into writer gray levels, and its
replica's PSF is simulated at three wavelengths by band-limited angular-spectrum propagation; the
store is verified and a bundle of the layout is exported. Every step is a recipe, so the store holds
the ``run`` records and the lineage a real experiment would have.
"""

from __future__ import annotations

import datetime as dt
import math
from collections.abc import Callable
from pathlib import Path
from typing import Any

from labflow.errors import StoreError

FOCAL_LENGTH_M = 10e-3
DIAMETER_M = 0.5e-3
WAVELENGTHS_M = (450e-9, 550e-9, 650e-9)
DESIGN_WAVELENGTH_M = 550e-9


def run_demo(root: Path | None = None, echo: Callable[[str], Any] | None = None) -> dict[str, Any]:
    """Run the demo in a new store at ``root`` (default ``./labflow-demo-<time>``).

    Returns
    -------
    dict
        ``store`` and ``report`` paths, the ids of the records made and the checks computed.
    """
    import warnings

    from labflow.capture.psf import centroid, first_minimum_radius, radial_profile
    from labflow.optics import SamplingWarning
    from labflow.recipes.runner import run_recipe
    from labflow.report.html import Report
    from labflow.store import Store
    from labflow.store.bundle import export_bundle

    say = echo or (lambda text: None)
    if root is None:
        root = Path(f"labflow-demo-{dt.datetime.now():%Y%m%d-%H%M%S}")
    root = Path(root)
    if root.exists() and any(root.iterdir()):
        raise StoreError(f"{root} exists and is not empty; the demo makes a new store, give a new folder")
    store = Store.create(root / "labstore")
    say(f"store {store.root}")

    steps = [
        ("design.fresnel-lens", {"name": "demo-lens", "focal_length_m": FOCAL_LENGTH_M,
                                 "diameter_m": DIAMETER_M, "design_wavelength_m": DESIGN_WAVELENGTH_M,
                                 "window_m": 2 * DIAMETER_M}),
        ("layout.from-design", {"design": "design:demo-lens@latest", "levels": 1024}),
        ("simulate.psf", {"layout": "layout:demo-lens@latest", "distance_m": FOCAL_LENGTH_M,
                          "wavelengths_m": list(WAVELENGTHS_M), "aperture_diameter_m": DIAMETER_M}),
    ]
    runs = []
    for name, params in steps:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", SamplingWarning)  # the window is sized for the focus
            result = run_recipe(store, name, params)
        runs.append(result)
        say(f"{result.run.ref}: " + ", ".join(r.ref for r in result.outputs))
    design, layout, simulation = (r.outputs[0] for r in runs)

    psf = simulation.read("intensity")
    pitch = simulation.arrays["intensity"].pitch[0]
    checks = []
    for lam, image in zip(WAVELENGTHS_M, psf, strict=True):
        r, prof = radial_profile(image, pitch, centroid(image))
        checks.append({"wavelength_m": lam, "peak": float(image.max()),
                       "first_zero_m": first_minimum_radius(r, prof),
                       "airy_first_zero_m": 1.22 * lam * FOCAL_LENGTH_M / DIAMETER_M,
                       "focal_length_m": FOCAL_LENGTH_M * DESIGN_WAVELENGTH_M / lam})
    verify = store.verify()
    bundle = export_bundle(store, [simulation.id], root / "demo-bundle.h5")

    report = Report("labflow demo: a Fresnel lens from design to simulated PSF")
    report.text(f"Store: {store.root}. Every record below was made by a recipe; `labflow lineage "
                f"{simulation.ref} --store {store.root}` prints its history.")
    report.heading("Design and layout")
    report.image(design.read("height"), f"{design.ref}: height, 0 (black) to "
                 f"{design.read('height').max() * 1e6:.3f} µm (white), pitch "
                 f"{design.arrays['height'].pitch[0] * 1e6:g} µm")
    report.image(layout.read("gray"), f"{layout.ref}: gray levels 0..{int(layout.read('gray').max())} "
                 f"of {layout.metadata['levels']}, one level = "
                 f"{layout.metadata['level_height_m'] * 1e9:.3f} nm")
    report.heading("Simulated PSF at the design focal plane")
    crop = 40
    cy, cx = (s // 2 for s in psf.shape[1:])
    for lam, image in zip(WAVELENGTHS_M, psf, strict=True):
        report.image(image[cy - crop:cy + crop, cx - crop:cx + crop],
                     f"{lam * 1e9:.0f} nm, {2 * crop} µm square, intensity ** 0.5", gamma=0.5,
                     width_px=240)
    report.text("A diffractive lens focuses wavelength λ at f(λ) = f₀ λ₀ / λ, so only the design "
                "wavelength is in focus at this plane. There the first dark ring must sit at the "
                "Airy radius 1.22 λ f / D.")
    report.table(["λ (nm)", "its focal length (mm)", "first dark ring (µm)", "Airy 1.22λf/D (µm)",
                  "peak (fraction of energy)"],
                 [[f"{c['wavelength_m'] * 1e9:.0f}", f"{c['focal_length_m'] * 1e3:.2f}",
                   f"{c['first_zero_m'] * 1e6:.2f}", f"{c['airy_first_zero_m'] * 1e6:.2f}",
                   f"{c['peak']:.4f}"] for c in checks])
    report.heading("Store")
    report.table(["record", "id", "parents"],
                 [[r.ref, r.short_id, ", ".join(p[:12] for p in r.parents) or "-"]
                  for r in store.log()])
    report.text(f"verify: {verify.checked} records checked, {len(verify.damaged)} damaged. "
                f"Bundle of the simulation and its ancestors: {root / 'demo-bundle.h5'} "
                f"({len(bundle)} records).")
    path = report.write(root / "report.html")
    design_check = next(c for c in checks if math.isclose(c["wavelength_m"], DESIGN_WAVELENGTH_M))
    return {"store": str(store.root), "report": str(path), "bundle": str(root / "demo-bundle.h5"),
            "records": [r.id for r in store.log()], "verified": bool(verify),
            "airy_check": design_check, "psf_checks": checks}
