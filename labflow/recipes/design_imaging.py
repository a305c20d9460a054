"""Recipe ``design.imaging``: a broadband imaging DOE lens designed through a litho model (B.3, C.2).

Wires records only; the maths is :mod:`labflow.design.imaging`. Outputs: the fabrication-aware
``design`` record (heights, loss curve, PSF stack, per-channel metrics; parents: the litho model and
a material calibration where one is named), the conventional nearest-upsample design
``<name>.conventional`` where a litho model is given, and a ``report`` record comparing them with the
Fresnel baseline. Checkpoints ``<name>.checkpoint`` of the fabrication-aware design are stored as they
are made, outside the run's all-or-nothing outputs, so that an interrupted or diverged design resumes
from its last good step (the conventional design, run after it, is made again in full).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING, Annotated, Any, Literal

from labflow.errors import InputError
from labflow.recipes._runtime.checkpoints import load_checkpoint, save_checkpoint
from labflow.recipes._runtime.inputs import litho_stage, resolve_material, writer_levels
from labflow.recipes._runtime.params import as_config
from labflow.recipes._runtime.runner import RunContext
from labflow.store import Array
from labflow.validate import POSITIVE, Range

if TYPE_CHECKING:
    from labflow.design.forward import LithoStage

RESUME_FREE = ("steps", "resume", "checkpoint_every", "name", "device", "report")
"""Parameters a resumed design may change; every other one must match its checkpoint's."""


@dataclass(frozen=True)
class Params:
    """Parameters (SI units, as the field names say).

    ``litho``: the ``litho_model`` record designed through; empty: conventional (the design grid is
    the simulation grid, no upsampling). Channels: ``wavelengths_m`` (one channel each), else
    ``channels`` wavelengths evenly over ``wavelength_min_m``..``wavelength_max_m``; with
    ``channel_weights`` (rows: channels, columns: those wavelengths, e.g. a camera's R, G, B
    responses) and ``channel_names`` the channels are weighted sums. ``material``: a preset name or
    a ``calibration`` record of a fitted dispersion. ``max_height_m``: 0 for one 2π height at the
    longest wavelength. Levels: the invertible levels of ``calibration`` (a contrast-curve record),
    else ``levels`` linear levels of ``level_height_m`` (0: ``max_height_m / (levels − 1)``); only
    those up to ``max_height_m`` are used. ``target_sigma_px``: 0 for all the target PSF on the axis
    pixel, else a Gaussian.
    ``ee_radius_m``: radius of the encircled energy reported, 0 for the Airy first zero
    ``1.22 λc f / D`` at the mid-band wavelength λc. ``init``: ``fresnel`` starts from the Fresnel
    baseline, ``random`` from uniform random heights. ``lr`` is in units of ``max_height_m`` per step.
    """

    name: str = "imaging-lens"
    litho: str = ""
    design_pitch_m: float = 2e-6
    simulation_pitch_m: float = 0.0
    focal_length_m: float = 50e-3
    aperture_m: float = 2e-3
    aperture_shape: Literal["circular", "square"] = "circular"
    wavelength_min_m: float = 450e-9
    wavelength_max_m: float = 650e-9
    channels: int = 3
    wavelengths_m: tuple[float, ...] = ()
    channel_weights: tuple[tuple[float, ...], ...] = ()
    channel_names: tuple[str, ...] = ()
    fresnel_wavelength_m: float = 550e-9
    material: str = "OrmoComp"
    optic: Literal["replica", "master"] = "replica"
    max_height_m: float = 0.0
    levels: int = 1024
    level_height_m: float = 0.0
    calibration: str = ""
    sensor_pitch_m: float = 5.36e-6
    sensor_px: int = 31
    target_sigma_px: Annotated[float, Range(0)] = 0.0
    ee_radius_m: float = 0.0
    steps: int = 500
    lr: Annotated[float, POSITIVE] = 0.03
    eps: Annotated[float, Range(0)] = 1e-8
    init: Literal["fresnel", "random"] = "fresnel"
    seed: int = 0
    checkpoint_every: int = 50
    resume: str = ""
    tile_px: int = 256
    device: Literal["auto", "cpu", "cuda"] = "auto"
    report: bool = True

    def memory_bytes(self) -> int:
        """Peak memory estimate, bytes (:func:`labflow.design.footprint.imaging_bytes`): per
        simulation pixel ~48 B of relief and mask plus, per wavelength kept for the backward pass,
        ~160 B (its field, the 2×-padded spectrum, |U|², gradients); per channel its PSF on the sensor."""
        from labflow.design.footprint import imaging_bytes

        sim = self.simulation_pitch_m or self.design_pitch_m
        count = len(self.wavelengths_m) or self.channels
        return imaging_bytes(math.ceil(self.aperture_m / sim), count, self.sensor_px)


