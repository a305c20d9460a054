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

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Annotated, Any, Literal

from labflow.design import lens_zones
from labflow.errors import InputError
from labflow.recipes._runtime.checkpoints import load_checkpoint, resume_settings, save_checkpoint
from labflow.recipes._runtime.inputs import litho_stage, resolve_material, writer_levels
from labflow.recipes._runtime.runner import RunContext
from labflow.recipes._runtime.sharded import save_checkpoint_rows, sharded_config
from labflow.records import Design, ImagingSettings
from labflow.store import Array
from labflow.validate import POSITIVE, Range

if TYPE_CHECKING:
    import torch

    from labflow.design.adam import Checkpoint
    from labflow.design.forward import LithoStage
    from labflow.design.imaging import ImagingDesign, ImagingForward, Spectrum
    from labflow.distributed.design import ShardedImaging
    from labflow.distributed.layout import SlabLayout
    from labflow.optics.materials import Material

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
        from labflow.design.footprint import imaging_aperture_bytes

        sim = self.simulation_pitch_m or self.design_pitch_m
        count = len(self.wavelengths_m) or self.channels
        return imaging_aperture_bytes(self.aperture_m, sim, count, self.sensor_px)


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


def refuse_aliasing_zones(p: Params) -> None:
    """Refuse, before torch is imported, a lens whose zones plainly alias (see :mod:`~.lens_zones`)."""
    lens_zones.refuse_aliasing_zones(p.design_pitch_m, p.focal_length_m, p.aperture_m,
                                     p.wavelengths_m or [p.wavelength_min_m])


def check_inputs(ctx: RunContext, p: Params) -> None:
    """Refuse, before torch is imported, a lens whose zones alias and a litho model, a contrast curve or
    a material calibration that is not stored; nothing is read or noted (the run reads each as its
    input, in its own order)."""
    refuse_aliasing_zones(p)
    material = p.material if ":" in p.material or "@" in p.material else ""  # else a preset's name
    for ref, kind in ((material, "calibration"), (p.litho, "litho_model"), (p.calibration, "calibration")):
        if ref:
            ctx.store.get(ref, kind)


def metadata(p: Params, spectrum: Spectrum, stage: LithoStage, material: Material, levels: int,
             max_height: float, aware: ImagingForward) -> dict[str, Any]:
    """The design record's metadata (its checkpoints' and the conventional design's too), less metrics."""
    settings = ImagingSettings(
        optic=p.optic, litho_model=stage.label, levels=levels, max_height_m=max_height,
        simulation_pitch_m=aware.forward.simulation_pitch, focal_length_m=p.focal_length_m,
        aperture_m=p.aperture_m, aperture_shape=p.aperture_shape, channels=tuple(spectrum.names),
        sensor_pitch_m=p.sensor_pitch_m, sensor_px=p.sensor_px)
    return Design(description=f"broadband imaging lens f = {p.focal_length_m * 1e3:g} mm, "
                              f"D = {p.aperture_m * 1e3:g} mm through {stage.label}",
                  method="design.imaging", material=material.name, wavelengths_m=tuple(spectrum.wavelengths),
                  pitch_m=(p.design_pitch_m, p.design_pitch_m), polarity="depth",
                  extra=settings.to_extra()).to_metadata()


def store_designs(ctx: RunContext, base: str, meta: dict[str, Any], designs: dict[str, ImagingDesign],
                  psfs: dict[str, torch.Tensor], evaluated: dict[str, Any], pitch: tuple[float, float],
                  parents: list[str], layout: SlabLayout | None = None) -> dict[str, str]:
    """The design records: the last of ``designs`` (with its PSF stack) as ``base``, and a conventional
    one (``conventional (nearest upsample)``) as ``<base>.conventional``; their ids by label.

    With ``layout`` (a sharded design: ``designs`` hold this rank's rows) every rank calls this and
    the heights are written slab by slab (:func:`~labflow.recipes._runtime.sharded.put_rows`); the
    ids are rank 0's (empty elsewhere).
    """
    import numpy as np

    from labflow.recipes._runtime.sharded import put_rows

    def arrays(label: str, psf: bool) -> dict[str, Array]:
        return {**({} if layout else {"height": Array(designs[label].heights.cpu().numpy().astype(np.float32),
                                                      "m", pitch=pitch)}),
                **({"intensity": Array(psfs[label].cpu().numpy().astype(np.float32), "1")} if psf else {}),
                "loss": Array(np.asarray(designs[label].losses, np.float64), "1")}

    def put(name: str, metadata: dict[str, Any], label: str, psf: bool) -> str | None:
        if layout is None:
            return ctx.put("design", name, metadata, arrays(label, psf), parents)
        return put_rows(ctx, "design", name, metadata, arrays(label, psf),
                        {"height": (designs[label].heights, "m", pitch)}, layout, parents)

    mine, conventional = list(designs)[-1], "conventional (nearest upsample)"
    ids = {mine: put(base, meta, mine, True)}
    if conventional in designs:
        ids[conventional] = put(f"{base}.conventional", meta | {
            "description": f"conventional (nearest-upsample) design of {base}",
            "metrics": evaluated[conventional]}, conventional, False)
    return {label: rid for label, rid in ids.items() if rid is not None}


