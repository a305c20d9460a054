"""Recipe ``design.hologram``: a far-field hologram DOE designed through a litho model (supplement B.2)."""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any, Literal

from labflow.choices import HologramMethod
from labflow.errors import InputError, NotFoundError
from labflow.recipes._runtime.checkpoints import (
    checkpoint_name,
    load_checkpoint,
    resume_settings,
    save_checkpoint,
)
from labflow.recipes._runtime.inputs import litho_stage, resolve_material, writer_levels
from labflow.recipes._runtime.params import require_memory
from labflow.recipes._runtime.runner import RunContext
from labflow.records import Design, HologramSettings
from labflow.store import Array, Record
from labflow.validate import POSITIVE, Range

if TYPE_CHECKING:
    import numpy as np
    import torch

    from labflow.design.forward import DesignForward, LithoStage
    from labflow.optics.materials import Material

RESUME_FREE = ("steps", "resume", "checkpoint_every", "name", "device")
"""Parameters a resumed design may change; every other one must match its checkpoint's."""


@dataclass(frozen=True)
class Params:
    """Parameters (SI units, as the field names say).

    ``target``: an image file (PNG/TIFF of gray levels, or ``.npy``), stored first as a ``target``
    record, or a ``target`` record. ``litho``: the ``litho_model`` record designed through; empty
    for the conventional model (the design grid is the simulation grid). ``method``: ``adam``
    (B.2 loss through the litho model) or ``gs`` (Gerchberg–Saxton on the design grid, quantised).
    ``design_px``: design side in pixels, 0 for the target's size (the target then fills the far
    field of the design grid). ``max_height_m``: the height range, 0 for one 2π height at the
    wavelength. Levels: the invertible levels of ``calibration`` (a contrast-curve record), else
    ``levels`` linear levels of ``level_height_m`` (0: ``max_height_m / (levels − 1)``); only those
    up to ``max_height_m`` are used. ``lr`` is in units of ``max_height_m`` per step.
    ``checkpoint_every``: K, a checkpoint record every K steps; ``resume``: a checkpoint record, or
    ``latest`` for this name's newest. ``device``: ``auto`` runs on CUDA when torch sees it.
    """

    target: str
    litho: str = ""
    method: HologramMethod = "adam"
    name: str = ""
    design_pitch_m: float = 2e-6
    simulation_pitch_m: float = 0.0
    design_px: int = 0
    wavelength_m: float = 633e-9
    distance_m: float = 0.1
    propagation: Literal["fraunhofer", "fresnel"] = "fraunhofer"
    material: str = "OrmoComp"
    optic: Literal["replica", "master"] = "replica"
    max_height_m: float = 0.0
    levels: int = 1024
    level_height_m: float = 0.0
    calibration: str = ""
    steps: Annotated[int, Range(0)] = 500
    lr: Annotated[float, POSITIVE] = 0.02
    beta: Annotated[float, POSITIVE] = 0.1
    eps: Annotated[float, Range(0)] = 1e-8
    init: Literal["random", "gs"] = "random"
    gs_iterations: int = 100
    checkpoint_every: Annotated[int, Range(0)] = 50
    resume: str = ""
    seed: int = 0
    tile_px: int = 256
    device: Literal["auto", "cpu", "cuda"] = "auto"

    def memory_bytes(self) -> int:
        """Peak memory estimate, bytes (:func:`labflow.design.footprint.hologram_bytes`), where
        ``design_px`` is given; a litho model's ratio, and a design of the target's size, are known
        only from the inputs and checked in ``run`` before the design starts."""
        from labflow.design.footprint import hologram_pitch_bytes

        return hologram_pitch_bytes(self.design_px, self.design_pitch_m, self.simulation_pitch_m)


