"""Recipe ``calibrate.contrast-curve``: the writer's gray level → depth curve from a step-wedge scan."""

from __future__ import annotations

from dataclasses import dataclass

from labflow.errors import InputError
from labflow.recipes._runtime.runner import RunContext
from labflow.records import AfmScan, ContrastCurve, Layout
from labflow.store import Array


@dataclass(frozen=True)
class Params:
    """Parameters. ``scan``: the master's AFM scan of the wedge, registered onto ``wedge``'s grid.

    ``erode_px``: pixels dropped at each patch edge (0: 1/8 of the patch side, the core's default);
    ``min_points``: fewest patches with a measured depth that a fit accepts.
    """

    scan: str
    wedge: str
    erode_px: int = 0
    min_points: int = 5


def run(ctx: RunContext, p: Params) -> None:
    """Fit the writer's contrast curve (gray level → depth) to a registered step-wedge scan.

    The master's scan shows written pits as lower heights, so depth = −height (the core
    subtracts the unexposed reference); pixels outside the scan's ``valid`` mask are left out.
    ``quantisation_error_m[g]`` is half the depth step from level g to g + 1: the largest error
    left when a depth between the two is written with the nearer level. ``depth_per_level`` holds
    every level; ``level_calibrated`` marks those inside the measured gray range (the others hold
    the depth of the nearer end, an extrapolation that layouts are refused for).
    """
    scan = AfmScan.from_record(ctx.input(p.scan, "afm_scan"))  # missing records are refused before scipy
    layout = Layout.from_record(ctx.input(p.wedge, "layout"))
    from labflow.litho.contrast_curve import depth_map, fit_contrast_curve, measure_patches
    from labflow.litho.levels import level_table
    from labflow.litho.step_wedge import wedge_from_table
    from labflow.report.contrast_curve import curve_image

    registration = scan.registration
    if registration is None:
        raise InputError(f"{scan.ref} is not on a layout grid; run afm.register with layout = {layout.ref}")
    if registration.get("layout", layout.id) != layout.id:
        raise InputError(f"{scan.ref} was registered to layout {registration['layout'][:12]}, not to "
                         f"{layout.ref} ({layout.short_id}); pass that wedge or register to this one")
    if registration.get("polarity", -1) > 0:
        raise InputError(f"{scan.ref} rises with gray level (registration polarity +1): a replica, not "
                         f"the resist master; calibrate on a scan of the master")
    height = scan.require_height("calibrate on a height channel (m)").read()
    wedge = wedge_from_table(layout.gray.read(), layout.extra or {}, layout.levels, layout.ref)
    valid = scan.valid.read() if scan.has_array("valid") else None
    if height.shape != wedge.image.shape:
        raise InputError(f"{scan.ref} is {height.shape} px but wedge {layout.ref} is {wedge.image.shape} px; "
                         f"register the scan onto this wedge with afm.register")
    patches = measure_patches(depth_map(height, valid), wedge, p.erode_px or None)
    curve = fit_contrast_curve(patches.gray, patches.depth, patches.standard_error, n_levels=wedge.n_levels,
                               min_points=p.min_points, reference=patches.reference_standard_error)
    if not curve:
        raise InputError(f"contrast curve from {scan.ref} on {layout.ref} failed: {curve.message}")
    ctx.progress("fitted", 1.0)
    table = level_table(curve)
    calibration = ContrastCurve(
        description=f"gray level -> developed depth (m) of {layout.ref}, from {scan.ref}",
        params=curve.to_dict(),
        quality={
            "n_points": curve.n_points, "patches": len(wedge.patches),
            "patches_measured": patches.n_measured, "noise_m": curve.noise,
            "rms_residual_m": curve.rms_residual, "max_abs_residual_m": curve.max_abs_residual,
            "reference_m": patches.reference, "max_depth_m": curve.max_depth,
            "dead_zone": curve.dead_zone, "saturation": curve.saturation,
            "invertible_levels": len(curve.invertible_levels), "message": curve.message},
        extra={"erode_px": p.erode_px, "min_points": p.min_points, "depth_sign": "depth = -height"})
    arrays = {"knots_gray": Array(curve.knots_gray, "1"), "knots_depth_m": Array(curve.knots_depth, "m"),
              "depth_per_level": Array(table.depth, "m"), "level_calibrated": Array(table.calibrated, "1"),
              "quantisation_error_m": Array(table.quantisation_error, "m"),
              "patch_gray": Array(patches.gray.astype(float), "1"),
              "patch_depth_m": Array(patches.depth, "m"), "patch_sigma_m": Array(patches.sigma, "m"),
              "patch_count": Array(patches.count, "1"), "plot": Array(curve_image(curve, patches), "1")}
    ctx.put("calibration", f"contrast-{layout.name}"[:128], calibration.to_metadata(), arrays,
            parents=[scan.id, layout.id])