def _spectrum(p: Params):
    from labflow.design.imaging import Spectrum

    if not p.wavelengths_m:
        if p.wavelength_min_m > p.wavelength_max_m:
            raise InputError(f"design.imaging: wavelength_min_m ({p.wavelength_min_m}) is above "
                             f"wavelength_max_m ({p.wavelength_max_m})")
        band = Spectrum.even(p.wavelength_min_m, p.wavelength_max_m, p.channels)
    else:
        band = Spectrum.band(p.wavelengths_m)
    if not p.channel_weights:
        return band
    names = p.channel_names or tuple(f"channel {i}" for i, _ in enumerate(p.channel_weights))
    return Spectrum(band.wavelengths, p.channel_weights, names)


def run(ctx: RunContext, p: Params) -> None:
    """Design a broadband imaging DOE lens through a litho model; compare it with Fresnel and conventional."""
    import json
    import warnings

    import numpy as np
    import torch

    from labflow.design.forward import LithoStage
    from labflow.design.hologram import Checkpoint, LossNotFinite, random_heights
    from labflow.design.imaging import ImagingForward, Lens, design_imaging, psf_metrics, target_psf
    from labflow.litho.neural import NearestUpsample
    from labflow.optics.thin_element import wave_height

    if not (p.lr > 0 and p.eps >= 0):
        raise InputError(f"design.imaging: lr ({p.lr}) must be > 0 and eps ({p.eps}) >= 0")
    if p.device == "cuda" and not torch.cuda.is_available():
        raise InputError("design.imaging: device = 'cuda' but torch sees no CUDA device; use 'auto' or 'cpu'")
    device = torch.device("cuda" if p.device == "cuda" or (p.device == "auto" and torch.cuda.is_available())
                          else "cpu")
    spectrum = _spectrum(p)
    material = resolve_material(ctx, p.material)
    stage = litho_stage(ctx, p.litho, p.design_pitch_m)
    nearest = LithoStage(NearestUpsample(r=stage.r), stage.input_pitch, stage.output_pitch,
                         f"nearest r = {stage.r}") if p.litho else stage
    if p.simulation_pitch_m and not math.isclose(p.simulation_pitch_m, stage.output_pitch, rel_tol=1e-9):
        raise InputError(f"litho model {stage.label} outputs at {stage.output_pitch:.6g} m (r = {stage.r}); "
                         f"this design simulates at {p.simulation_pitch_m:.6g} m: train a model for that "
                         f"pitch or set simulation_pitch_m = {stage.output_pitch:.6g}")
    lens = Lens(p.focal_length_m, p.aperture_m, p.aperture_shape)
    max_height = p.max_height_m or wave_height(max(spectrum.wavelengths), material)
    levels = writer_levels(ctx, p.calibration, max_height, p.levels, p.level_height_m)

    def forward_for(litho: LithoStage) -> ImagingForward:
        return ImagingForward(litho, p.design_pitch_m, material, spectrum, lens, p.sensor_pitch_m,
                              p.sensor_px, levels=levels, polarity=p.optic, tile=p.tile_px)

    with warnings.catch_warnings(record=True) as caught:  # kept for the report, then shown as usual
        warnings.simplefilter("always")
        aware = forward_for(stage)
        conventional = forward_for(nearest) if p.litho else aware
    notes = list(dict.fromkeys(str(w.message) for w in caught))
    for w in caught:
        warnings.warn(w.message, stacklevel=2)
    target = target_psf(aware.channels, p.sensor_px, p.target_sigma_px).to(device)
    centre = spectrum.wavelengths[len(spectrum.wavelengths) // 2]
    ee_radius = p.ee_radius_m or 1.22 * centre * p.focal_length_m / p.aperture_m
    pitch = (p.design_pitch_m, p.design_pitch_m)
    fresnel = aware.fresnel_heights(p.fresnel_wavelength_m, max_height).to(device)
    config = json.loads(json.dumps({k: v for k, v in as_config(p).items() if k not in RESUME_FREE} | {
        "litho": ctx.store.resolve(p.litho) if p.litho else "conventional"}))  # as a checkpoint reads it back
    meta: dict[str, Any] = {
        "description": f"broadband imaging lens f = {p.focal_length_m * 1e3:g} mm, "
                       f"D = {p.aperture_m * 1e3:g} mm through {stage.label}",
        "method": "design.imaging", "material": material.name, "wavelengths_m": list(spectrum.wavelengths),
        "pitch_m": list(pitch), "polarity": "depth",
        "extra": {"optic": p.optic, "litho_model": stage.label, "levels": len(levels),
                  "max_height_m": max_height,
                  "simulation_pitch_m": aware.forward.simulation_pitch, "focal_length_m": p.focal_length_m,
                  "aperture_m": p.aperture_m, "aperture_shape": p.aperture_shape,
                  "channels": list(spectrum.names), "sensor_pitch_m": p.sensor_pitch_m,
                  "sensor_px": p.sensor_px}}
    base = p.name[:117]

    def start() -> torch.Tensor:
        if p.init == "fresnel":
            return fresnel
        return random_heights(aware.design_shape, max_height, p.seed).to(device)

    resume = load_checkpoint(ctx, p.resume, base, p.steps, config) if p.resume else None
    if resume is not None:
        resume = replace(resume, heights=resume.heights.to(device))

    def save(ckpt: Checkpoint) -> None:
        save_checkpoint(ctx, base, meta, p.steps, config, ckpt, pitch)

    def progress(label: str, share: float, offset: float):
        def report(step: int, loss: float) -> None:
            ctx.progress(f"{label} step {step}/{p.steps}: L_total {loss:.4g}",
                         offset + share * step / max(p.steps, 1))
        return report

    share = 0.5 if p.litho else 1.0
    try:
        result = design_imaging(aware, target, resume or start(), steps=p.steps, lr=p.lr,
                                max_height=max_height, eps=p.eps, checkpoint_every=p.checkpoint_every,
                                on_checkpoint=save,
                                progress=progress("fabrication-aware", share, 0.0))
    except LossNotFinite as e:
        kept = (f"design:{base}.checkpoint@latest (step {e.checkpoint.step}) is kept" if e.checkpoint
                else "no checkpoint was stored")
        raise InputError(f"design.imaging stopped: the loss is not finite at step {e.step}; {kept}; resume "
                         f"with --set resume=latest and a smaller lr") from None
    designs = {"Fresnel (λ0 = {:.0f} nm)".format(p.fresnel_wavelength_m * 1e9): fresnel}
    if p.litho:
        try:
            conv = design_imaging(conventional, target, start(), steps=p.steps, lr=p.lr,
                                  max_height=max_height, eps=p.eps,
                                  progress=progress("conventional", share, share))
        except LossNotFinite as e:
            raise InputError(f"design.imaging stopped: the conventional design's loss is not finite at step "
                             f"{e.step}; lower lr") from None
        designs["conventional (nearest upsample)"] = conv.heights
    designs["fabrication-aware" if p.litho else "optimised (conventional grid)"] = result.heights

    with torch.no_grad():  # every design evaluated under the litho model (the best fabrication estimate)
        psfs = {label: aware.psf(h) for label, h in designs.items()}
        evaluated = {label: psf_metrics(psf, spectrum.names, p.sensor_pitch_m, ee_radius, p.eps) | {
            "loss": aware.loss(designs[label], target, p.eps).as_floats()} for label, psf in psfs.items()}
    if not all(math.isfinite(m["loss"]["total"]) for m in evaluated.values()):
        raise InputError("design.imaging: a design's final loss is not finite; nothing is stored")
    mine = list(designs)[-1]
    meta["metrics"] = evaluated[mine] | {"steps": len(result.losses), "ee_radius_m": ee_radius}
    arrays = {"height": Array(result.heights.cpu().numpy().astype(np.float32), "m", pitch=pitch),
              "intensity": Array(psfs[mine].cpu().numpy().astype(np.float32), "1"),
              "loss": Array(np.asarray(result.losses, np.float64), "1")}
    parents = list(ctx.inputs)
    design_id = ctx.put("design", base, meta, arrays, parents)
    ids = {mine: design_id}
    if p.litho:
        conv_meta = meta | {"description": f"conventional (nearest-upsample) design of {base}",
                            "metrics": evaluated["conventional (nearest upsample)"]}
        ids["conventional (nearest upsample)"] = ctx.put(
            "design", f"{base}.conventional", conv_meta,
            {"height": Array(conv.heights.cpu().numpy().astype(np.float32), "m", pitch=pitch),
             "loss": Array(np.asarray(conv.losses, np.float64), "1")}, parents)
    if p.report:
        from labflow.report.imaging_report import build

        page = build({k: v.cpu().numpy() for k, v in psfs.items()}, evaluated, list(spectrum.names),
                     p.sensor_pitch_m, ee_radius, meta["extra"] | {"litho_model": stage.label},
                     {"design": result.losses, **({"conventional": conv.losses} if p.litho else {})}, notes)
        ctx.put("report", f"{base}.report", {
            "report_type": "imaging_design", "title": f"Broadband imaging lens {base}",
            "inputs": {"design": design_id, **({"conventional": ids["conventional (nearest upsample)"]}
                                               if p.litho else {})},
            "metrics": {"designs": evaluated, "ee_radius_m": ee_radius}, "warnings": notes},
            {"html": Array(np.frombuffer(page.html().encode("utf-8"), np.uint8), "1")},
            parents + [design_id])