@dataclass(frozen=True)
class Target:
    """A target image, from a record or read from a file and not stored yet."""

    intensity: np.ndarray
    name: str
    record: Record | None = None
    source: dict[str, str] | None = None

    @property
    def sha256(self) -> str:
        """Digest of the intensity as float32 bytes (C order): what a checkpoint's settings name."""
        import hashlib

        import numpy as np

        return hashlib.sha256(np.ascontiguousarray(self.intensity, np.float32).tobytes()).hexdigest()

    def store(self, ctx: RunContext) -> Record:
        """The ``target`` record: the one it came from, else a new one (noted as a run input).

        A new target is stored at once, not staged with the run's outputs: the checkpoints, which
        must outlive an interrupted run, name it as their parent.
        """
        if self.record is not None:
            return self.record
        source = self.source or {}
        rec = ctx.store.put("target", self.name, {"description": f"target image {source.get('filename')}",
                                                  "source": source},
                            {"intensity": Array(self.intensity, "1")})
        return ctx.input(rec.id)


def read_target(ctx: RunContext, target: str) -> Target:
    """A target image file (checked, normalised to peak 1) or a ``target`` record; nothing stored."""
    import hashlib

    import numpy as np

    from labflow.design.hologram import normalised_target
    from labflow.io.bitmap import read_image_array

    path = Path(target)
    if not path.is_file():
        try:
            rec = ctx.input(target, "target")
        except NotFoundError as e:
            raise InputError(f"target {target!r} is neither an image file nor a target record "
                             f"({e})") from None
        image = rec.read("intensity")
        if image.ndim != 2:
            raise InputError(f"{rec.ref} has {image.ndim} axes; a hologram target is one 2-D image")
        return Target(image.astype(np.float32), rec.name, record=rec)
    image = normalised_target(read_image_array(path), f"target {path}")
    source = {"filename": path.name, "sha256": hashlib.sha256(path.read_bytes()).hexdigest(),
              "format": path.suffix.lstrip(".").lower()}
    return Target(image, path.name.split(".")[0][:100], source=source)


def check_inputs(ctx: RunContext, p: Params) -> None:
    """Refuse a target that is neither a file nor a target record, and a litho model that is not
    stored, before torch is imported; nothing is read or noted."""
    if not Path(p.target).is_file():
        try:
            ctx.store.get(p.target, "target")
        except NotFoundError as e:
            raise InputError(f"target {p.target!r} is neither an image file nor a target record "
                             f"({e})") from None
    if p.litho:
        ctx.store.get(p.litho, "litho_model")


def metadata(p: Params, tgt: Target, stage: LithoStage, material: Material, levels: int, max_height: float,
             forward: DesignForward) -> dict[str, Any]:
    """The design record's metadata (its checkpoints' too), less the final metrics."""
    settings = HologramSettings(
        optic=p.optic, litho_model=stage.label, target_sha256=tgt.sha256, levels=levels,
        max_height_m=max_height, simulation_pitch_m=forward.simulation_pitch, distance_m=p.distance_m,
        propagation=p.propagation)
    return Design(description=f"hologram of target {tgt.name} through {stage.label}",
                  method=f"design.hologram/{p.method}", material=material.name,
                  wavelengths_m=(p.wavelength_m,), pitch_m=(p.design_pitch_m, p.design_pitch_m),
                  polarity="depth", extra=settings.to_extra()).to_metadata()


def design_arrays(heights: torch.Tensor | None, intensity: torch.Tensor, losses: list[float],
                  psnrs: list[float], pitch: tuple[float, float]) -> dict[str, Array]:
    """The design record's arrays: heights (m), far-field intensity, and the loss and PSNR history if any.

    ``heights`` ``None``: all but the heights (a sharded design writes them slab by slab).
    """
    import numpy as np

    arrays = {} if heights is None else {
        "height": Array(heights.detach().cpu().numpy().astype(np.float32), "m", pitch=pitch)}
    arrays["intensity"] = Array(intensity.detach().cpu().numpy().astype(np.float32), "1")
    if losses:
        arrays |= {"loss": Array(np.asarray(losses, np.float64), "1"),
                   "psnr_db": Array(np.asarray(psnrs, np.float64), "dB")}
    return arrays