def store_report(ctx: RunContext, base: str, spectrum: Spectrum, p: Params, psfs: dict[str, torch.Tensor],
                 evaluated: dict[str, Any], ee_radius: float, extra: dict[str, Any],
                 designs: dict[str, ImagingDesign], notes: list[str], ids: dict[str, str],
                 parents: list[str]) -> None:
    """The ``report`` record comparing the designs (``designs``: the optimised ones, this run's last;
    ``ids``: their records, this run's design first)."""
    import numpy as np

    from labflow.report.imaging_report import build

    histories = {"design": designs[list(designs)[-1]].losses}
    if "conventional (nearest upsample)" in designs:
        histories["conventional"] = designs["conventional (nearest upsample)"].losses

    page = build({k: v.cpu().numpy() for k, v in psfs.items()}, evaluated, list(spectrum.names),
                 p.sensor_pitch_m, ee_radius, extra, histories, notes)
    design_id, *others = ids.values()
    ctx.put("report", f"{base}.report", {
        "report_type": "imaging_design", "title": f"Broadband imaging lens {base}",
        "inputs": {"design": design_id, **({"conventional": others[0]} if others else {})},
        "metrics": {"designs": evaluated, "ee_radius_m": ee_radius}, "warnings": notes},
        {"html": Array(np.frombuffer(page.html().encode("utf-8"), np.uint8), "1")}, [*parents, design_id])


@dataclass(frozen=True)
class OnRanks:
    """Where the design runs: one process (``layout`` ``None``), or the ranks of ``ctx.shard``, each
    holding the rows ``layout.rows`` of the design, with the sharded PSF of each forward model."""

    layout: SlabLayout | None = None
    sharded: dict[ImagingForward, ShardedImaging] = field(default_factory=dict)

    @property
    def rows(self) -> slice:
        """This rank's rows of the design grid (all of them in one process)."""
        return self.layout.rows if self.layout else slice(None)

    @property
    def shard_rows(self) -> slice | None:
        """The rows a resume reads back: ``None`` (all) in one process."""
        return self.layout.rows if self.layout else None

    def config(self, config: dict[str, Any], ctx: RunContext) -> dict[str, Any]:
        """A checkpoint's settings, with the number of ranks of a sharded design."""
        return sharded_config(config, ctx.shard)

    def through(self, design: Callable[..., ImagingDesign], forward: ImagingForward, target: torch.Tensor,
                eps: float) -> Callable[..., ImagingDesign]:
        """``design`` bound to ``forward`` and ``target`` (and to the sharded loss on several ranks)."""
        from functools import partial

        if forward not in self.sharded:
            return partial(design, forward, target)
        return partial(design, forward, target, loss=lambda h: self.sharded[forward].loss(h, target, eps))

    def saver(self, ctx: RunContext, base: str, meta: dict[str, Any], steps: int, config: dict[str, Any],
              pitch: tuple[float, float]) -> Callable[[Checkpoint], None]:
        """How a checkpoint is stored: whole, or each rank's rows through rank 0."""
        def save(ckpt: Checkpoint) -> None:
            if self.layout is None:
                save_checkpoint(ctx, base, meta, steps, config, ckpt, pitch)
            else:
                save_checkpoint_rows(ctx, base, meta, steps, config, ckpt, pitch, self.layout)
        return save

    def evaluate(self, aware: ImagingForward, designs: dict[str, torch.Tensor], target: torch.Tensor,
                 sensor_pitch: float, ee_radius: float, eps: float) -> tuple[dict[str, torch.Tensor], dict]:
        """:func:`labflow.design.imaging.evaluate_designs`, with the sharded PSF on several ranks."""
        from labflow.design.imaging import evaluate_designs

        return evaluate_designs(aware, designs, target, sensor_pitch, ee_radius, eps,
                                psf_of=self.sharded[aware].psf if self.layout else None)


def _on_ranks(ctx: RunContext, p: Params, aware: ImagingForward,
              conventional: ImagingForward | None) -> OnRanks:
    """:class:`OnRanks` of this run; refuses, in one line, more ranks than the design has rows and ranks
    that together would not fit this machine's memory."""
    if ctx.shard is None:
        return OnRanks()
    from labflow.distributed.design import ShardedImaging
    from labflow.optics.grid import Grid
    from labflow.recipes._runtime.sharded import require_rank_memory

    layout = ctx.shard.layout(Grid.centered(aware.design_shape, p.design_pitch_m))
    require_rank_memory(f"design.imaging of a {aware.design_shape[0]} px lens", "imaging", aware.grid.shape,
                        ctx.shard, len(aware.spectrum.wavelengths))
    return OnRanks(layout, {f: ShardedImaging(f, layout) for f in (aware, conventional) if f is not None})


