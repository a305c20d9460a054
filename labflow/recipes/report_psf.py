"""Recipe ``report.psf``: a measured PSF against its simulation, as a report record (HTML and metrics).

The capture goes RAW → linear RGB (B.4) → PSF extraction; the simulation is integrated over the
sensor's pixels and aligned on the measured centroid (:mod:`labflow.capture.compare`), read in tiles
and where the sensor window falls, never whole (:mod:`labflow.capture.sim_cells`). Where a scene
was captured through the same lens, it is inverse-filtered with both PSFs (Fig. S6) and shown through
the B.5 ISP. The page is stored in the record (array ``html``, UTF-8 bytes) with the two PSF stacks
it compared (``psf_measured``, ``psf_simulated``: channels in ``metrics["channels"]`` order, unit sum,
on the sensor's pixels); ``labflow report psf`` writes the page out with the metrics as JSON beside it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Annotated

from labflow.errors import InputError
from labflow.recipes._runtime.runner import RunContext
from labflow.records import Calibration, PsfCapture, Report, Simulation
from labflow.store import Array, Record
from labflow.validate import POSITIVE

TILE_PX = 1024  # the simulation is read in tiles of this many cells a side (all wavelengths)

if TYPE_CHECKING:
    import numpy as np

    from labflow.capture.raw import RawFrame


@dataclass(frozen=True)
class Params:
    """Parameters (SI units). ``scene`` empty: no restoration; ``white``/``dark``: calibration records
    (``capture ingest --as white|dark``) applied to both captures; ``crop_px`` the PSF crop's side,
    0: the smallest square holding 99.5 % of every channel's simulated energy, within the capture
    (:func:`labflow.capture.psf_window.crop_for_energy`);
    ``strict``: refuse a PSF core clipped at the white level instead of flagging it."""

    measured: str
    simulated: str
    scene: str = ""
    white: str = ""
    dark: str = ""
    crop_px: int = 0
    min_snr: Annotated[float, POSITIVE] = 10.0
    wiener_nsr: Annotated[float, POSITIVE] = 1e-3
    name: str = ""
    strict: bool = False


def _references(ctx: RunContext, p: Params) -> dict[str, np.ndarray]:
    """``linear_rgb`` keyword arguments from the white and dark reference records, where given."""
    refs: dict[str, np.ndarray] = {}
    for ref, role, arrays in ((p.white, "white_reference", {"white": "shading_mask"}),
                              (p.dark, "dark_reference", {"dark": "image", "hot_pixels": "hot_pixels"})):
        if ref:
            rec = ctx.input(ref, "calibration")
            kind = Calibration.from_record(rec).calibration_type
            if kind != role:
                raise InputError(f"{rec.ref} is a {kind}, not a {role}; "
                                 f"store one with `labflow capture ingest --as {role.split('_')[0]}`")
            refs.update({key: rec.read(name) for key, name in arrays.items()})
    return refs


def _capture(rec: Record, refs: dict[str, np.ndarray]) -> tuple[RawFrame, np.ndarray, float]:
    """A stored capture as (RawFrame, linear RGB (3, H, W) by B.4, square pixel pitch in metres)."""
    from labflow.capture.linear import linear_rgb

    capture = PsfCapture.from_record(rec)
    pitch = capture.pixel_pitch_m
    if not math.isclose(pitch[0], pitch[1], rel_tol=1e-9):
        raise InputError(f"{rec.ref} has non-square pixels {list(pitch)} m; the PSF comparison needs square "
                         f"ones")
    frame = capture.frame()
    try:
        rgb = linear_rgb(frame, white=refs.get("white"), dark=refs.get("dark"),
                         hot_pixels=refs.get("hot_pixels"))
        return frame, rgb, float(pitch[0])
    except InputError as e:
        raise InputError(f"{rec.ref}: {e}") from None


def _restore(scene: Record, refs: dict, p: Params, cmp, warnings: list[str]):
    """The scene inverse-filtered with both PSF sets, or ``None`` (with a warning) where it cannot be."""
    import numpy as np

    from labflow.capture.deconvolve import restore_both
    from labflow.capture.isp import colour_matrix, to_8bit, to_srgb
    from labflow.report.psf_report import Restorations

    frame, rgb, pitch = _capture(scene, refs)
    names = [c.channel for c in cmp.channels]
    if names != ["R", "G", "B"]:
        warnings.append(f"only channels {names} were compared, so the RGB scene is not restored")
        return None
    measured = np.stack([c.measured for c in cmp.channels])
    simulated = np.stack([c.simulated for c in cmp.channels])
    with_measured, with_simulated, agreement = restore_both(rgb, measured, simulated, p.wiener_nsr)
    ccm = colour_matrix(frame)
    shown = [to_8bit(to_srgb(x, ccm)) for x in (rgb, with_measured, with_simulated)]
    return Restorations(shown[0], shown[1], shown[2], agreement, p.wiener_nsr, (pitch, pitch))


def run(ctx: RunContext, p: Params) -> None:
    """Compare a measured PSF capture with a simulated PSF; store the report (HTML, metrics)."""
    import numpy as np

    from labflow.capture.compare import compare
    from labflow.capture.linear import clipped
    from labflow.capture.psf import extract_psf
    from labflow.capture.psf_window import crop_for_energy
    from labflow.capture.sim_cells import streamed_cells
    from labflow.report.psf_report import build

    measured = ctx.input(p.measured, "psf_capture")
    sim = ctx.input(p.simulated, "simulation")
    scene = ctx.input(p.scene, "psf_capture") if p.scene else None
    scene_pitch = PsfCapture.from_record(scene).pixel_pitch_m if scene else None
    measured_pitch = PsfCapture.from_record(measured).pixel_pitch_m
    if scene and scene_pitch != measured_pitch:
        raise InputError(f"scene {scene.ref} has pixels of {list(scene_pitch or ())} m but the PSF "
                         f"capture {measured.ref} {list(measured_pitch)} m; restore a scene "
                         f"taken with the same camera")
    refs = _references(ctx, p)
    frame, rgb, pitch = _capture(measured, refs)
    simulation = Simulation.from_record(sim)
    info = simulation.intensity.info  # read in tiles and where the sensor window falls, never whole
    sim_pitch = info.pitch or simulation.pitch_m
    channels = streamed_cells(simulation.intensity.tiles((TILE_PX, TILE_PX)), simulation.intensity.region,
                              info.shape, list(simulation.wavelengths_m))
    crop_px, crop_warning = ((p.crop_px, None) if p.crop_px else
                             crop_for_energy(channels.values(), max(sim_pitch), pitch, min(rgb.shape[-2:])))
    psf = extract_psf(rgb, pitch, size=crop_px, clipped=clipped(frame), min_snr=p.min_snr)
    warnings = [f"channel {c}: {n} pixel(s) of the PSF crop at the white level (saturated core): its peak "
                f"ratio and MTF are biased; capture again with a shorter exposure"
                for c, n in zip(psf.channels, psf.saturated) if n]
    if crop_warning:
        warnings.append(crop_warning)
    if p.strict and warnings:
        raise InputError(f"{measured.ref}: {warnings[0]} (strict)")
    ctx.progress("PSF extracted", 0.3)
    cmp = compare({c: psf.channel(c) for c in psf.channels}, pitch, channels, sim_pitch,
                  psf.centroids_in_crop, bayer=(frame.pattern, psf.origin_px))
    ctx.progress("compared", 0.6)
    rest = _restore(scene, refs, p, cmp, warnings) if scene else None
    roles: dict[str, Record] = {"measured": measured, "simulated": sim, **({"scene": scene} if scene else {})}
    roles.update({role: ctx.store.get(ref) for role, ref in (("white", p.white), ("dark", p.dark)) if ref})
    title = f"PSF: {measured.ref} measured against {sim.ref} simulated"
    report, data = build(cmp, rest, {role: rec.ref for role, rec in roles.items()}, warnings, title)
    data["extraction"] = {"crop_px": crop_px, "crop_rule": (
                              "given" if p.crop_px else "99.5 % of the simulated energy, within the capture"),
                          "crop_origin_px": list(psf.origin_px), "peak_snr": list(psf.peak_snr),
                          "saturated_pixels": dict(zip(psf.channels, psf.saturated))}
    page = np.frombuffer(report.html().encode("utf-8"), np.uint8)
    ctx.progress("report made", 1.0)
    record = Report(report_type="psf_comparison", title=title,
                    inputs={role: rec.id for role, rec in roles.items()}, metrics=data,
                    warnings=tuple(data["warnings"]))
    ctx.put("report", p.name or f"psf-{measured.name}", record.to_metadata(), {
        "html": Array(page, "1"),
        "psf_measured": Array(np.stack([c.measured for c in cmp.channels]), "1", pitch=(pitch, pitch)),
        "psf_simulated": Array(np.stack([c.simulated for c in cmp.channels]), "1", pitch=(pitch, pitch))})