def resume_config(ctx: RunContext, p: Params, tgt: Target) -> dict[str, Any]:
    """The settings a checkpoint of this design is made and resumed under."""
    return resume_settings(ctx, p, RESUME_FREE, p.litho, target_sha256=tgt.sha256)


def _design_on_ranks(ctx: RunContext, p: Params, tgt: Target, target: torch.Tensor, base: str,
                     forward: DesignForward, shape: tuple[int, int], meta: dict[str, Any], max_height: float,
                     device: torch.device) -> None:
    """The Adam design on the ranks of ``ctx.shard``, each holding its rows of the design heights.

    The loop is the one driver's (:func:`labflow.design.driver.optimise`) with the sharded objective
    (:class:`labflow.distributed.design.ShardedHologram`); checkpoints are per-rank shards and the
    design record's heights are written slab by slab (:mod:`labflow.recipes._runtime.sharded`). The
    starting heights are made on the whole design grid and cut to this rank's rows (the design grid
    is ratio² times smaller than the field each rank holds a slab of).
    """
    from functools import partial

    from labflow.design.driver import optimise, progress_reporter
    from labflow.design.hologram import design_hologram, gs_heights, random_heights
    from labflow.distributed.design import ShardedHologram
    from labflow.optics.grid import Grid
    from labflow.recipes._runtime.sharded import (
        put_rows,
        require_rank_memory,
        save_checkpoint_rows,
        sharded_config,
    )

    shard = ctx.shard
    if p.method != "adam":
        raise InputError(f"design.hologram: method {p.method!r} runs in one process; leave out --ranks")
    layout = shard.layout(Grid.centered(shape, p.design_pitch_m))
    require_rank_memory(f"design.hologram of a {shape[0]} x {shape[1]} px design at ratio {forward.ratio}",
                        "hologram", forward.simulation_grid(shape).shape, shard)
    sharded = ShardedHologram(forward, layout, target, p.beta, p.eps)
    pitch = (p.design_pitch_m, p.design_pitch_m)
    config = sharded_config(resume_config(ctx, p, tgt), shard)
    resume = load_checkpoint(ctx, p.resume, base, p.steps, config, layout.rows) if p.resume else None
    if ctx.lead:
        tgt.store(ctx)

    def fresh() -> torch.Tensor:
        whole = (gs_heights(target, shape, p.wavelength_m, forward.material, max_height, p.gs_iterations,
                            p.seed) if p.init == "gs" else random_heights(shape, max_height, p.seed))
        return whole[layout.rows].to(device)

    result = optimise(
        partial(design_hologram, forward, target, steps=p.steps, lr=p.lr, beta=p.beta, eps=p.eps,
                max_height=max_height, objective=sharded.objective), fresh, resume,
        who="design.hologram", device=device, checkpoint_every=p.checkpoint_every,
        save=lambda ckpt: save_checkpoint_rows(ctx, base, meta, p.steps, config, ckpt, pitch, layout),
        kept_as=f"design:{checkpoint_name(base)}", progress=progress_reporter(
            ctx.progress, p.steps, lambda step, loss, db: f"step {step}/{p.steps}: loss {loss:.4g}, "
                                                          f"PSNR {db:.2f} dB"))
    if not math.isfinite(result.final_psnr_db):
        raise InputError(f"design.hologram: the final design has PSNR {result.final_psnr_db}; it is not "
                         "stored")
    meta["metrics"] = {"psnr_db": result.final_psnr_db, "loss": result.final_loss,
                       "steps": len(result.losses)}
    arrays = design_arrays(None, sharded.intensity(result.heights)[0], result.losses, result.psnr_db, pitch)
    put_rows(ctx, "design", base, meta, arrays, {"height": (result.heights, "m", pitch)}, layout)