def resume_config(ctx: RunContext, p: Params) -> dict[str, Any]:
    """The settings a checkpoint of this design is made and resumed under, as a checkpoint reads them back."""
    return resume_settings(ctx, p, RESUME_FREE, p.litho)


def run(ctx: RunContext, p: Params) -> None:
    """Design a broadband imaging DOE lens through a litho model; compare it with Fresnel and conventional."""
    check_inputs(ctx, p)
    import math
    from functools import partial

    from labflow.design import imaging as im
    from labflow.design.driver import caught_warnings, choose_device, optimise, progress_reporter
    from labflow.design.hologram import random_heights
    from labflow.optics.thin_element import wave_height

    device = choose_device(p.device, "design.imaging")
    spectrum, material = _spectrum(p), resolve_material(ctx, p.material)
    stage = litho_stage(ctx, p.litho, p.design_pitch_m)
    im.check_simulation_pitch(stage, p.simulation_pitch_m)
    lens = im.Lens(p.focal_length_m, p.aperture_m, p.aperture_shape)
    max_height = p.max_height_m or wave_height(max(spectrum.wavelengths), material)
    levels = writer_levels(ctx, p.calibration, max_height, p.levels, p.level_height_m)
    forward_for = partial(im.ImagingForward, design_pitch=p.design_pitch_m, material=material,
                          spectrum=spectrum, lens=lens, sensor_pitch=p.sensor_pitch_m, sensor_px=p.sensor_px,
                          levels=levels, polarity=p.optic, tile=p.tile_px)
    (aware, conventional), notes = caught_warnings(  # kept for the report, and shown as usual
        lambda: (forward_for(stage), forward_for(im.nearest_stage(stage)) if p.litho else None))
    target = im.target_psf(aware.channels, p.sensor_px, p.target_sigma_px).to(device)
    ee_radius = p.ee_radius_m or im.airy_radius(spectrum, lens)
    pitch = (p.design_pitch_m, p.design_pitch_m)
    ranks = _on_ranks(ctx, p, aware, conventional)  # several: each rank holds its rows of the design
    fresnel = aware.fresnel_heights(p.fresnel_wavelength_m, max_height)[ranks.rows].to(device)
    config = ranks.config(resume_config(ctx, p), ctx)
    meta = metadata(p, spectrum, stage, material, len(levels), max_height, aware)
    base = p.name[:117]
    start = (lambda: fresnel) if p.init == "fresnel" else (
        lambda: random_heights(aware.design_shape, max_height, p.seed)[ranks.rows].to(device))
    resume = load_checkpoint(ctx, p.resume, base, p.steps, config, ranks.shard_rows) if p.resume else None
    share = 0.5 if p.litho else 1.0
    design = partial(im.design_imaging, steps=p.steps, lr=p.lr, max_height=max_height, eps=p.eps)
    result = optimise(ranks.through(design, aware, target, p.eps), start, resume, who="design.imaging",
                      device=device, checkpoint_every=p.checkpoint_every, kept_as=f"design:{base}.checkpoint",
                      save=ranks.saver(ctx, base, meta, p.steps, config, pitch),
                      progress=progress_reporter(ctx.progress, p.steps, lambda step, loss, _: (
                          f"fabrication-aware step {step}/{p.steps}: L_total {loss:.4g}"), share))
    designs = {im.fresnel_label(p.fresnel_wavelength_m): fresnel}
    found = {"fabrication-aware" if p.litho else "optimised (conventional grid)": result}
    if conventional is not None:
        found = {"conventional (nearest upsample)": optimise(
            ranks.through(design, conventional, target, p.eps), start, None, who="design.imaging",
            device=device,
            what="the conventional design's loss", advice="lower lr", progress=progress_reporter(
                ctx.progress, p.steps, lambda step, loss, _: f"conventional step {step}/{p.steps}: "
                                                             f"L_total {loss:.4g}", share, share))} | found
    designs |= {label: d.heights for label, d in found.items()}
    psfs, evaluated = ranks.evaluate(aware, designs, target, p.sensor_pitch_m, ee_radius, p.eps)
    if not all(math.isfinite(m["loss"]["total"]) for m in evaluated.values()):
        raise InputError("design.imaging: a design's final loss is not finite; nothing is stored")
    meta["metrics"] = evaluated[list(designs)[-1]] | {"steps": len(result.losses), "ee_radius_m": ee_radius}
    parents = list(ctx.inputs)
    ids = store_designs(ctx, base, meta, found, psfs, evaluated, pitch, parents, ranks.layout)
    if p.report and ctx.lead:
        store_report(ctx, base, spectrum, p, psfs, evaluated, ee_radius, meta["extra"], found, notes, ids,
                     parents)
