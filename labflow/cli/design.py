"""The design command group: DOEs optimised through a litho model."""

from __future__ import annotations

from typing import Annotated

import typer

from labflow.choices import HologramMethod
from labflow.cli.common import (
    DEFAULT_STORE,
    JsonOpt,
    SetOpt,
    StoreOpt,
    app,
    open_store,
    print_json,
    progress_bar,
    record_summary,
)
from labflow.validate import choices_text

design_app = typer.Typer(no_args_is_help=True, help="Designs: holograms optimised through a litho model.")
app.add_typer(design_app, name="design")


@design_app.command("hologram")
def design_hologram(
    target: Annotated[str, typer.Option(help="Target image (PNG/TIFF of gray levels, .npy) or record.")],
    litho: Annotated[str, typer.Option(help="litho_model record to design through; omit: conventional.")
                     ] = "",
    method: Annotated[str, typer.Option(
        help=f"{choices_text(HologramMethod)} (adam: the B.2 loss through the litho model).")] = "adam",
    steps: Annotated[int, typer.Option(help="Adam steps.")] = 500,
    design_pitch: Annotated[str, typer.Option(help="Writer pitch of the design, e.g. 2um.")] = "2um",
    wavelength: Annotated[str, typer.Option(help="Design wavelength, e.g. 633nm.")] = "633nm",
    name: Annotated[str, typer.Option(help="Record name; default hologram-<target>.")] = "",
    resume: Annotated[str, typer.Option(help="Checkpoint record to continue, or 'latest'.")] = "",
    set_: SetOpt = None, store: StoreOpt = DEFAULT_STORE, as_json: JsonOpt = False) -> None:
    """Design a far-field hologram DOE whose fabricated surface forms the target (supplement B.2).

    Example: labflow design hologram --target cat.png --litho litho_model:neural-r8 --steps 2000
    """
    from labflow.recipes.params import parse_overrides
    from labflow.recipes.runner import run_recipe
    from labflow.units import parse_length

    params = {"target": target, "litho": litho, "method": method, "steps": steps, "name": name,
              "resume": resume, "design_pitch_m": parse_length(design_pitch, "--design-pitch"),
              "wavelength_m": parse_length(wavelength, "--wavelength")}
    with progress_bar("design.hologram") as progress:
        result = run_recipe(open_store(store), "design.hologram", params, parse_overrides(set_ or []),
                            progress=progress)
    design = result.outputs[-1]
    if as_json:
        print_json({"run": record_summary(result.run), "outputs": [record_summary(r) for r in result.outputs],
                    "metrics": design.metadata["metrics"]})
        return
    typer.echo(f"{design.ref}  {design.short_id}  PSNR {design.metadata['metrics']['psnr_db']:.2f} dB  "
               f"loss {design.metadata['metrics']['loss']:.4g}  ({result.run.metadata['wall_time_s']:.1f} s)")