def run(ctx: RunContext, p: Params) -> None:
    """Design a hologram DOE: Adam through the litho model (B.2 loss, checkpoints), or Gerchberg–Saxton."""
    check_inputs(ctx, p)
    from functools import partial

    import torch

    from labflow.design.driver import choose_device, optimise, progress_reporter
    from labflow.design.footprint import hologram_bytes
    from labflow.design.forward import DesignForward, quantise
    from labflow.design.hologram import check_far_field, design_hologram, gs_heights, random_heights, score
    from labflow.optics.thin_element import wave_height

    device = choose_device(p.device, "design.hologram")
    tgt = read_target(ctx, p.target)
    target = torch.as_tensor(tgt.intensity).to(device)
    base = (p.name or f"hologram-{tgt.name}")[:128]
    stage, material = litho_stage(ctx, p.litho, p.design_pitch_m), resolve_material(ctx, p.material)
    max_height = p.max_height_m or wave_height(p.wavelength_m, material)
    levels = writer_levels(ctx, p.calibration, max_height, p.levels, p.level_height_m)
    forward = DesignForward(stage, p.design_pitch_m, material, p.wavelength_m, p.distance_m, levels=levels,
                            simulation_pitch=p.simulation_pitch_m or None, polarity=p.optic,
                            propagation=p.propagation, tile=p.tile_px)
    shape = (p.design_px, p.design_px) if p.design_px else (target.shape[0], target.shape[1])
    check_far_field(forward, shape, target, tgt.name)
    meta = metadata(p, tgt, stage, material, len(levels), max_height, forward)
    if ctx.shard is not None:
        return _design_on_ranks(ctx, p, tgt, target, base, forward, shape, meta, max_height, device)
    require_memory(f"design.hologram of a {shape[0]} x {shape[1]} px design at ratio {forward.ratio}",
                   hologram_bytes(max(shape), forward.ratio), "lower design_px or use a smaller target")
    pitch = (p.design_pitch_m, p.design_pitch_m)

    def gs_start() -> torch.Tensor:
        heights = gs_heights(target, shape, p.wavelength_m, material, max_height, p.gs_iterations, p.seed)
        return heights.to(device)

    if p.method == "gs":
        tgt.store(ctx)
        heights, losses, psnrs = quantise(gs_start(), levels.float()), [], []
        intensity, final_loss, final_psnr = score(forward, heights, target, p.beta, p.eps)
    else:
        config = resume_config(ctx, p, tgt)
        resume = load_checkpoint(ctx, p.resume, base, p.steps, config) if p.resume else None
        tgt.store(ctx)
        fresh = gs_start if p.init == "gs" else lambda: random_heights(shape, max_height, p.seed).to(device)
        result = optimise(
            partial(design_hologram, forward, target, steps=p.steps, lr=p.lr, beta=p.beta, eps=p.eps,
                    max_height=max_height), fresh, resume,
            who="design.hologram", device=device, checkpoint_every=p.checkpoint_every,
            save=lambda ckpt: save_checkpoint(ctx, base, meta, p.steps, config, ckpt, pitch),
            kept_as=f"design:{checkpoint_name(base)}", progress=progress_reporter(
                ctx.progress, p.steps, lambda step, loss, db: f"step {step}/{p.steps}: loss {loss:.4g}, "
                                                              f"PSNR {db:.2f} dB"))
        heights, losses, psnrs = result.heights, result.losses, result.psnr_db
        final_loss, final_psnr = result.final_loss, result.final_psnr_db
        intensity = score(forward, heights, target, p.beta, p.eps)[0]
    if not math.isfinite(final_psnr):
        raise InputError(f"design.hologram: the final design has PSNR {final_psnr}; it is not stored")
    meta["metrics"] = {"psnr_db": final_psnr, "loss": final_loss, "steps": len(losses)}
    ctx.put("design", base, meta, design_arrays(heights, intensity[0], losses, psnrs, pitch))
