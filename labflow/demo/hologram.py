"""``labflow demo``'s hologram step: one small far-field hologram designed through each litho model the
demo has, and every design evaluated under every model and under the synthetic fabrication itself.

The designs run the recipe ``design.hologram`` (supplement B.2: Adam through writer levels → litho
model → dispersion → Fraunhofer propagation); the cross-evaluation is Table S2's
(:func:`labflow.design.crosseval.cross_evaluate`), with one more row: the demo's synthetic
fabrication (:func:`labflow.synthetic.fabrication_litho`), the truth the litho models were trained
to imitate, i.e. what the lab would measure.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np

TARGET_PX = 32        # the target image, far-field pixels (λz / (N · 2 µm) each)
DESIGN_PX = 64        # the design grid: 128 µm at 2 µm, 256² simulation pixels at 0.5 µm
DESIGN_PITCH_M = 2e-6  # the paper's design pitch; the litho models take 1 µm
DISTANCE_M = 0.1      # to the hologram plane (Fraunhofer)
STEPS = 80            # Adam steps per design, from a Gerchberg–Saxton start
LR = 0.03             # Adam step, in units of one 2π height


def target_image(margin_px: int = 2) -> np.ndarray:
    """The target: the letters "LF" in white on black, (TARGET_PX, TARGET_PX) uint8, drawn whole and
    stretched to fill the frame but ``margin_px`` of black on every side."""
    import cv2

    font, side = cv2.FONT_HERSHEY_SIMPLEX, TARGET_PX - 2 * margin_px
    (w, h), _ = cv2.getTextSize("LF", font, 1.0, 2)
    text = np.zeros((h + 4, w + 4), np.uint8)
    cv2.putText(text, "LF", (2, h + 2), font, 1.0, 255, 2)
    rows, cols = np.nonzero(text)
    letters = text[rows.min():rows.max() + 1, cols.min():cols.max() + 1]
    image = np.zeros((TARGET_PX, TARGET_PX), np.uint8)
    image[margin_px:-margin_px, margin_px:-margin_px] = cv2.resize(letters, (side, side),
                                                                  interpolation=cv2.INTER_NEAREST)
    return image


def design_holograms(demo, models: dict[str, Any], material, wavelength_m: float, level_height_m: float,
                     levels: int, truth) -> dict[str, Any]:
    """Design a hologram through each litho model record in ``models`` and cross-evaluate the designs.

    Parameters
    ----------
    demo
        The demo's store and runner (``labflow.demo._Demo``).
    models : dict of str to Record
        Column name → ``litho_model`` record, all on one input pitch (1 µm) and r.
    material : Record
        The replica polymer's dispersion (a ``calibration`` record).
    wavelength_m, level_height_m : float
        Design wavelength and the depth of one gray level (the layouts' linear scale), metres.
    levels : int
        Writer gray levels.
    truth : LithoModel
        The synthetic fabrication, for the extra evaluation row ``"truth"``.

    Returns
    -------
    dict
        ``designs`` (name → design record), ``target`` (record), ``table`` (a
        :class:`~labflow.design.crosseval.CrossTable`, rows = evaluation, columns = design) and
        ``seconds`` (wall time of each design, s), ``wavelength_m`` (the design wavelength, m) and
        ``surface_error_m`` (RMS difference between the
        surface each model predicts for its own design and the truth's, m).
    """
    import cv2
    import torch

    from labflow.design.crosseval import cross_evaluate
    from labflow.design.forward import DesignForward, LithoStage
    from labflow.recipes._runtime.inputs import load_litho_model, material_from_record
    from labflow.records import LithoModel

    path = demo.root / "hologram-target.png"
    cv2.imwrite(str(path), target_image())
    demo.wrote(path)
    designs, seconds = {}, {}
    for name, rec in models.items():
        start = time.perf_counter()
        (designs[name],) = demo.run("design.hologram", {
            "target": str(path), "litho": rec.id, "name": f"demo-hologram-{name}",
            "design_pitch_m": DESIGN_PITCH_M, "design_px": DESIGN_PX, "wavelength_m": wavelength_m,
            "distance_m": DISTANCE_M, "material": material.ref, "levels": levels,
            "level_height_m": level_height_m, "steps": STEPS, "lr": LR, "init": "gs",
            "checkpoint_every": STEPS, "seed": 0})
        seconds[name] = time.perf_counter() - start
    first, first_model = next(iter(designs.values())), next(iter(models.values()))
    (target,) = [t for t in map(demo.store.get, first.parents) if t.kind == "target"]
    dispersion = material_from_record(material)

    def forward(model, rec, label: str) -> DesignForward:
        stored = LithoModel.from_record(rec)
        pin, pout = stored.input_pitch_m[0], stored.output_pitch_m[0]
        return DesignForward(LithoStage(model, pin, pout, label), DESIGN_PITCH_M, dispersion, wavelength_m,
                             DISTANCE_M)

    evaluators = {name: forward(load_litho_model(rec), rec, rec.ref) for name, rec in models.items()}
    evaluators["truth"] = forward(truth, first_model, "the synthetic fabrication")  # on the models' grids
    heights = {name: torch.as_tensor(d.read("height")) for name, d in designs.items()}
    table = cross_evaluate(heights, evaluators, torch.as_tensor(target.read("intensity")))
    with torch.no_grad():  # each model against the truth on its own design, 4 µm borders left out
        error = {name: (evaluators[name].fabricate(h) - evaluators["truth"].fabricate(h))[8:-8, 8:-8]
                 for name, h in heights.items()}
    return {"designs": designs, "target": target, "table": table, "seconds": seconds,
            "wavelength_m": wavelength_m,
            "surface_error_m": {name: float(e.square().mean().sqrt()) for name, e in error.items()}}


def hologram_section(rep, result: dict[str, Any]) -> None:
    """The hologram step in the demo's report: target, designs, and the PSNR of each under each model."""
    from labflow.records import Design
    from labflow.report.hologram_figures import (
        clipped_peaks,
        far_field_pitch,
        heights_figure,
        reconstructions_figure,
    )
    from labflow.report.quantities import length_text

    table, designs = result["table"], result["designs"]
    target = result["target"].read("intensity")
    heights = {name: d.read("height") for name, d in designs.items()}
    far = {name: d.read("intensity") for name, d in designs.items()}
    pitch = far_field_pitch(next(iter(heights.values())).shape, DESIGN_PITCH_M, result["wavelength_m"],
                            DISTANCE_M)
    rep.text(f"Each design is {DESIGN_PX}² pixels of {DESIGN_PITCH_M * 1e6:g} µm (writer gray levels of the "
             f"layouts the litho models learnt, up to one 2π depth), optimised by {STEPS} Adam steps of "
             f"supplement B.2's loss through one litho model (recipe design.hologram), then simulated "
             f"through every model: fabricated on the 0.5 µm grid, phase through the replica polymer, "
             f"Fraunhofer propagation to {DISTANCE_M * 1e3:g} mm. The last row fabricates it with the demo's "
             f"synthetic process itself (the truth the models were trained to imitate).")
    rep.figure(heights_figure(heights, DESIGN_PITCH_M),
               f"each design's heights, named by the litho model it was designed through, "
               f"{length_text(DESIGN_PITCH_M)} pixels, one colour scale")
    rep.figure(reconstructions_figure(target, far, pitch),
               f"{result['target'].ref}, the target ({TARGET_PX}² far-field pixels of "
               f"{length_text(pitch[1])}), then each design's far field through the model it was designed "
               f"with, scaled by B.2's α onto the target (what the PSNR compares); intensity ** 0.5 on one "
               f"scale")
    for text in clipped_peaks(target, far).values():
        rep.warning(text)
    rep.table(["design", "PSNR through its own model (dB)", "designed in (s)"],
              [[designs[name].ref, f"{(Design.from_record(designs[name]).metrics or {})['psnr_db']:.1f}",
                f"{result['seconds'][name]:.1f}"] for name in designs])
    rep.table(["evaluated under ↓ / designed through →", *table.columns],
              [[row, *(f"{v:.1f}" for v in values)] for row, values in zip(table.rows, table.psnr_db)])
    rep.text("PSNR in dB of the simulated far-field intensity against the target in its window, after the "
             "optimal scale of B.2 (α), so designs under different models compare fairly.")
    rep.table(["", *table.columns], [["RMS difference of the model's fabricated surface from the truth's, "
                                      "on its own design (nm)",
                                      *(f"{result['surface_error_m'][c] * 1e9:.1f}" for c in table.columns)]])
    models = [r for r in table.rows if r in table.columns]
    off = [c for c in table.columns if max(models, key=lambda r: table.value(r, c)) != c]
    truth = {c: table.value("truth", c) for c in table.columns}
    best = max(truth, key=lambda c: truth[c])
    rep.text(("Each design scores best under the model it was designed through (each column's best "
              "model row is its diagonal): it exploits what that model predicts. " if not off else
              f"The design(s) through {', '.join(off)} score better under another model than their own. ")
             + f"Under the truth the {best} model's design is best ({truth[best]:.1f} dB): a design is as "
             "good there as its model is faithful to the process on the layout it designed (the table above, "
             "inside the design's 4 µm border).")
