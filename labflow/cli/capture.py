"""The ``capture`` command group: camera RAW files into records, slanted-edge MTF."""

from pathlib import Path
from typing import Annotated, Optional, get_args

import typer

from labflow.choices import CaptureReference
from labflow.cli.common import DEFAULT_STORE, JsonOpt, StoreOpt, app, print_json, run_and_print
from labflow.validate import choices_text

capture_app = typer.Typer(no_args_is_help=True, help="Camera captures: RAW ingestion, MTF.")
app.add_typer(capture_app, name="capture")


@capture_app.command("ingest")
def capture_ingest(files: Annotated[list[Path], typer.Argument(
                       help="RAW files (DNG CR2 NEF ARW ...); several are averaged as repeated frames.")],
                   name: Annotated[str, typer.Option(help="Record name; default the first file stem.")] = "",
                   as_: Annotated[Optional[str], typer.Option(
                       "--as", help=f"Store a reference instead of a PSF capture: "
                                    f"{choices_text(CaptureReference)}.")] = None,
                   pitch: Annotated[Optional[str], typer.Option(
                       help="Sensor pixel pitch for a PSF capture, e.g. 3.45um.")] = None,
                   store: StoreOpt = DEFAULT_STORE, as_json: JsonOpt = False) -> None:
    """Read RAW files into a psf_capture record, or a dark/white calibration with --as.

    Example: labflow capture ingest psf_*.dng --name lens7 --pitch 3.45um ; labflow capture ingest
    flat.dng --as white
    """
    from labflow.errors import InputError
    from labflow.units import parse_length

    if as_ is not None and as_ not in get_args(CaptureReference):
        raise InputError(f"--as {as_!r}: use {choices_text(CaptureReference)} "
                         f"(or leave it out for a PSF capture)")
    params = {"files": [str(f) for f in files], "name": name, "role": as_ or "psf",
              "pitch_m": parse_length(pitch, "--pitch") if pitch else 0.0}
    run_and_print(store, "capture.ingest", params, as_json=as_json)


@capture_app.command("edge-mtf")
def capture_edge_mtf(file: Annotated[Path, typer.Argument(help="Slanted-edge image: TIFF, PNG or RAW.")],
                     pitch: Annotated[Optional[str], typer.Option(
                         help="Sensor pixel pitch, e.g. 5um, to add cycles/mm.")] = None,
                     strict: Annotated[bool, typer.Option(
                         "--strict", help="Refuse an edge clipped on either side, not warn.")] = False,
                     as_json: JsonOpt = False) -> None:
    """ISO 12233 slanted-edge SFR (as sfrmat5) of the whole image, per channel and luminance.

    A side of the edge at the saturation level or at zero/black (RAW white and black levels, an
    integer image's largest value and 0) is a warning in the output, an error with --strict.

    Example: labflow capture edge-mtf edge.tif --pitch 5um --json
    """
    from labflow.capture.images import read_image_limits
    from labflow.capture.mtf import edge_sfr
    from labflow.errors import InputError
    from labflow.units import parse_length

    pitch_m = parse_length(pitch, "--pitch") if pitch else None
    image, saturated, floored = read_image_limits(file)
    sfr = edge_sfr(image, saturated=saturated, floored=floored)
    if strict and sfr.warnings:
        raise InputError(f"{file}: {sfr.warnings[0]} (--strict)")
    result = sfr.as_dict(pitch_m)
    if as_json:
        print_json(result)
        return
    for channel, c in result["channels"].items():
        mm = (f"  ({c['mtf50_cy_per_mm']:.1f} cy/mm)" if pitch_m and c.get("mtf50_cy_per_mm") else "")
        typer.echo(f"{channel}  MTF50 {_fmt(c['mtf50_cy_per_px'])} cy/px{mm}  MTF10 "
                   f"{_fmt(c['mtf10_cy_per_px'])} cy/px  edge {c['edge_angle_deg']:.2f} deg")
    for text in result["warnings"]:
        typer.echo(f"warning: {text}")


def _fmt(value: float | None) -> str:
    return "not reached" if value is None else f"{value:.4f}"
